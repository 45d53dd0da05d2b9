"""The recorded thesis-tables fit against table 5.2 and, through the thesis's own simulation,
table 5.1: python docs/scripts/thesis_tables.py (docs/thesis.md).

Table 5.1 prints simulated/measured - 1 of the thesis's simulation, whose harmonic content
is not printed. Its fundamental-to-harmonic ratios are estimated from fig. 5.27 (the
simulation's frequency response, read off: 7.5 um/mC below 100 Hz, 10.7 at 119-143 Hz,
-3 dB at 214 Hz, then -50 dB/decade) times the triangle's 1/k^2; the measured ratio then is
that times (1 + fund_pct) / (1 + hk_pct). Both readings are rough (30 % or more).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from pzh.drives import triangular_charge
from pzh.metrics import harmonics
from pzh.model import build_model
from pzh.rig import load_rig
from pzh.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
warnings.filterwarnings("ignore")


def fig_5_27(f: float) -> float:
    """|X_c/Q_in| of the thesis's simulation [um/mC], read off fig. 5.27."""
    if f <= 100:
        return 7.5
    if f <= 143:
        return 7.5 + (10.7 - 7.5) * (f - 100) / 19 if f < 119 else 10.7
    if f <= 214:  # from the flat peak down to -3 dB of the DC gain
        return 10.7 + (7.5 / math.sqrt(2) - 10.7) * (f - 143) / (214 - 143)
    return 7.5 / math.sqrt(2) * (214 / f) ** 2.5


def main() -> None:
    doc = json.loads((ROOT / "identification/results/thesis-tables/result.json").read_text())
    values = {**doc["fixed"], **{k: v["estimate"] for k, v in doc["parameters"].items()
                                 if not k.startswith("drive.")}}
    gains = {k: v["estimate"] for k, v in doc["parameters"].items() if k.startswith("drive.")}
    t51 = pd.read_csv(ROOT / "measurements/thesis/table_5_1_harmonics.csv", comment="#")
    t52 = pd.read_csv(ROOT / "measurements/thesis/table_5_2_peak_to_peak.csv", comment="#")
    model = build_model(load_rig("nasser2000-double-ended"))
    print("f [Hz] | p-p measured | p-p fitted | h3/h1 from table 5.1 | pzh h3/h1 | "
          "h5/h1 from table 5.1 | pzh h5/h1")
    for (_, row51), (_, row52) in zip(t51.iterrows(), t52.iterrows(), strict=True):
        f = float(row51["freq_hz"])
        g = gains.get(f"drive.gain[table-5.2-{f:g}Hz]", 1.0)
        d = triangular_charge(f, 6.5e-3 * g, cycles=4, points_per_cycle=400)
        r = simulate(model, d, "one-sided-B", params=values)
        last = r.t >= r.t[-1] - 1 / f - 1e-12
        x = r.xc_um[last][:-1]
        h = harmonics(r.t[last][:-1], x, f, orders=(1, 3, 5))
        est = []
        for k, col in ((3, "h3_pct"), (5, "h5_pct")):
            pct = row51[col]
            if np.isnan(pct):
                est.append("-")
                continue
            sim = fig_5_27(k * f) / fig_5_27(f) / k**2
            est.append(f"{sim * (1 + row51['fund_pct'] / 100) / (1 + pct / 100):.3f}")
        print(f"{f:g} | {row52['measured_um']:.2f} | {np.ptp(x):.2f} | {est[0]} | "
              f"{h[3] / h[1]:.3f} | {est[1]} | {h[5] / h[1]:.3f}")


if __name__ == "__main__":
    main()
