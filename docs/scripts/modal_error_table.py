"""The modal integrator's error table of docs/numerics.md: python docs/scripts/modal_error_table.py

For each case (4 cycles of the triangular charge, 6.5 mC p-p) and each longest step h_max:
the true global error against a tight IDAS reference and the exact estimate, both in IDAS's
weighted RMS norm at the default tolerances (largest over the grid), and the largest x_c
error [um]. The same construction as tests/test_modal.py::test_error_estimate_is_honest:
linearised at the mean state of the linear response, no refinement (modal.unrefined_runs).
"""

import warnings

import numpy as np

from pzh import modal
from pzh.drives import triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import TIGHT, SolverOptions, simulate
from pzh.valves import input_grid, make_schedule

warnings.filterwarnings("ignore", message=".*vapour pressure.*")
H_MAX = (2e-4, 8e-4, 1.6e-3, 3.2e-3)


def _wrms(X: np.ndarray, ref: np.ndarray, solver: SolverOptions) -> float:
    w = solver.rtol * np.abs(ref).max(axis=1) + solver.atol
    return float(np.sqrt((((X - ref) / w[:, None]) ** 2).mean(axis=0)).max())


def row(label: str, rig, opts: ModelOptions, freq: float, valves: str,
        points_per_cycle: int | None = None) -> str:
    m = build_model(rig, opts)
    kw = {"points_per_cycle": points_per_cycle} if points_per_cycle else {}
    d = triangular_charge(freq, 6.5e-3, cycles=4, **kw)
    ref = simulate(m, d, valves, solver=TIGHT)
    so = SolverOptions()
    t, U, _ = input_grid(d, make_schedule(valves, rig, freq, float(d.t[-1])))
    runs = modal.unrefined_runs(m, t, U, m.rest_state()[0], m.params(), H_MAX, so.atol,
                                so.rtol)
    ixc = m.index["x_c"]
    cells = []
    for run in runs:
        e_xc = np.abs(run.X[ixc] - ref.x[ixc]).max() * m.x_scale[ixc] * 1e6
        cells.append(f"{_wrms(run.X, ref.x, so):.2f} / {run.error:.2f} / {e_xc:.1e}")
    return f"| {label} | " + " | ".join(cells) + " |"


def main() -> None:
    print("| case | " + " | ".join(f"{h * 1e6:.0f} us" for h in H_MAX) + " |")
    print("|---|" + "---|" * len(H_MAX))
    rig = load_rig()
    one = ModelOptions()
    for f in (50, 10, 30, 70, 90):
        print(row(f"one-sided B {f} Hz", rig, one, float(f), "one-sided-B"), flush=True)
    print(row("one-sided A 50 Hz", rig, one, 50.0, "one-sided-A"), flush=True)
    print(row("both open 50 Hz", rig, one, 50.0, "both"), flush=True)
    print(row("both closed 50 Hz", rig, one, 50.0, "none"), flush=True)
    print(row("single-ended rig 50 Hz", load_rig("nasser2000-single-ended"), one, 50.0,
              "one-sided-B"), flush=True)
    for k in (2, 4, 8):
        print(row(f"lumps x{k}, 50 Hz", rig, ModelOptions(lump_factor=k), 50.0,
                  "one-sided-B"), flush=True)
    print(row("30 Hz on an 83 us grid", rig, one, 30.0, "one-sided-B", points_per_cycle=400),
          flush=True)


if __name__ == "__main__":
    main()
