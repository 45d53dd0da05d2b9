"""The figures of docs/model.md "Mass balance": python docs/scripts/mass_figures.py

1. One-sided B at 50 Hz, valve A closed and tight, 0.5 % air, 0.19 Pa s, variable volumes,
   100 cycles under IDAS at its default tolerances: the per-cycle mean of x_c and its drift
   (slope from cycle 5 on), both air laws.
2. Pumping (polytropic air, t_tr = 0.05 s): displacement per cycle of the third cycle,
   offset25 BA at 3 Hz and onset50 BA at 5 Hz, on the default rig and at 0.9 % air (2.25 %
   in pipe A, the case-II fit of fig. 5.65); and the pumping chamber's peak pressure over
   the fill pressure, which the both-closed compression sets.
"""

import warnings

import numpy as np

from pzh.drives import triangular_charge
from pzh.metrics import displacement_per_cycle
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions, simulate

warnings.filterwarnings("ignore", message=".*vapour pressure.*")


def creep() -> None:
    print("| air law | x_c mean, cycle 2 / 50 / 100 [um] | drift [um/cycle] |")
    print("|---|---|---|")
    for law in ("linear", "polytropic"):
        rig = load_rig(overrides={"fluid.air_fraction": 0.005, "fluid.viscosity": "0.19 Pa*s",
                                  "fluid.air_law": law, "valves.leakage": 0.0})
        r = simulate(build_model(rig), triangular_charge(50.0, 6.5e-3, cycles=100),
                     "one-sided-B", solver=SolverOptions(method="idas"))
        T = 1 / 50.0
        means = np.array([r.xc_um[(r.t >= k * T) & (r.t < (k + 1) * T)].mean()
                          for k in range(100)])
        slope = np.polyfit(np.arange(5, 100), means[5:], 1)[0]
        print(f"| {law} | {means[1]:.3f} / {means[49]:.3f} / {means[99]:.3f} | {slope:.2e} |")


def pumping() -> None:
    print("| rig | pattern | dx/cycle [um] | peak pump-chamber pressure over p_i [MPa] |")
    print("|---|---|---|---|")
    rigs = {"default (0.001 %)": {},
            "0.9 %, pipe A 2.25 %": {"fluid.air_fraction": 0.009, "air.pipe_A": 0.0225}}
    for label, over in rigs.items():
        air_A = over.pop("air.pipe_A", None)
        model = build_model(load_rig(overrides=over), ModelOptions(pumping=True))
        params = {"air.pipe_A": air_A} if air_A is not None else None
        for pat, f in (("offset25", 3.0), ("onset50", 5.0)):
            r = simulate(model, triangular_charge(f, 6.5e-3, cycles=3), valves=pat,
                         params=params)
            dx = displacement_per_cycle(r.t, r.xc_um, f)[-1]
            p_i = model.rig.fluid.fill_pressure
            peak = (r.node_pressures()["pump/PCY.1"].max() - p_i) / 1e6
            print(f"| {label} | {pat} {f:g} Hz | {dx:.2f} | {peak:.3f} |")


if __name__ == "__main__":
    creep()
    print()
    pumping()
