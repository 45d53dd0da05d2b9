"""Predictions from a rig (and, optionally, identified parameters): performance curves.

First piece of the predictions issue: piston speed and displacement per cycle against
frequency for timing patterns and directions (thesis fig. 5.39, 5.46, 5.66-5.68), with the
overlap-free frequency limit of each pattern (table 5.3, sec. 2.7). Bands from the fitted
covariance, the timing optimiser, force/power and the sweeps are still to come.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from pzh.drives import triangular_charge
from pzh.metrics import displacement_per_cycle, return_per_cycle
from pzh.model import ModelOptions, build_model
from pzh.rig import Rig
from pzh.simulate import make_schedule, simulate
from pzh.valves import PatternError, overlap_free_limit, parse_pattern


def params_from_result(path: str | Path) -> dict[str, float]:
    """Estimates and fixed values of a ``result.json`` written by ``pzh fit``."""
    doc = json.loads(Path(path).read_text())
    out = {k: float(v) for k, v in doc.get("fixed", {}).items()}
    out.update({k: float(v["estimate"]) for k, v in doc["parameters"].items()})
    return out


def performance_curve(
    rig: Rig,
    patterns: list[str],
    freqs: np.ndarray,
    params: dict[str, float] | None = None,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
    transition_time: float | None = None,
) -> pd.DataFrame:
    """Steady displacement per cycle, return and speed for every pattern and frequency.

    The last of ``cycles`` cycles is taken as steady. Timing parameters in ``params``
    (``valves.transition_time``) set the valves; the rest are model parameters. Frequencies
    the valves cannot follow (transition time over half a period) are listed with NaN.
    """
    params = dict(params or {})
    t_tr = params.pop("valves.transition_time", transition_time)
    for k in [k for k in params if k.startswith("valves.") and k.endswith("_time")]:
        params.pop(k)
    model = build_model(rig, ModelOptions(pumping=True))
    t_nom = t_tr if t_tr is not None else rig.valves.transition_time
    rows = []
    for pat in patterns:
        pattern = parse_pattern(pat)
        sign = 1.0 if pattern.direction == "BA" else -1.0
        limit = overlap_free_limit(pattern, t_nom)
        for f in freqs:
            row = {"pattern": pattern.name, "freq_hz": float(f), "overlap_free_limit_hz": limit}
            d = triangular_charge(float(f), amplitude, cycles=cycles)
            try:
                sched = make_schedule(pattern, rig, float(f), d.duration, t_tr)
            except PatternError:
                rows.append({**row, "dx_per_cycle_um": np.nan, "return_um": np.nan,
                             "speed_mm_s": np.nan, "overlap": np.nan})
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = simulate(model, d, valves=sched, params=params)
            dx = displacement_per_cycle(r.t, r.xc_um, float(f))[-1]
            ret = return_per_cycle(r.t, r.xc_um, float(f), sign)[-1]
            rows.append({**row, "dx_per_cycle_um": float(dx), "return_um": float(ret),
                         "speed_mm_s": float(dx * f / 1e3),
                         "overlap": any(m == "overlap" for _, _, m in r.modes)})
    return pd.DataFrame(rows)


def plot_performance(df: pd.DataFrame, path: str | Path) -> Path:
    """Speed and displacement per cycle against frequency, one curve per pattern."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for pat, g in df.groupby("pattern"):
        a.plot(g.freq_hz, g.speed_mm_s, "o-", label=pat)
        b.plot(g.freq_hz, g.dx_per_cycle_um, "o-", label=pat)
        lim = g.overlap_free_limit_hz.iloc[0]
        if g.freq_hz.min() <= lim <= g.freq_hz.max():
            a.axvline(lim, ls=":", color=a.lines[-1].get_color(), lw=1)
    a.set_ylabel("piston speed [mm/s]")
    b.set_ylabel("displacement per cycle [um]")
    b.set_xlabel("frequency [Hz]")
    for ax in (a, b):
        ax.grid(True, alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("performance (dotted: overlap-free limit, table 5.3)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
