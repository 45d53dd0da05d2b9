"""Signal conditioning of lab traces: each step a small function that says what it did.

Thesis sec. 5.4.1 and fig. 5.5-5.6: the shunt current is noisy, and integrating it as it is
gives a charge that drifts; that drift must never reach the model. Fig. 5.30: the laser
vibrometer wraps when the piston leaves its range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from pzh.valves import parse_pattern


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
        raise ValueError(f"low-pass cutoff {cutoff:g} Hz is below 12.5 x the fundamental "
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


def _cell_mean_square(t: np.ndarray, dt: float, freq: float, t0: float) -> np.ndarray:
    """Mean over each sample's cell ``[t - dt/2, t + dt/2]`` of the unit square current whose
    integral is ``triangle(freq (t - t0)) / (2 freq)`` (+1 while the charge rises)."""
    a = triangle(freq * (t - 0.5 * dt - t0))
    b = triangle(freq * (t + 0.5 * dt - t0))
    return (b - a) / (2.0 * freq * dt)


def _smoothed_periodogram(e: np.ndarray, half_width: int = 32) -> np.ndarray:
    """The residual's spectrum on the FFT bins, as ``|E_k|^2 / N`` averaged over
    ``2 half_width + 1`` neighbouring bins (circularly): white noise of variance s^2 gives s^2."""
    P = np.abs(np.fft.fft(e)) ** 2 / e.size
    k = 2 * half_width + 1
    padded = np.concatenate([P[-half_width:], P, P[:half_width]])
    return np.convolve(padded, np.ones(k) / k, mode="valid")


@dataclass(frozen=True)
class DriveEstimate:
    """A square-wave current drive fitted to the stack current samples (not to their
    integral): level ``I0 = 2 Q_pp f``, delay ``t0`` of the triangle's zero, offset.

    The level's standard error is the least-squares sandwich with the residual's own
    smoothed spectrum (not an assumption of white noise); the delay's is that of a step
    located in noise (:func:`estimate_square_drive`). ``misfit`` is the rms of the residual's
    periodic part (averaged over the cycles, in about 50 phase bins) over what the noise
    alone leaves there: about 1 for a square-wave source, well above 1 where the amplifier
    is not one (then the estimate is not the drive)."""

    freq: float  # [Hz]
    charge_pp: float  # Q_pp [C]
    charge_pp_se: float
    delay: float  # t0 [s]: the charge is Q_pp triangle(f (t - t0))
    delay_se: float
    offset: float  # mean current [A]
    noise_rms: float  # residual rms [A]
    misfit: float
    cycles: int

    @property
    def relative_se(self) -> float:
        return self.charge_pp_se / self.charge_pp

    def corners(self, t0: float, t1: float) -> np.ndarray:
        """The charge's corners (the current's steps) in ``[t0, t1]`` [s]."""
        k = np.arange(np.floor(2 * self.freq * (t0 - self.delay)),
                      np.ceil(2 * self.freq * (t1 - self.delay)) + 1)
        c = self.delay + k / (2 * self.freq)
        return c[(c >= t0) & (c <= t1)]

    def charge(self, t: np.ndarray) -> np.ndarray:
        """The estimated triangular charge [C] at ``t`` (0 for the discharged stack)."""
        return self.charge_pp * triangle(self.freq * (np.asarray(t, float) - self.delay))

    def describe(self) -> str:
        return (f"square-current drive {self.charge_pp * 1e3:.4g} "
                f"+- {self.charge_pp_se * 1e3:.2g} mC p-p ({self.relative_se * 100:.2g} %), "
                f"delay {self.delay * 1e3:.3f} +- {self.delay_se * 1e3:.2g} ms, offset "
                f"{self.offset * 1e3:.3g} mA, residual {self.noise_rms * 1e3:.3g} mA rms, "
                f"misfit {self.misfit:.2f} over {self.cycles} cycle(s)")


def estimate_square_drive(t: np.ndarray, current: np.ndarray, freq: float) -> DriveEstimate:
    """Fit ``i = 2 f Q_pp sq(f (t - t0)) + B`` to the current samples [A] (sec. 5.4.1).

    The charge's random walk comes from integrating white noise; the current itself is
    white, so the level fitted to it is unbiased, with a standard error of about
    ``sigma / (I0 sqrt(N))`` relative (1 % from 20 cycles at 50 Hz, 7 % from 6 cycles at
    3 Hz with 400 mA rms at 10 kHz). Each sample is modelled as the mean of the square wave
    over its cell, so the delay is resolved inside a sample; it is scanned over a period
    (400 values) and refined (bounded scalar search). Only whole cycles are used.

    >>> t = np.arange(0, 1.0, 1e-4); q = 6.5e-3 * triangle(5 * (t - 0.0123))
    >>> i = np.gradient(q, t) + 0.015 + np.random.default_rng(1).normal(0, 0.4, t.size)
    >>> d = estimate_square_drive(t, i, 5.0)
    >>> round(0.4 / (2 * 5.0 * 6.5e-3 * 8000**0.5), 3)  # sigma/(I0 sqrt N), 4 cycles
    0.069
    >>> abs(d.charge_pp / 6.5e-3 - 1) < 3 * d.relative_se, 0.05 < d.relative_se < 0.09
    (True, True)
    >>> abs(d.delay - 0.0123) < 3 * d.delay_se, round(d.delay_se * 1e3, 1)  # ms
    (True, 0.7)
    """
    from scipy.optimize import minimize_scalar

    t = np.asarray(t, dtype=float)
    i = np.asarray(current, dtype=float)
    cyc = _cycle_slices(t, freq)
    whole = slice(cyc[0].start, cyc[-1].stop)
    t, i = t[whole], i[whole]
    dt = float(np.median(np.diff(t)))
    T = 1.0 / freq

    ic = i - i.mean()
    sii = float(ic @ ic)

    def solve(t0: float):
        x = 2.0 * freq * _cell_mean_square(t, dt, freq, t0)
        xc = x - x.mean()
        sxx = float(xc @ xc)
        A = float(xc @ ic) / sxx
        X = np.column_stack([x, np.ones_like(t)])
        return sii - A * A * sxx, (A, i.mean() - A * x.mean()), X

    grid = t[0] + np.linspace(0.0, T, 401)[:-1]
    sse = [solve(g)[0] for g in grid]
    best = grid[int(np.argmin(sse))]
    step = grid[1] - grid[0]
    res = minimize_scalar(lambda g: solve(g)[0], bounds=(best - step, best + step),
                          method="bounded", options={"xatol": 1e-6 * dt})
    t0 = float(res.x)
    _, (A, B), X = solve(t0)
    if A < 0:  # the same wave half a period later, with the opposite sign
        t0, A = t0 + 0.5 * T, -A
        X[:, 0] = -X[:, 0]
    e = i - A * X[:, 0] - B
    # the delay's column: d(model)/d t0, by a central difference of the cell means
    h = 1e-3 * dt
    g = A * 2.0 * freq * (_cell_mean_square(t, dt, freq, t0 + h)
                          - _cell_mean_square(t, dt, freq, t0 - h)) / (2 * h)
    J = np.column_stack([X[:, 0], X[:, 1], g])
    JtJ_inv = np.linalg.inv(J.T @ J)
    S = _smoothed_periodogram(e)
    F = np.fft.fft(J, axis=0)
    meat = (F.conj().T * S) @ F / t.size
    cov = JtJ_inv @ meat.real @ JtJ_inv
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # periodic part of the residual: its mean over the cycles, phase by phase
    n = len(cyc)
    per = int(round(T / dt))
    if n >= 2 and per * n <= e.size:
        cells = e[: per * n].reshape(n, per)
        folded = cells.mean(axis=0)
        noise = np.std(cells - folded) * math.sqrt(n / (n - 1))  # what is not periodic
        m = max(1, per // 50)  # about 50 phase bins, each the mean of m samples per cycle
        bins = folded[: per // m * m].reshape(-1, m).mean(axis=1)
        misfit = float(np.sqrt(np.mean(bins**2)) / (noise / math.sqrt(n * m)))
    else:
        misfit = float("nan")
    # The delay sits on the edges: a step of 2 I0 in noise sigma is located to
    # sqrt(26) (sigma / 2 I0)^2 samples (the argmax of a two-sided random walk with drift,
    # Yao 1987), n edges together to 1/n of that; the linearised error (the column g, one
    # sample per edge) holds only where that is below a sample (clean currents).
    step = 4.0 * freq * A
    edges = 2 * n
    walk = math.sqrt(26.0) * (np.std(e) / step) ** 2 / edges * dt
    t0 = float(np.mod(t0 + 0.5 * T, T) - 0.5 * T)  # in [-T/2, T/2)
    return DriveEstimate(freq=freq, charge_pp=float(A), charge_pp_se=float(se[0]), delay=t0,
                         delay_se=float(max(se[2], walk)), offset=float(B),
                         noise_rms=float(np.std(e)), misfit=misfit, cycles=n)


def phase_from_valve_commands(windows: dict[str, list[tuple[float, float]]],
                              pattern: str, freq: float, t0: float, sample: float
                              ) -> tuple[float, float, int]:
    """The drive's delay (the triangle's zero, as :class:`DriveEstimate.delay`) from the
    recorded valve command windows of a test whose pattern fixes where in the drive's
    period every edge lies (a pumping pattern, ``pzh.valves``): every finite edge ``e``
    gives ``e - t0 - a T`` modulo the period ``T``, ``a`` its pattern phase; the delay is
    their circular mean in ``[-T/2, T/2)``, its standard error their scatter over
    ``sqrt(n)`` (at least a twelfth of a sample's, the edges being interpolated to a fraction
    of a sample). Each edge is matched to the nearest edge of the pattern, so the delay must
    lie within half the shortest gap between the pattern's edges (an eighth of a period for
    offset25). Returns ``(delay, standard error, edges used)``.

    offset25 BA at 10 Hz (B commanded over 0.2-0.45 T, A over 0.7-0.95 T), 5 ms late:

    >>> d, se, n = phase_from_valve_commands(
    ...     {"B": [(0.025, 0.05)], "A": [(0.075, 0.1)]}, "offset25-BA", 10.0, 0.0, 1e-4)
    >>> round(d, 6), n
    (0.005, 4)
    """
    p = parse_pattern(pattern)
    T = 1.0 / freq
    shifts = []
    for v, wins in windows.items():
        phases = [x for ab in p.windows.get(v, ()) for x in ab]
        for a, b in wins:
            for e in (a, b):
                if not np.isfinite(e):
                    continue
                cand = [((e - t0 - ph * T + T / 2) % T) - T / 2 for ph in phases]
                if cand:
                    shifts.append(min(cand, key=abs))
    if not shifts:
        raise ValueError(f"no valve command edge to take the phase from (pattern {pattern}: "
                         "its valves hold still); take it from the current, "
                         "phase = \"current\"")
    ang = 2 * np.pi * np.asarray(shifts) / T
    mean = float(np.angle(np.mean(np.exp(1j * ang))) * T / (2 * np.pi))
    dev = ((np.asarray(shifts) - mean + T / 2) % T) - T / 2
    se = max(float(np.std(dev)) / math.sqrt(len(shifts)), sample / 12 / math.sqrt(len(shifts)))
    return mean, se, len(shifts)
