"""The modal integrator's fixed point versus lumps: passes, the change of every pass in x_c,
and the error against a tight IDAS reference.

Usage: python benchmarks/fixed_point.py [--quick]

One-sided 50 Hz on the default rig, 10 cycles (quick: 4 cycles, x1 and x2), every
segment's lump count x1, x2, x4, x8. The iteration stops when a pass changes the states the
remainder reads by at most atol (1e-3; x_c is scaled in um), or when its last two changes
shrank by q < 0.5 each and change q / (1 - q) is within atol (pzh.modal.remainder.iterate). The
x_c column is what the tolerance promises to hold: the error must stay below 1e-3 um.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from pzh import modal
from pzh.drives import triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import TIGHT, SolverOptions, simulate
from pzh.valves import input_grid, make_schedule

warnings.filterwarnings("ignore", message=".*vapour pressure.*")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short form for CI")
    args = ap.parse_args()
    cycles, factors = (4, (1, 2)) if args.quick else (10, (1, 2, 4, 8))
    drive = triangular_charge(50.0, 6.5e-3, cycles=cycles)
    rig = load_rig()
    sched = make_schedule("one-sided-B", rig, drive.freq, float(drive.t[-1]))
    t, U, _ = input_grid(drive, sched)
    opts = SolverOptions()
    print(f"one-sided 50 Hz, {cycles} cycles; x_c change per pass at the run's end [um]")
    print(f"  {'lumps x':>8s} {'states':>7s} {'passes':>7s} {'x_c err [um]':>13s} "
          f"{'ref s':>6s}  changes")
    for k in factors:
        m = build_model(rig, ModelOptions(lump_factor=k))
        t0 = time.perf_counter()
        ref = simulate(m, drive, solver=TIGHT)
        t_ref = time.perf_counter() - t0
        ic = m.index["x_c"]
        run = modal.integrate(m, t, U, m.rest_state(w0=float(drive.w[0]))[0], m.params(),
                              opts.atol, opts.rtol)
        xc_um = run.X[ic] * m.x_scale[ic] * 1e6
        trace = run.trace[:, list(run.need).index(ic)] * m.x_scale[ic] * 1e6
        err = float(np.abs(xc_um - ref.xc_um).max())
        print(f"  {k:8d} {m.nx:7d} {run.passes:7d} {err:13.2e} {t_ref:6.1f}  "
              + " ".join(f"{c:+.2g}" for c in np.diff(trace)))


if __name__ == "__main__":
    main()
