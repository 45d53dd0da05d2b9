"""Metrics of a displacement trace, measured or simulated (thesis tables 5.1, 5.2; fig. 5.38-5.39).

All take plain arrays, so the same functions score a simulation and a lab file.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pzh.errors import InputError


def _cycles(t: np.ndarray, freq: float) -> np.ndarray:
    """Index of the sample that starts each whole cycle (t measured from t[0])."""
    T = 1.0 / freq
    n = int(np.floor((t[-1] - t[0]) / T + 1e-9))
    return np.searchsorted(t, t[0] + T * np.arange(n + 1) - 1e-12 * T)


def displacement_per_cycle(t: np.ndarray, x: np.ndarray, freq: float) -> np.ndarray:
    """Net displacement of every whole cycle (units of ``x``).

    >>> t = np.linspace(0, 2, 201); displacement_per_cycle(t, 3 * t, 1.0)
    array([3., 3.])
    """
    idx = _cycles(t, freq)
    return np.diff(x[idx])


def noise_level(x: np.ndarray) -> float:
    """Standard deviation of white noise on a smooth trace, from its second differences.

    ``MAD(diff2) / 0.6745 / sqrt(6)``: robust to the steps and corners of the signal itself.

    >>> rng = np.random.default_rng(1); x = np.linspace(0, 50, 20000) + rng.normal(0, 0.5, 20000)
    >>> round(noise_level(x), 1)
    0.5
    """
    d2 = np.diff(np.asarray(x, dtype=float), 2)
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / np.sqrt(6.0))


def return_per_cycle(t: np.ndarray, x: np.ndarray, freq: float, direction: float,
                     threshold: float | None = None) -> np.ndarray:
    """Backward travel within each cycle: the 'spring effect' of sec. 5.5.3.

    Every swing against ``direction`` (+1: towards side A, x increasing; -1: towards side B)
    larger than ``threshold`` counts with its full size (peak to trough); smaller wiggles are
    noise. By default a noisy trace is first averaged over 1 % of a period and the threshold
    is eight times the remaining noise (zero for a clean simulation), so measured and
    simulated traces are scored alike. A swing counts in the cycle where it starts.

    >>> t = np.linspace(0, 1, 5); x = np.array([0, 10, 7, 12, 12.0])
    >>> return_per_cycle(t, x, 1.0, +1, threshold=0.0)
    array([3.])
    """
    idx = _cycles(t, freq)
    y = np.asarray(x, dtype=float) * np.sign(direction)
    if threshold is None:
        sigma = noise_level(y)
        if sigma > 0:
            from scipy.ndimage import uniform_filter1d

            w = max(1, int(round(0.01 / (freq * (t[1] - t[0])))))
            y = uniform_filter1d(y, w, mode="nearest")
            sigma /= np.sqrt(w)
        h = 8.0 * sigma
    else:
        h = threshold
    out = np.zeros(max(len(idx) - 1, 0))
    peak, peak_i = y[0], 0
    trough, back = y[0], False
    for i in range(1, y.size):
        v = y[i]
        if not back:
            if v >= peak:
                peak, peak_i = v, i
            elif peak - v > h:
                back, trough = True, v
        else:
            if v < trough:
                trough = v
            elif v - trough > h:
                k = int(np.searchsorted(idx, peak_i, side="right") - 1)
                if 0 <= k < out.size:
                    out[k] += peak - trough
                back, peak, peak_i = False, v, i
    if back:
        k = int(np.searchsorted(idx, peak_i, side="right") - 1)
        if 0 <= k < out.size:
            out[k] += peak - trough
    return out


def pumping_speed(t: np.ndarray, x_um: np.ndarray, freq: float) -> float:
    """The pumping speed [mm/s]: the net displacement of the last whole cycle
    (:func:`displacement_per_cycle`, x in um) times the frequency; the start-up has passed
    by then. The one speed pzh reports (``simulate``, ``inspect``, ``predict``, sweeps);
    NaN without a whole cycle.

    >>> t = np.arange(401) / 100.0; x = 5.0 * t + np.sin(2 * np.pi * t)  # 5 um a 1 s cycle
    >>> round(pumping_speed(t, x, 1.0) * 1e3, 6)
    5.0
    """
    d = displacement_per_cycle(t, x_um, freq)
    return float(d[-1] * freq / 1e3) if d.size else math.nan


def harmonics(t: np.ndarray, x: np.ndarray, freq: float, orders=(1, 2, 3, 5)) -> dict[int, float]:
    """Amplitudes of the harmonics ``k f`` of a periodic trace, from an FFT over whole cycles.

    The trace is cut to an integer number of periods (uniform sampling assumed), so a pure
    tone of amplitude ``a`` gives ``a`` exactly. Table 5.1 compares f, 3f, 5f and 2f.

    >>> t = np.arange(1000) / 1000; x = 2 * np.sin(2 * np.pi * 10 * t)
    >>> round(harmonics(t, x, 10.0)[1], 12)
    2.0
    """
    dt = t[1] - t[0]
    n_per = 1.0 / (freq * dt)
    n_cyc = int(np.floor(len(t) / n_per + 1e-9))
    n = int(round(n_cyc * n_per))
    if n_cyc < 1:
        raise InputError("the trace is shorter than one period")
    X = np.fft.rfft(x[:n] - np.mean(x[:n]))
    return {k: float(2.0 * abs(X[k * n_cyc]) / n) for k in orders if k * n_cyc < X.size}


def comparison_table(rows: list[dict]) -> pd.DataFrame:
    """Measured against simulated in the layout of tables 5.1 and 5.2.

    ``rows``: one dict per test with ``freq`` [Hz], ``t_meas``, ``x_meas``, ``t_sim``,
    ``x_sim`` (same units). Columns: the fundamental, 3f, 5f and 2f content of the
    simulation relative to the measurement (``simulated/measured - 1`` in %, table 5.1) and
    the peak-to-peak of the last whole cycle of each with their difference (table 5.2).

    >>> t = np.arange(2000) / 1000; x = np.sin(2 * np.pi * 10 * t)
    >>> comparison_table([dict(freq=10, t_meas=t, x_meas=x, t_sim=t, x_sim=1.1 * x)]
    ...                  )[["fund_pct", "pp_pct"]].round(6).values.tolist()
    [[10.0, 10.0]]
    """
    out = []
    for r in rows:
        f = r["freq"]
        hm = harmonics(r["t_meas"], r["x_meas"], f, orders=(1, 2, 3, 5))
        hs = harmonics(r["t_sim"], r["x_sim"], f, orders=(1, 2, 3, 5))

        def pct(k, hm=hm, hs=hs):
            return (hs[k] / hm[k] - 1.0) * 100.0 if hm.get(k, 0) > 0 else float("nan")

        def last_pp(t, x, f=f):
            n = int(round(1.0 / (f * (t[1] - t[0]))))
            return float(np.ptp(x[-n:]))

        pm, ps = last_pp(r["t_meas"], r["x_meas"]), last_pp(r["t_sim"], r["x_sim"])
        out.append({"freq_hz": f, "fund_pct": pct(1), "h3_freq_hz": 3 * f, "h3_pct": pct(3),
                    "h5_freq_hz": 5 * f, "h5_pct": pct(5), "h2_freq_hz": 2 * f,
                    "h2_pct": pct(2), "pp_measured": pm, "pp_simulated": ps,
                    "pp_pct": (ps / pm - 1.0) * 100.0})
    return pd.DataFrame(out)
