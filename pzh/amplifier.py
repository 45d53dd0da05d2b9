"""The amplifier as the shunt current shows it: level, phase, lag and mains pickup.

Thesis sec. 5.4.1 and fig. 5.3-5.5: the stack current is recorded through a shunt, with
noise of the order of the square wave itself. A real amplifier adds three things a fit
must not mistake for the unit:

- its **bandwidth**: the current follows the square command through a lag (first order,
  time constant ``tau``), which delays the charge by ``tau`` and rounds every corner of
  the triangle (:class:`pzh.drives.AmplifierDrive`);
- **mains pickup** on the shunt's leads: 50 or 60 Hz and its harmonics in the recording,
  not in the stack. Where ``k f`` equals the mains frequency the drive's own k-th harmonic
  and the pickup share a frequency; both are fitted together in one least squares, so
  the pickup there takes that harmonic and the drive's level and phase come from its
  other harmonics (subtracting the hum first would take the drive's harmonic with it);
- the **phase** at low frequency, where a level of tens of mA in hundreds of mA of noise
  locates the edges only to milliseconds: the valve commands, from the same controller
  clock, fix it far better (:func:`phase_from_valve_commands`).

:func:`estimate_square_drive` fits the level, the command's delay, the time constant, an
offset and the pickup to the current samples; every figure carries its standard error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import stats
from scipy.optimize import minimize_scalar

from pzh.drives import AmplifierDrive
from pzh.errors import InputError
from pzh.valves import parse_pattern

MAINS = (50.0, 60.0)
"""The mains frequencies looked for [Hz]."""
MAINS_HARMONICS = 3
"""Harmonics of the mains fitted (pickup from rectifiers and transformers has a 3rd)."""
MAINS_SPAN = 0.01
"""How far the mains frequency is searched from its nominal value (relative): large grids
hold it within +-0.2 %, small ones stray further; over a 2 s record a 0.1 Hz error turns the
pickup by 0.2 cycles. A frequency found at the edge of the search is not taken."""
LAG_MAX_STATED = 0.1
"""The largest stated time constant, in periods: :class:`pzh.drives.AmplifierDrive` sums the
last three corners' rounding, exact to 1e-7 of the stroke up to T/10."""


class DriveError(InputError):
    """The current holds no drive that pzh can estimate; the message says what was found."""
LAG_MAX_PERIODS = 1.0 / 20.0
"""The largest time constant estimated, in periods: beyond T/20 the amplifier is no longer
a square-current source at that frequency (its own response is the drive)."""
DELAY_PER_LAG = 0.69
"""Where no profile says it: a lagged step crosses zero ``ln 2`` time constants after the
command (:attr:`DriveEstimate.delay_per_lag`)."""
LAG_MAX = 2e-3
"""...and in seconds [s]: an amplifier of less than 80 Hz bandwidth is not a current source
for the tests of a unit run up to 90 Hz; a low-frequency test alone would otherwise trade a
time constant of many milliseconds against its delay. A stated ``time_constant`` may be
larger."""
DETECTION = 1e-3
"""False-alarm probability of reporting pickup in a record without any."""


@dataclass(frozen=True)
class MainsPickup:
    """Mains interference fitted beside the drive: frequency [Hz] and the amplitude [A] of
    each harmonic, with standard errors; ``coincident`` names the drive's harmonics that
    fall within a frequency bin of one of them."""

    freq: float
    amplitude: tuple[float, ...]
    amplitude_se: tuple[float, ...]
    coincident: tuple[int, ...] = ()

    def describe(self) -> str:
        amps = ", ".join(f"{a * 1e3:.3g} +- {s * 1e3:.2g}" for a, s in
                         zip(self.amplitude, self.amplitude_se, strict=True))
        text = f"mains pickup at {self.freq:.3f} Hz: {amps} mA (harmonics 1-{len(self.amplitude)})"
        if self.coincident:
            text += (f"; on the drive's {', '.join(map(_ordinal, self.coincident))} "
                     "harmonic, which the pickup takes there (the level and phase come from "
                     "the other harmonics)")
        return text


def _ordinal(k: int) -> str:
    return f"{k}{'th' if 10 <= k % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(k % 10, 'th')}"


@dataclass(frozen=True)
class DriveEstimate:
    """The square-wave current drive fitted to the stack current samples (not to their
    integral): the command's level ``I0 = 2 Q_pp f`` and delay, the amplifier's time
    constant, an offset and the mains pickup.

    ``delay`` is where the command's triangle is zero; the charge itself is later by the
    time constant (``charge_delay``). ``delay_se`` is the delay's standard error at the
    time constant held, ``charge_delay_se`` the charge delay's with the time constant's own
    error in it (both, where the phase came from the valve commands, ``phase_source``,
    those of the commands). The
    level's error is the least-squares sandwich with the residual's own smoothed spectrum;
    the time constant's is read off its profile (the sum of squares one noise variance up).
    ``misfit`` is the rms of the residual's periodic part (averaged over the cycles in
    ``misfit_bins`` phase bins) over what the noise alone leaves there: about 1 where the
    model of the amplifier holds, above where it does not (:func:`misfit_threshold`)."""

    freq: float  # [Hz]
    charge_pp: float  # Q_pp [C]
    charge_pp_se: float
    delay: float  # [s]: the command's triangle is zero at t = delay
    delay_se: float
    offset: float  # mean current [A]
    noise_rms: float  # residual rms [A]
    misfit: float
    cycles: int
    time_constant: float = 0.0  # [s]
    time_constant_se: float = 0.0
    time_constant_source: str = "current"  # "current", "stated", "pooled" or "none"
    charge_delay_se: float = 0.0
    delay_per_lag: float = 0.69
    """How the command's delay the current fixes moves with the time constant (``-dd/dtau``
    along the profile, about 0.6-0.7: the edges sit where the lagged current crosses zero);
    0 where the phase came from the valve commands."""
    phase_source: str = "current"  # "current" or "valves"
    mains: MainsPickup | None = None
    misfit_bins: int = 0
    notes: tuple[str, ...] = field(default=())

    @property
    def relative_se(self) -> float:
        return self.charge_pp_se / self.charge_pp

    @property
    def charge_delay(self) -> float:
        """Where the charge's straight parts cross zero [s]: ``delay + tau``."""
        return self.delay + self.time_constant

    @property
    def drive(self) -> AmplifierDrive:
        return AmplifierDrive(self.freq, self.charge_pp, self.delay, self.time_constant)

    def corners(self, t0: float, t1: float) -> np.ndarray:
        """The charge's corners and their rounding's knots in ``[t0, t1]`` [s]."""
        return self.drive.corners(t0, t1)

    def charge(self, t: np.ndarray) -> np.ndarray:
        """The estimated charge [C] at ``t`` (0 for the discharged stack)."""
        return self.drive.charge(t)

    def describe(self) -> str:
        lag = ("no lag" if self.time_constant_source == "none" else
               f"time constant {self.time_constant * 1e3:.3g} +- "
               f"{self.time_constant_se * 1e3:.2g} ms ({self.time_constant_source})")
        text = (f"square-current drive {self.charge_pp * 1e3:.4g} "
                f"+- {self.charge_pp_se * 1e3:.2g} mC p-p ({self.relative_se * 100:.2g} %), "
                f"delay {self.delay * 1e3:.3f} +- {self.delay_se * 1e3:.2g} ms (phase from "
                f"the {'valve commands' if self.phase_source == 'valves' else 'current'}), "
                f"{lag}, offset {self.offset * 1e3:.3g} mA, residual "
                f"{self.noise_rms * 1e3:.3g} mA rms, misfit {self.misfit:.2f} over "
                f"{self.cycles} cycle(s)")
        if self.mains is not None:
            text += "; " + self.mains.describe()
        for n in self.notes:
            text += "; " + n
        return text


def misfit_threshold(bins: int, tests: int, alpha: float = 0.01) -> float:
    """The misfit white noise stays below with probability ``1 - alpha`` in every one of
    ``tests`` tests (Bonferroni): ``sqrt(chi2_bins(1 - alpha/tests) / bins)``."""
    return math.sqrt(stats.chi2.ppf(1 - alpha / max(tests, 1), max(bins, 1)) / max(bins, 1))


def _smoothed_periodogram(e: np.ndarray, half_width: int = 32) -> np.ndarray:
    """The residual's spectrum on the FFT bins, as ``|E_k|^2 / N`` averaged over
    ``2 half_width + 1`` neighbouring bins (circularly): white noise of variance s^2 gives s^2."""
    P = np.abs(np.fft.fft(e)) ** 2 / e.size
    k = 2 * half_width + 1
    padded = np.concatenate([P[-half_width:], P, P[:half_width]])
    return np.convolve(padded, np.ones(k) / k, mode="valid")


class _Design:
    """The current's least squares at a given mains frequency: the offset and the pickup's
    columns projected out once, so that each trial delay and lag costs one column."""

    def __init__(self, t: np.ndarray, i: np.ndarray, freq: float, dt: float,
                 mains: float | None) -> None:
        self.t, self.i, self.freq, self.dt, self.mains = t, i, freq, dt, mains
        cols = [np.ones_like(t)]
        if mains is not None:
            for h in range(1, MAINS_HARMONICS + 1):
                w = 2 * np.pi * h * mains * (t - t[0])
                # the sample's cell mean of the sinusoid, as for the drive
                c = np.sinc(h * mains * dt)
                cols += [c * np.cos(w), c * np.sin(w)]
        self.N = np.column_stack(cols)
        self.Qn, _ = np.linalg.qr(self.N)
        self.ip = i - self.Qn @ (self.Qn.T @ i)
        self.sii = float(self.ip @ self.ip)

    def column(self, delay: float, tau: float) -> np.ndarray:
        """The current of a unit drive (1 C p-p) at each sample, averaged over its cell."""
        return AmplifierDrive(self.freq, 1.0, delay, tau).cell_current(self.t, self.dt)

    def sse(self, delay: float, tau: float) -> float:
        x = self.column(delay, tau)
        xp = x - self.Qn @ (self.Qn.T @ x)
        sxx = float(xp @ xp)
        return self.sii - float(xp @ self.ip) ** 2 / sxx

    def solve(self, delay: float, tau: float):
        """``(level, nuisance coefficients, residual)`` at ``delay``, ``tau``."""
        x = self.column(delay, tau)
        X = np.column_stack([x, self.N])
        coef, *_ = np.linalg.lstsq(X, self.i, rcond=None)
        return float(coef[0]), coef[1:], self.i - X @ coef


def _best_delay(d: _Design, tau: float, around: float, half: float) -> tuple[float, float]:
    """The delay minimising the sum of squares within ``around +- half`` at lag ``tau``: 13
    values across the bracket, then a bounded search within a step of the best (in noise
    the sum of squares has local minima a sample or two apart)."""
    grid = around + np.linspace(-half, half, 13)
    vals = [d.sse(g, tau) for g in grid]
    k = int(np.argmin(vals))
    step = grid[1] - grid[0]
    res = minimize_scalar(lambda g: d.sse(g, tau), bounds=(grid[k] - step, grid[k] + step),
                          method="bounded", options={"xatol": 2e-3 * d.dt})
    if res.fun < vals[k]:
        return float(res.x), float(res.fun)
    return float(grid[k]), float(vals[k])


def _scan_delay(d: _Design, tau: float) -> float:
    """The delay over a whole period (400 values) and refined."""
    T = 1.0 / d.freq
    grid = d.t[0] + np.linspace(0.0, T, 401)[:-1]
    sse = [d.sse(g, tau) for g in grid]
    best = grid[int(np.argmin(sse))]
    return _best_delay(d, tau, best, grid[1] - grid[0])[0]


def _mains(t: np.ndarray, i: np.ndarray, freq: float, dt: float, delay: float,
           stated: float | None) -> float | None:
    """The mains frequency in the record: the stated one refined, or the one of
    :data:`MAINS` whose pickup lowers the sum of squares most, if that is more than white
    noise does by chance (:data:`DETECTION`); None where there is none."""
    base = _Design(t, i, freq, dt, None)
    sse0 = base.sse(delay, 0.0)
    sigma2 = sse0 / t.size
    best, best_sse = None, sse0
    if stated:
        return stated  # as stated: the user knows the grid
    for nominal in MAINS:
        span = MAINS_SPAN * nominal
        if nominal * MAINS_HARMONICS >= 0.5 / dt:
            continue
        grid = nominal + np.linspace(-span, span, 41)
        vals = [_Design(t, i, freq, dt, m).sse(delay, 0.0) for m in grid]
        k = int(np.argmin(vals))
        if k in (0, grid.size - 1):
            continue  # at the edge of the search: not this mains
        res = minimize_scalar(lambda m: _Design(t, i, freq, dt, m).sse(delay, 0.0),
                              bounds=(grid[k - 1], grid[k + 1]),
                              method="bounded", options={"xatol": 1e-6 * nominal})
        if res.fun < best_sse:
            best, best_sse = float(res.x), float(res.fun)
    if best is None:
        return None
    # a frequency searched on two nominal values: the false-alarm rate over both
    threshold = stats.chi2.ppf(1 - DETECTION / len(MAINS), 2 * MAINS_HARMONICS + 1)
    return best if (sse0 - best_sse) / sigma2 > threshold else None


def _lag_profile(d: _Design, delay: float, tau_max: float):
    """The time constant minimising the sum of squares (the command's delay refined at each,
    near the lag-free estimate ``delay`` less 0.6-1 time constants: the lagged edges cross
    zero 0.69 tau after the command), and its profile ``tau -> (delay, sse)``."""
    centroid = delay

    def prof(tau: float) -> tuple[float, float]:
        return _best_delay(d, tau, centroid - 0.8 * tau, 0.4 * tau + 3 * d.dt)

    grid = tau_max * (np.arange(25) / 24.0) ** 2
    vals = np.array([prof(g)[1] for g in grid])
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = minimize_scalar(lambda g: prof(g)[1], bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-3 * d.dt})
    tau = float(res.x) if res.fun < vals[k] else float(grid[k])
    return tau, prof, (grid, vals)


def estimate_square_drive(t: np.ndarray, current: np.ndarray, freq: float,
                          time_constant: float | None = None,
                          mains: float | str | None = "auto",
                          start: DriveEstimate | None = None) -> DriveEstimate:
    """Fit the current of a square command through the amplifier's lag, an offset and the
    mains pickup to the current samples [A] (thesis sec. 5.4.1).

    The model of each sample is the current of :class:`pzh.drives.AmplifierDrive` averaged
    over its cell (so the delay is resolved inside a sample) plus ``B`` plus
    ``sum_h a_h cos(2 pi h f_m t) + b_h sin(...)`` for the first :data:`MAINS_HARMONICS`
    harmonics of the mains: the level and the nuisances are linear, the delay is scanned over
    a period and refined, the mains frequency found near 50 or 60 Hz (``mains = "auto"``; a
    number states it, None leaves pickup out), and the time constant found on its profile in
    ``[0, min(T/20, 2 ms)]`` (``time_constant`` states it instead). Only whole cycles are used.
    ``start``, an estimate of the same record, gives the mains frequency and the delay to
    refine instead of searching for them again.

    The level's standard error is about ``sigma / (I0 sqrt N)`` relative (7 % from 6 cycles
    at 3 Hz with 400 mA rms at 10 kHz); the delay's is that of a step located in noise, at
    least (``sqrt(26) (sigma / 2 I0)^2`` samples over the number of edges, Yao 1987); the
    time constant's half the width of the profile's interval where the sum of squares is
    within one noise variance (times the ratio of the delay's sandwich to its white-noise
    variance, so coloured noise widens it).

    >>> t = np.arange(0, 1.0, 1e-4); q = AmplifierDrive(5.0, 6.5e-3, 0.0123).charge(t)
    >>> i = np.gradient(q, t) + 0.015 + np.random.default_rng(1).normal(0, 0.4, t.size)
    >>> d = estimate_square_drive(t, i, 5.0)
    >>> abs(d.charge_pp / 6.5e-3 - 1) < 3 * d.relative_se, 0.05 < d.relative_se < 0.09
    (True, True)
    >>> abs(d.charge_delay - 0.0123) < 3 * d.charge_delay_se, d.mains is None
    (True, True)
    """
    from pzh.conditioning import _cycle_slices

    t = np.asarray(t, dtype=float)
    i = np.asarray(current, dtype=float)
    cyc = _cycle_slices(t, freq)
    whole = slice(cyc[0].start, cyc[-1].stop)
    t, i = t[whole], i[whole]
    dt = float(np.median(np.diff(t)))
    T = 1.0 / freq
    notes = []
    if t.size < 8 or not np.all(np.isfinite(i)):
        raise DriveError("the current has fewer than 8 finite samples over whole cycles")
    if np.ptp(i) <= 0:
        raise DriveError(f"the current is constant ({i[0] * 1e3:.4g} mA): no square wave to "
                         "estimate the drive from; check the current's column")
    if time_constant is not None and not 0 <= time_constant <= LAG_MAX_STATED * T:
        raise DriveError(f"a time constant of {time_constant * 1e3:.3g} ms is beyond T/10 "
                         f"({LAG_MAX_STATED * T * 1e3:.3g} ms) at {freq:g} Hz: the amplifier "
                         "is no longer a square-current source; record the stack voltage and "
                         "take it as the drive (drive = \"voltage\")")

    if start is not None:
        fm = start.mains.freq if start.mains is not None else None
        des = _Design(t, i, freq, dt, fm)
        d0 = start.delay + start.delay_per_lag * start.time_constant  # the lag-free one
    else:
        d0 = _scan_delay(_Design(t, i, freq, dt, None), 0.0)
        if mains == "auto":
            fm = _mains(t, i, freq, dt, d0, None)
        elif mains is None or mains == "none":
            fm = None
        else:
            fm = _mains(t, i, freq, dt, d0, float(mains))
        des = _Design(t, i, freq, dt, fm)
        if fm is not None:
            d0 = _scan_delay(des, 0.0)
    tau_max = min(LAG_MAX_PERIODS * T, LAG_MAX)
    if time_constant is None:
        tau, prof, (grid, vals) = _lag_profile(des, d0, tau_max)
        source = "current"
        delay = prof(tau)[0]
    else:
        tau = float(time_constant)
        prof = None
        source = "stated"
        delay = _scan_delay(des, tau) if tau > 0 or start is not None else d0
    A, coef, e = des.solve(delay, tau)
    if A < 0:  # the same wave half a period later, with the opposite sign
        delay, A = delay + 0.5 * T, -A
        A, coef, e = des.solve(delay, tau)
    if not A > 0:
        raise DriveError("the current holds no square wave at the declared frequency; "
                         "check experiment.frequency and the current's column")
    # the linearised covariance of (level, nuisances, delay): sandwich with the residual's
    # own spectrum
    x = des.column(delay, tau)
    h = 1e-3 * dt
    g = A * (des.column(delay + h, tau) - des.column(delay - h, tau)) / (2 * h)
    J = np.column_stack([x, des.N, g])
    JtJ_inv = np.linalg.inv(J.T @ J)
    S = _smoothed_periodogram(e)
    F = np.fft.fft(J, axis=0)
    meat = (F.conj().T * S) @ F / t.size
    cov = JtJ_inv @ meat.real @ JtJ_inv
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    white = np.sqrt(np.maximum(np.diag(JtJ_inv), 0.0)) * np.std(e)
    colour = float(se[-1] / white[-1]) if white[-1] > 0 else 1.0
    n = len(cyc)
    # the step located in noise (the edges are steps where the lag is below a sample)
    step = 4.0 * freq * A
    walk = math.sqrt(26.0) * (np.std(e) / step) ** 2 / (2 * n) * dt
    delay_cond_se = float(max(se[-1], walk))
    # the time constant's error from its profile
    tau_se = 0.0
    if prof is not None:
        sigma2 = float(e @ e) / e.size * colour**2
        base = prof(tau)[1]

        def rise(g: float) -> float:
            return (prof(g)[1] - base) / sigma2 - 1.0

        hi_end = min(tau_max, tau + max(tau, 5 * dt))
        up = tau_max if rise(hi_end) < 0 else _root(rise, tau, hi_end)
        down = 0.0 if tau == 0 or rise(0.0) < 0 else _root(rise, 0.0, tau)
        # a profile with more than one valley: every time constant within one noise
        # variance of the best counts
        inside = (vals - base) / sigma2 <= 1.0
        within = grid[inside]
        if within.size:
            up, down = max(up, float(within.max())), min(down, float(within.min()))
        tau_se = float(max(up - tau, tau - down))
        if up >= tau_max and rise(tau_max) < 0:
            notes.append(f"the current does not bound the time constant below T/20 "
                         f"({tau_max * 1e3:.3g} ms)")
        hd = max(0.2 * tau_se, 0.05 * dt)
        a, b = min(tau + hd, tau_max), max(tau - hd, 0.0)
        kappa = float(np.clip(-(prof(a)[0] - prof(b)[0]) / (a - b), 0.0, 1.5))
    else:
        kappa = start.delay_per_lag if start is not None else DELAY_PER_LAG
    # the charge's delay moves by (1 - kappa) dtau along the profile
    charge_delay_se = math.hypot(delay_cond_se, (1.0 - kappa) * tau_se)
    pickup = None
    if fm is not None:
        amp, amp_se = [], []
        for k in range(MAINS_HARMONICS):
            a, b = coef[1 + 2 * k], coef[2 + 2 * k]
            amp.append(float(math.hypot(a, b)))
            sa, sb = se[2 + 2 * k], se[3 + 2 * k]
            amp_se.append(float(math.sqrt((a * sa) ** 2 + (b * sb) ** 2) / max(amp[-1], 1e-30))
                          if amp[-1] > 0 else float(sa))
        res_bin = 1.0 / (t[-1] - t[0] + dt)
        coincident = tuple(sorted({round(hh * fm / freq) for hh in range(1, MAINS_HARMONICS + 1)
                                   if abs(hh * fm - round(hh * fm / freq) * freq) < res_bin
                                   and round(hh * fm / freq) % 2 == 1}))
        pickup = MainsPickup(float(fm), tuple(amp), tuple(amp_se), coincident)
    if se[0] > 0 and A < 3 * se[0]:
        raise DriveError(f"the square wave's level {A * 1e3:.3g} mC p-p is within 3 standard "
                         f"errors ({se[0] * 1e3:.2g} mC) of none: the current holds no drive "
                         "pzh can find at the declared frequency; check experiment.frequency "
                         "and the current's column and unit")
    misfit, bins = _misfit(t, e, freq, n)
    delay = float(np.mod(delay + 0.5 * T, T) - 0.5 * T)  # in [-T/2, T/2)
    return DriveEstimate(freq=freq, charge_pp=float(A), charge_pp_se=float(se[0]),
                         delay=delay, delay_se=delay_cond_se, offset=float(coef[0]),
                         noise_rms=float(np.std(e)), misfit=misfit, cycles=n,
                         time_constant=float(tau), time_constant_se=tau_se,
                         time_constant_source=source, charge_delay_se=charge_delay_se,
                         delay_per_lag=kappa,
                         mains=pickup, misfit_bins=bins, notes=tuple(notes))


def _root(fun, a: float, b: float) -> float:
    from scipy.optimize import brentq

    return float(brentq(fun, a, b, xtol=1e-3 * max(b - a, 1e-12)))


def _misfit(t: np.ndarray, e: np.ndarray, freq: float, cycles: int) -> tuple[float, int]:
    """The residual's periodic part against the noise: the residual averaged in about 50
    bins of the drive's phase over every cycle, ``sqrt(sum n_b m_b^2 / sigma^2 / B)``
    (``sigma`` what is left about the bin means); chi-square over ``B`` for white noise."""
    if cycles < 2:
        return float("nan"), 0
    samples_per_cycle = t.size / cycles
    bins = int(min(50, max(4, samples_per_cycle // 2)))
    phase = np.mod(freq * (t - t[0]), 1.0)
    b = np.minimum((phase * bins).astype(int), bins - 1)
    count = np.bincount(b, minlength=bins)
    mean = np.bincount(b, weights=e, minlength=bins) / np.maximum(count, 1)
    rest = e - mean[b]
    sigma2 = float(rest @ rest) / max(e.size - bins, 1)
    chi2 = float(np.sum(count * mean**2)) / sigma2
    return float(math.sqrt(chi2 / bins)), bins


def pool_time_constants(estimates: list[DriveEstimate]) -> tuple[float, float, float]:
    """One amplifier behind several tests: the inverse-variance mean of their time
    constants, its standard error and the chi-square probability that they scatter as much
    by chance (below 0.001: not one amplifier, or not a first-order lag)."""
    est = [e for e in estimates if e.time_constant_source == "current" and e.time_constant_se > 0]
    if not est:
        return 0.0, 0.0, 1.0
    w = np.array([1.0 / e.time_constant_se**2 for e in est])
    x = np.array([e.time_constant for e in est])
    mean = float(np.sum(w * x) / np.sum(w))
    chi2 = float(np.sum(w * (x - mean) ** 2))
    p = float(stats.chi2.sf(chi2, len(est) - 1)) if len(est) > 1 else 1.0
    return mean, float(1.0 / math.sqrt(np.sum(w))), p


def with_time_constant(t: np.ndarray, current: np.ndarray, est: DriveEstimate, tau: float,
                       tau_se: float, source: str) -> DriveEstimate:
    """``est`` re-fitted with the time constant held at ``tau`` (pooled or stated): the
    level and the delay again, the pickup at the frequency already found."""
    new = estimate_square_drive(t, current, est.freq, time_constant=tau, start=est)
    return replace(new, time_constant_se=tau_se, time_constant_source=source,
                   delay_per_lag=est.delay_per_lag,
                   notes=new.notes + tuple(n for n in est.notes
                                           if not n.startswith("phase from")),
                   charge_delay_se=math.hypot(new.delay_se, (1 - est.delay_per_lag) * tau_se))


def phase_from_valve_commands(windows: dict[str, list[tuple[float, float]]],
                              pattern: str, freq: float, t0: float, sample: float
                              ) -> tuple[float, float, int]:
    """The drive command's delay (the triangle's zero, as :class:`DriveEstimate.delay`)
    from the recorded valve command windows of a test whose pattern fixes where in the
    drive's period every edge lies (a pumping pattern, ``pzh.valves``): every finite edge
    ``e`` gives ``e - t0 - a T`` modulo the period ``T``, ``a`` the phase of the same valve's
    edge of the same kind (opening or closing) in the pattern; the delay is their circular
    mean in ``[-T/2, T/2)``, its standard error their scatter over ``sqrt(n)`` (at least a
    twelfth of a sample's, the edges being interpolated to a fraction of a sample). An edge
    is matched to the nearest of its kind, so the delay must lie within half the shortest
    gap between a valve's openings (half a period where it opens once a period).
    Returns ``(delay, standard error, edges used)``.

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
        pw = p.windows.get(v, ())
        for a, b in wins:
            for e, phases in ((a, [w[0] for w in pw]), (b, [w[1] for w in pw])):
                if not np.isfinite(e):
                    continue
                cand = [((e - t0 - ph * T + T / 2) % T) - T / 2 for ph in phases]
                if cand:
                    shifts.append(min(cand, key=abs))
    if not shifts:
        raise InputError(f"no valve command edge to take the phase from (pattern {pattern}: "
                         "its valves hold still); take it from the current, "
                         "phase = \"current\"")
    ang = 2 * np.pi * np.asarray(shifts) / T
    mean = float(np.angle(np.mean(np.exp(1j * ang))) * T / (2 * np.pi))
    dev = ((np.asarray(shifts) - mean + T / 2) % T) - T / 2
    se = max(float(np.std(dev)) / math.sqrt(len(shifts)), sample / 12 / math.sqrt(len(shifts)))
    return mean, se, len(shifts)
