"""The recorded thesis-tables fit against table 5.2 and, through the thesis's own simulation,
table 5.1: python docs/scripts/thesis_tables.py (docs/thesis.md).

Table 5.1 prints simulated/measured - 1 of the thesis's simulation, whose harmonic content
is not printed. Its harmonic-to-fundamental ratios are the triangle's 1/k^2 times that
simulation's frequency response at k f over f; the response is read from what sec. 5.5.1
states under fig. 5.27 (DC 7.5 um/mC, a flat peak of about 10.7 um/mC at 119-143 Hz, a
bandwidth of about 214 Hz): one second-order mode at 152 Hz with a damping ratio of 0.37
has all four (DC 7.5, peak 10.9 at 129 Hz, -3 dB at 213 Hz). Its phase (-3, -6 and -41
degrees at 10, 20 and 100 Hz) lags the stated -4, -7 and -50 a little, as the thesis's
higher modes would. The measured ratio is then the simulation's times
(1 + fund_pct) / (1 + hk_pct). Both readings are rough (30 % for the 3rd, 40 % the 5th).
With --targets the script prints the targets identification/thesis-tables.toml states;
with --friction the fitted set's modes under steady and unsteady line friction.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from pzh.drives import triangular_charge
from pzh.linear import linearize
from pzh.metrics import harmonics
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
warnings.filterwarnings("ignore")


FIG_5_27 = {"dc_um_per_mC": 7.5, "fn_hz": 152.0, "zeta": 0.37}


def fig_5_27(f: float) -> float:
    """|X_c/Q_in| of the thesis's simulation [um/mC]: the second-order reading of fig. 5.27."""
    r = f / FIG_5_27["fn_hz"]
    return FIG_5_27["dc_um_per_mC"] / abs(1 - r * r + 2j * FIG_5_27["zeta"] * r)


def implied_ratio(f: float, k: int, fund_pct: float, hk_pct: float) -> float:
    """The measured k-th harmonic over the fundamental that table 5.1 implies at ``f``."""
    sim = fig_5_27(k * f) / fig_5_27(f) / k**2
    return sim * (1 + fund_pct / 100) / (1 + hk_pct / 100)


def targets(t51: pd.DataFrame) -> None:
    """The ratio targets of identification/thesis-tables.toml, from table 5.1."""
    for _, row in t51.iterrows():
        f = float(row["freq_hz"])
        for k, col in ((3, "h3_pct"), (5, "h5_pct")):
            if not np.isnan(row[col]):
                print(f"{f:g} Hz: h{k}/h1 = {implied_ratio(f, k, row['fund_pct'], row[col]):.3f}")


def friction() -> None:
    """The fitted set's slowest modes and 90 Hz metrics, steady against unsteady friction."""
    values, gains = fitted()
    rig = load_rig(ROOT / "identification/thesis-rig.toml")
    print("line friction | modes [Hz] (damping ratio) | 90 Hz p-p [um] | h3/h1")
    for law in ("steady", "unsteady"):
        model = build_model(rig, ModelOptions(line_friction=law))
        lm = linearize(model, "B-open", "charge", params=values)
        modes = [r for r in lm.pole_table() if r["imag"] > 0 and r["fn_hz"] > 20][:4]
        x, h = last_cycle(model, values, 90.0, gains)
        print(f"{law} | " + ", ".join(f"{r['fn_hz']:.0f} ({r['zeta']:.3f})" for r in modes)
              + f" | {np.ptp(x):.2f} | {h[3] / h[1]:.3f}")


def fitted() -> tuple[dict[str, float], dict[str, float]]:
    """The recorded estimate: model values and each test's drive gain."""
    doc = json.loads((ROOT / "identification/results/thesis-tables/result.json").read_text())
    values = {**doc["fixed"], **{k: v["estimate"] for k, v in doc["parameters"].items()
                                 if not k.startswith("drive.")}}
    gains = {k: v["estimate"] for k, v in doc["parameters"].items() if k.startswith("drive.")}
    return values, gains


def last_cycle(model, values: dict[str, float], f: float, gains: dict[str, float]):
    """The last of four cycles of the one-sided test at ``f`` and its harmonics."""
    g = gains.get(f"drive.gain[table-5.2-{f:g}Hz]", 1.0)
    d = triangular_charge(f, 6.5e-3 * g, cycles=4, points_per_cycle=400)
    r = simulate(model, d, "one-sided-B", params=values)
    last = r.t >= r.t[-1] - 1 / f - 1e-12
    x = r.xc_um[last][:-1]
    return x, harmonics(r.t[last][:-1], x, f, orders=(1, 3, 5))


def main() -> None:
    t51 = pd.read_csv(ROOT / "measurements/thesis/table_5_1_harmonics.csv", comment="#")
    if "--targets" in sys.argv[1:]:
        targets(t51)
        return
    if "--friction" in sys.argv[1:]:
        friction()
        return
    values, gains = fitted()
    t52 = pd.read_csv(ROOT / "measurements/thesis/table_5_2_peak_to_peak.csv", comment="#")
    model = build_model(load_rig(ROOT / "identification/thesis-rig.toml"))
    print("f [Hz] | p-p measured | p-p fitted | h3/h1 from table 5.1 | pzh h3/h1 | "
          "h5/h1 from table 5.1 | pzh h5/h1")
    for (_, row51), (_, row52) in zip(t51.iterrows(), t52.iterrows(), strict=True):
        f = float(row51["freq_hz"])
        x, h = last_cycle(model, values, f, gains)
        est = []
        for k, col in ((3, "h3_pct"), (5, "h5_pct")):
            pct = row51[col]
            if np.isnan(pct):
                est.append("-")
                continue
            est.append(f"{implied_ratio(f, k, row51['fund_pct'], pct):.3f}")
        print(f"{f:g} | {row52['measured_um']:.2f} | {np.ptp(x):.2f} | {est[0]} | "
              f"{h[3] / h[1]:.3f} | {est[1]} | {h[5] / h[1]:.3f}")


if __name__ == "__main__":
    main()
