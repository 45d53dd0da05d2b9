"""Regenerate the pumping table of docs/pumping.md: python docs/scripts/pumping_table.py

The DAE (default rig, polytropic air, t_tr = 0.05 s) and the two-stage baseline, onset50
and offset25 in the BA direction at 1-9 Hz: displacement per cycle and return per cycle of
the third (steady) cycle.
"""

import warnings

from pzh.drives import triangular_charge
from pzh.metrics import displacement_per_cycle, return_per_cycle
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import simulate
from pzh.twostage import simulate_two_stage
from pzh.valves import PatternError

warnings.filterwarnings("ignore", message=".*vapour pressure.*")


def main() -> None:
    model = build_model(load_rig(), ModelOptions(pumping=True))
    print("| f [Hz] | pattern | DAE dx/cycle [um] | DAE return [um] | two-stage dx/cycle [um] |"
          " two-stage return [um] | modes (DAE) |")
    print("|---|---|---|---|---|---|---|")
    for f in range(1, 10):
        for pat in ("onset50", "offset25"):
            d = triangular_charge(f, 6.5e-3, cycles=3)
            try:
                r = simulate(model, d, valves=pat)
                b = simulate_two_stage(model, d, pat)
            except PatternError as exc:
                print(f"| {f} | {pat} | - | - | - | - | {exc} |")
                continue
            dx = displacement_per_cycle(r.t, r.xc_um, f)[-1]
            ret = return_per_cycle(r.t, r.xc_um, f, +1)[-1]
            dxb = displacement_per_cycle(b.t, b.xc_um, f)[-1]
            retb = return_per_cycle(b.t, b.xc_um, f, +1)[-1]
            modes = sorted({m for _, _, m in r.modes if "overlap" in m or m == "both closed"})
            print(f"| {f} | {pat} | {dx:.1f} | {ret:.1f} | {dxb:.1f} | {retb:.1f} |"
                  f" {', '.join(modes)} |")


if __name__ == "__main__":
    main()
