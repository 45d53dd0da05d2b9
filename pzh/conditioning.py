"""Signal conditioning of lab traces: each step a small function that says what it did.

Thesis sec. 5.4.1 and fig. 5.5-5.6: the shunt current is noisy, and integrating it as it is
gives a charge that drifts; that drift must never reach the model. Fig. 5.30: the laser
vibrometer wraps when the piston leaves its range. The valve commands are thresholded
between declared levels (:func:`check_command_levels` refuses commands that never reach
them).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from pzh.errors import InputError


class ConditioningError(InputError):
    """A recorded signal that the declared conditioning cannot treat; the message names the
    signal, what it is, what was declared and the key to set."""


def _cycle_slices(t: np.ndarray, freq: float | None) -> list[slice]:
    if freq is None:
        return [slice(0, t.size)]
    T = 1.0 / freq
    n = int(np.floor((t[-1] - t[0]) / T + 1e-9))
    idx = np.searchsorted(t, t[0] + T * np.arange(n + 1) - 1e-9 * T)
    return [slice(a, b) for a, b in zip(idx[:-1], idx[1:], strict=True)] or [slice(0, t.size)]


def charge_from_current(t: np.ndarray, current: np.ndarray, freq: float | None = None,
                        remove_offset: bool = True, remove_drift: bool = True):
    """Integrate a measured current [A] to charge [C] without the drift of fig. 5.5.

    1. offset: the mean current over the whole cycles is removed (a periodic drive carries no
       net charge per cycle);
    2. integration by the trapezoidal rule;
    3. drift: a straight line through the charge's minimum of every cycle is removed, so the
       stack's lowest charge is the same (zero) in every cycle. The integration constant is
       unknown from a current; it is set so that the lowest charge is 0, the discharged stack.

    Returns ``(charge, report)``, ``report`` a list of what was done, with numbers.

    >>> t = np.linspace(0, 1, 100001); i = np.where((t * 10) % 1 < 0.5, 0.13, -0.13) + 0.02
    >>> q, rep = charge_from_current(t, i, freq=10.0)
    >>> round(float(q.max()) * 1e3, 2), abs(round(float(q.min()) * 1e3, 6))
    (6.5, 0.0)
    """
    t = np.asarray(t, dtype=float)
    i = np.asarray(current, dtype=float)
    report = []
    cyc = _cycle_slices(t, freq)
    if remove_offset:
        whole = slice(cyc[0].start, cyc[-1].stop)
        offset = float(np.mean(i[whole]))
        i = i - offset
        report.append(f"current offset {offset * 1e3:.3f} mA removed (mean over "
                      f"{len(cyc)} whole cycle(s))")
    q = np.concatenate([[0.0], np.cumsum(0.5 * (i[1:] + i[:-1]) * np.diff(t))])
    report.append("current integrated to charge (trapezoidal rule)")
    if remove_drift and freq is not None and len(cyc) >= 2:
        k = [c.start + int(np.argmin(q[c])) for c in cyc]
        slope, icpt = np.polyfit(t[k], q[k], 1)
        q = q - (slope * t + icpt)
        report.append(f"charge drift {slope * 1e3:.4f} mC/s removed (line through the "
                      f"{len(cyc)} cycle minima)")
    q = q - q[cyc[0]].min()
    report.append("charge shifted so that its lowest value in the first cycle is 0")
    return q, report


def unwrap_range(x: np.ndarray, half_range: float):
    """Undo the wrap of a vibrometer whose output jumps by its full span ``2 half_range``
    when the target leaves ``[-half_range, half_range)``. Returns ``(x, n_jumps)``.

    >>> x = np.array([2400.0, 2490.0, -2420.0, -2350.0]); y, n = unwrap_range(x, 2500.0)
    >>> y.tolist(), n
    ([2400.0, 2490.0, 2580.0, 2650.0], 1)
    """
    x = np.asarray(x, dtype=float)
    span = 2.0 * half_range
    jumps = int(np.sum(np.abs(np.diff(x)) > span / 2.0))
    return np.unwrap(x, period=span, discont=span / 2.0), jumps


def resample(t: np.ndarray, columns: dict[str, np.ndarray], rate: float):
    """Linear interpolation of every column onto a uniform grid at ``rate`` [Hz]."""
    n = int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1
    tn = t[0] + np.arange(n) / rate
    return tn, {k: np.interp(tn, t, v) for k, v in columns.items()}


def zero_phase_lowpass(x: np.ndarray, rate: float, cutoff: float, fundamental: float | None,
                       order: int = 4):
    """Butterworth low-pass run forwards and backwards (no phase shift).

    The cutoff must be at least 12.5 times the fundamental: the filter's gain at the 5th
    harmonic is then within 0.1 % of one (``1/(1+(f/fc)^(2 order))`` after two passes), so
    the harmonics that tables 5.1-5.2 compare are not distorted.
    """
    if fundamental is not None and cutoff < 12.5 * fundamental:
        raise InputError(f"low-pass cutoff {cutoff:g} Hz is below 12.5 x the fundamental "
                         f"{fundamental:g} Hz: it would distort the harmonics up to 5f; use "
                         f"at least {12.5 * fundamental:g} Hz or no filter")
    if cutoff >= rate / 2:
        raise ValueError(f"low-pass cutoff {cutoff:g} Hz must be below the Nyquist frequency "
                         f"{rate / 2:g} Hz")
    sos = signal.butter(order, cutoff, fs=rate, output="sos")
    return signal.sosfiltfilt(sos, x)


def triangle(phase: np.ndarray) -> np.ndarray:
    """Unit triangular wave: 0 at phase 0, 1 at phase 0.5, 0 at phase 1 (fig. 2.5)."""
    ph = np.mod(phase, 1.0)
    return np.where(ph <= 0.5, 2.0 * ph, 2.0 * (1.0 - ph))


def square_current_charge(t: np.ndarray, charge: np.ndarray, freq: float):
    """The ideal charge of a square-wave current source fitted to a recorded charge.

    A current amplifier driven by a square command gives a triangular charge (fig. 2.5); the
    charge rebuilt from a noisy shunt current wanders like a random walk (about 1-2 % of the
    stroke over a few cycles at 10 mA rms noise) and that error enters the model as a wrong
    drive. This fits ``q = A tri(f (t - t0)) + B`` to the recorded charge by least squares
    (``A, B`` linear, the delay ``t0`` by a scan of 400 values over a period and a bounded
    refinement) and returns the fitted waveform and ``(A, t0, B, rms misfit)``. Use it only
    when the amplifier really is a current source with a square command: the misfit says.

    >>> t = np.linspace(0, 0.6, 6001); q = 6.5e-3 * triangle(5 * (t - 0.01)) + 1e-4
    >>> q_fit, (A, t0, B, rms) = square_current_charge(t, q, 5.0)
    >>> round(A * 1e3, 6), round(t0 * 1e3, 4), round(B * 1e3, 6), rms < 1e-9 * A
    (6.5, 10.0, 0.1, True)
    """
    from scipy.optimize import minimize_scalar

    t = np.asarray(t, dtype=float)
    q = np.asarray(charge, dtype=float)
    T = 1.0 / freq

    def solve(t0: float):
        X = np.column_stack([triangle(freq * (t - t0)), np.ones_like(t)])
        coef, *_ = np.linalg.lstsq(X, q, rcond=None)
        r = q - X @ coef
        return float(r @ r), coef

    grid = np.linspace(-0.5 * T, 0.5 * T, 401)
    best = grid[int(np.argmin([solve(g)[0] for g in grid]))]
    step = grid[1] - grid[0]
    res = minimize_scalar(lambda g: solve(g)[0], bounds=(best - step, best + step),
                          method="bounded", options={"xatol": 1e-9 * T})
    t0 = float(res.x)
    sse, (A, B) = solve(t0)
    fitted = A * triangle(freq * (t - t0)) + B
    return fitted, (float(A), t0, float(B), float(np.sqrt(sse / q.size)))


def check_command_levels(command: np.ndarray, open_level: float, closed_level: float,
                         where: str) -> tuple[float, float]:
    """Refuses a valve command that the declared levels cannot decide, before it is
    thresholded (:func:`pzh.valves.schedule_from_commands` calls a sample open above 2/3 of
    the way from ``closed_level`` to ``open_level`` and closed below 1/3, and keeps the last
    state in between). The command's levels are its 0.5th and 99.5th percentiles (a spike
    or an edge does not count); each must lie on one side of the band between the two
    thresholds. Logic commands (0 and 1 V) against the default 6 V / -1.5 V never open:
    their 1 V lies in the band. ``where`` names the signal (file and column). Returns the
    observed ``(low, high)`` levels [V].

    >>> check_command_levels(np.r_[np.full(50, -1.5), np.full(50, 6.0)], 6.0, -1.5, "A")
    (-1.5, 6.0)
    >>> check_command_levels(np.r_[np.zeros(50), np.ones(50)], 6.0, -1.5, "f.csv, column 'B'")
    Traceback (most recent call last):
    ...
    pzh.conditioning.ConditioningError: f.csv, column 'B': the valve command switches between \
0 V and 1 V, but conditioning.closed_level = -1.5 V and open_level = 6 V call it open only \
above 3.5 V and closed below 1 V: its high level of 1 V is neither, so the valve never \
opens; set conditioning.open_level = "1 V" and closed_level = "0 V" (the command's levels)
    """
    if not open_level > closed_level:
        raise ConditioningError(f"{where}: conditioning.open_level = {open_level:g} V is not "
                                f"above closed_level = {closed_level:g} V; give the command "
                                "voltage that opens a valve as open_level")
    c = np.asarray(command, dtype=float)
    c = c[np.isfinite(c)]
    if c.size == 0:
        return float("nan"), float("nan")
    low, high = (float(v) for v in np.percentile(c, [0.5, 99.5]))
    span = open_level - closed_level
    lo_thr, hi_thr = closed_level + span / 3.0, closed_level + 2.0 * span / 3.0
    declared = (f"conditioning.closed_level = {closed_level:g} V and open_level = "
                f"{open_level:g} V call it open only above {hi_thr:.3g} V and closed below "
                f"{lo_thr:.3g} V")

    def undecided(v: float) -> bool:
        return lo_thr <= v <= hi_thr

    if high - low < 0.05 * span:  # one level: a valve held open or closed
        if undecided(0.5 * (low + high)):
            level = 0.5 * (low + high)
            raise ConditioningError(
                f"{where}: the valve command stays at {level:.3g} V, but {declared}: neither, "
                "so the valve is taken as closed throughout; set conditioning.open_level and "
                "closed_level to the levels the commands switch between (for logic "
                "commands: open_level = \"1 V\", closed_level = \"0 V\")")
        return low, high
    if undecided(high) or undecided(low):
        bad, which = (high, "high") if undecided(high) else (low, "low")
        then = "never opens" if which == "high" else "never closes once open"
        raise ConditioningError(
            f"{where}: the valve command switches between {low:.3g} V and {high:.3g} V, but "
            f"{declared}: its {which} level of {bad:.3g} V is neither, so the valve {then}; "
            f"set conditioning.open_level = \"{high:.3g} V\" and closed_level = "
            f"\"{low:.3g} V\" (the command's levels)")
    return low, high
