"""Numbers of docs/linear.md: python docs/scripts/linear_note.py"""

import warnings

import numpy as np

from pzh.drives import triangular_charge
from pzh.linear import bode_summary, linear_model
from pzh.model import build_model
from pzh.rig import load_rig
from pzh.simulate import simulate

warnings.filterwarnings("ignore", message=".*vapour pressure.*")
MEASURED = {10: 44.91, 30: 43.86, 50: 52.16, 70: 49.83, 90: 56.37}  # table 5.2
THESIS_SIM = {10: 58.95, 30: 52.98, 50: 53.80, 70: 52.81, 90: 56.14}

f = np.logspace(0, 3, 400)
print("| viscosity [Pa s] | DC [um/mC] | peak [um/mC] at [Hz] | -3 dB [Hz] | roll-off [dB/dec] |"
      " phase 10 Hz [deg] | phase 90 Hz [deg] |")
print("|---|---|---|---|---|---|---|")
for mu in (0.38, 0.03, 0.015):
    rig = load_rig(overrides={"fluid.viscosity": f"{mu} Pa*s"})
    lm = linear_model(rig, "B-open")
    H = lm.freqresp(f)
    s = bode_summary(f, H)
    p10, p90 = np.degrees(np.angle(lm.freqresp(np.array([10.0, 90.0]))))
    print(f"| {mu} | {s.dc_gain:.2f} | {s.resonance_gain:.2f} at {s.resonance_hz:.0f} | "
          f"{s.bandwidth_hz:.0f} | {s.rolloff_db_per_decade:.0f} | {p10:.1f} | {p90:.1f} |")

print("\n| f [Hz] | measured p-p [um] | thesis sim [um] | pzh mu 0.38 [um] | pzh mu 0.03 [um] |"
      " pzh mu 0.015 [um] |")
print("|---|---|---|---|---|---|")
models = {mu: build_model(load_rig(overrides={"fluid.viscosity": f"{mu} Pa*s"}))
          for mu in (0.38, 0.03, 0.015)}
for fr in (10, 30, 50, 70, 90):
    row = []
    for m in models.values():
        r = simulate(m, triangular_charge(fr, 6.5e-3, cycles=6), valves="one-sided-B")
        row.append(np.ptp(r.xc_um[-201:]))
    print(f"| {fr} | {MEASURED[fr]} | {THESIS_SIM[fr]} | " + " | ".join(f"{v:.1f}" for v in row)
          + " |")
