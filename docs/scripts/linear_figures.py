"""Figures of docs/linear.md: python docs/scripts/linear_figures.py

fig. 5.28 (model A vs model B) and fig. 5.63 (uniform air 0.001 %, 1 %, 5 %) for the
default rig, x_c / Q in um/mC.
"""

from pathlib import Path

import numpy as np

from pzh.linear import linear_model
from pzh.plots import bode_plot
from pzh.rig import load_rig

OUT = Path(__file__).resolve().parents[1] / "figures"
f = np.logspace(0, 4, 300)
rig = load_rig()
bode_plot({"model B (valve B open)": (f, linear_model(rig, "B-open").freqresp(f)),
           "model A (valve A open), sign flipped": (f, -linear_model(rig, "A-open").freqresp(f))},
          OUT / "fig5_28_models_A_B.png", title="default rig: model A vs model B (fig. 5.28)")
curves = {}
for air in (1e-5, 0.01, 0.05):
    r = load_rig(overrides={"fluid.air_fraction": air})
    curves[f"air {air * 100:g} %"] = (f, linear_model(r, "B-open").freqresp(f))
bode_plot(curves, OUT / "fig5_63_air.png", title="default rig, model B: uniform air (fig. 5.63)")
print("wrote", OUT)
