"""Stack drives: what the amplifier does to the stack, as a piecewise-linear drive state.

The DAE integrates the drive state ``w`` (stack charge, or stack voltage under voltage control)
from a *rate* that is constant on each interval of the time grid. That represents exactly an
ideal square-wave current (a triangular charge, thesis fig. 2.5), a sampled charge or voltage
interpolated linearly, and a sampled current integrated with the trapezoidal rule. Corners of
the waveform fall on grid points, so the integrator never steps across a kink.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pzh.errors import InputError

DriveKind = Literal["charge", "current", "voltage"]


@dataclass(frozen=True)
class Drive:
    """A drive on a time grid: ``w(t_k)`` at the knots, linear in between.

    ``kind`` says what ``w`` is: ``"charge"`` [C] (also for current drives, which are
    integrated to charge) or ``"voltage"`` [V].
    """

    t: np.ndarray
    w: np.ndarray
    kind: Literal["charge", "voltage"]
    label: str = ""
    freq: float | None = None  # the fundamental of a periodic drive [Hz]

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float)
        w = np.asarray(self.w, dtype=float)
        if t.ndim != 1 or t.size < 2 or w.shape != t.shape:
            raise InputError("a drive needs matching 1-D arrays t and w with at least 2 samples")
        if not np.all(np.isfinite(t)) or not np.all(np.isfinite(w)):
            raise InputError("drive samples must be finite")
        if np.any(np.diff(t) <= 0):
            raise InputError("drive time must be strictly increasing")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "w", w)

    @property
    def rate(self) -> np.ndarray:
        """dw/dt on each interval (current [A] for a charge drive)."""
        return np.diff(self.w) / np.diff(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


MAX_POINTS = 2e7
"""The largest simulation grid a request may make (about 5 GB of outputs for the unit)."""
MAX_CHARGE_FACTOR = 10.0
"""A charge amplitude is refused beyond this many times what the stack holds over its range."""
FREQ_RANGE = (1e-3, 1e5)
"""The drive frequencies [Hz] a request may use: a period of 1000 s to 10 us."""
MAX_CYCLES = 1e4
"""The most drive cycles one run may ask for (a steady state takes a few)."""


def check_request(stack, amplitude: float, freq: float, cycles: float | None = None,
                  duration: float | None = None, points_per_cycle: int = 64,
                  name: Callable[[str], str] = lambda key: f"--{key.replace('_', '-')}",
                  transition_time: float | None = None) -> None:
    """Refuse a triangular-charge request no run can use, in one line naming its key.

    ``amplitude`` [C p-p] must be > 0 and at most ``MAX_CHARGE_FACTOR`` times the charge the
    stack holds over ``min_voltage..max_voltage``; ``freq`` [Hz] in ``FREQ_RANGE``; ``cycles`` in
    (0, ``MAX_CYCLES``] or ``duration`` [s] > 0; ``points_per_cycle`` even and >= 4; the grid at
    most ``MAX_POINTS``; a ``transition_time`` [s] (give it for a switching pattern only)
    shorter than half a period. ``name(key)`` is how
    the caller calls each key (a flag, or a file and key)."""
    room = stack.capacitance * (stack.max_voltage - stack.min_voltage)
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise InputError(f"{name('amplitude')} {amplitude:g} C: give a charge > 0, e.g. 6.5 mC")
    if amplitude > MAX_CHARGE_FACTOR * room:
        raise InputError(f"{name('amplitude')} {amplitude * 1e3:.4g} mC: more than ten times "
                         f"the {room * 1e3:.3g} mC the stack holds over its voltage range; "
                         "give a charge of that order, e.g. 6.5 mC")
    lo, hi = FREQ_RANGE
    if not (math.isfinite(freq) and lo <= freq <= hi):
        raise InputError(f"{name('freq')} {freq:g}: give a drive frequency from {lo:g} to "
                         f"{hi:g} Hz, e.g. 50")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise InputError(f"{name('duration')} {duration:g}: give a duration > 0 s")
    if cycles is not None and not (math.isfinite(cycles) and 0 < cycles <= MAX_CYCLES):
        raise InputError(f"{name('cycles')} {cycles:g}: give a number of cycles in "
                         f"(0, {MAX_CYCLES:.0f}]")
    ppc = points_per_cycle
    if isinstance(ppc, bool) or not isinstance(ppc, int) or ppc < 4 or ppc % 2:
        raise InputError(f"{name('points_per_cycle')} {ppc}: give an even number >= 4 (the "
                         "drive's corners are grid points)")
    n = (cycles if cycles is not None else (duration or 0.0) * freq) * ppc
    if n > MAX_POINTS:
        key = "cycles" if cycles is not None else "duration"
        raise InputError(f"{name(key)}: the run would hold {n:.3g} grid points, more than "
                         f"{MAX_POINTS:.0e}; give fewer cycles or fewer points per cycle")
    if transition_time is not None and not (
            math.isfinite(transition_time) and 0 <= transition_time < 0.5 / freq):
        raise InputError(f"{name('transition_time')} {transition_time:g} s: the valves must "
                         f"open and close within a half period, {500 / freq:.4g} ms at "
                         f"{freq:g} Hz; give a shorter transition time or a lower frequency")


def _grid(freq: float, cycles: float | None, duration: float | None, points_per_cycle: int):
    if freq <= 0:
        raise InputError(f"frequency must be > 0 Hz (got {freq})")
    if points_per_cycle < 4 or points_per_cycle % 2:
        raise InputError("points_per_cycle must be an even number >= 4 (corners on the grid)")
    if (cycles is None) == (duration is None):
        raise InputError("give either cycles or duration")
    T = 1.0 / freq
    total = cycles * T if cycles is not None else duration
    if not total > 0:
        raise InputError("the drive must last longer than 0 s")
    n = int(round(total / T * points_per_cycle))
    return np.linspace(0.0, n * T / points_per_cycle, n + 1)


def triangular_charge(
    freq: float,
    amplitude: float = 6.5e-3,
    cycles: float | None = None,
    duration: float | None = None,
    points_per_cycle: int = 200,
) -> Drive:
    """Triangular charge from 0 up to ``amplitude`` [C] at ``T/2`` and back at ``T`` (fig. 2.5).

    This is what an ideal square-wave current of ``+-2 amplitude f`` gives; ``amplitude`` is
    peak-to-peak (fig. 5.6: about 6.5 mC at 50 Hz).

    >>> d = triangular_charge(50.0, 6.5e-3, cycles=1, points_per_cycle=4)
    >>> [round(float(v) * 1e3, 3) for v in d.w], round(float(d.rate[0]), 3)
    ([0.0, 3.25, 6.5, 3.25, 0.0], 0.65)
    """
    t = _grid(freq, cycles, duration, points_per_cycle)
    phase = (np.arange(t.size) % points_per_cycle) / points_per_cycle  # exact at the corners
    w = amplitude * np.where(phase <= 0.5, 2.0 * phase, 2.0 * (1.0 - phase))
    return Drive(t=t, w=w, kind="charge", freq=freq,
                 label=f"triangular charge {amplitude*1e3:.3g} mC p-p at {freq:g} Hz")


def sampled(t: np.ndarray, values: np.ndarray, kind: DriveKind) -> Drive:
    """A drive from samples: charge [C] or voltage [V] (linear in between) or current [A].

    A sampled current is integrated to charge with the trapezoidal rule, starting at zero; it
    should have its offset and drift removed first (thesis fig. 5.5-5.6).
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    if kind == "current":
        if t.shape != v.shape or t.size < 2:
            raise InputError("current samples need a matching time vector of >= 2 samples")
        w = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        return Drive(t=t, w=w, kind="charge", label="sampled current")
    if kind == "charge":
        return Drive(t=t, w=v, kind="charge", label="sampled charge")
    if kind == "voltage":
        return Drive(t=t, w=v, kind="voltage", label="sampled voltage")
    raise InputError(f"unknown drive kind {kind!r}; use charge, current or voltage")


# ------------------------------------------------------------ the amplifier's square current


def _triangle(phase: np.ndarray) -> np.ndarray:
    ph = np.mod(phase, 1.0)
    return np.where(ph <= 0.5, 2.0 * ph, 2.0 * (1.0 - ph))


def _corner_term(s: np.ndarray) -> np.ndarray:
    """``g(s) = exp(-s) - max(0, 1 - s)`` for ``s >= 0``, 0 before: what a first-order lag
    adds, in units of its time constant, to a unit slope change delayed by it."""
    s = np.asarray(s, dtype=float)
    pos = np.maximum(s, 0.0)
    return np.where(s > 0, np.exp(-pos) - np.maximum(0.0, 1.0 - pos), 0.0)


DRIVE_PARAMS = ("gain", "delay", "lag")
"""The fit's handles on a test's parametric drive: its level's factor, a shift in time [s]
and the amplifier's time constant [s] (:meth:`AmplifierDrive.directions`)."""


@dataclass(frozen=True)
class AmplifierDrive:
    """The charge a current amplifier delivers for a square command (thesis fig. 2.5): level
    ``I0 = 2 Q_pp f``, the command's zero at ``delay`` [s], through a first-order lag of time
    constant ``time_constant`` [s] (the amplifier's bandwidth ``1 / (2 pi tau)``).

    The command's charge is the triangle ``Q_pp tri(f (t - delay))``, 0 for the discharged
    stack; the lag delays it by ``tau`` and rounds each corner ``c_k`` (a slope change
    ``Delta_k = +-2 I0``) by ``tau Delta_k g((t - c_k - ...)/tau)`` with
    ``g(s) = exp(-s) - max(0, 1 - s)`` (the exact response of the lag to a ramp). The
    amplifier is taken in its periodic steady state; corners more than two half-periods
    back contribute ``exp(-T/tau)``, below 1e-8 for ``tau < T/20`` (the estimator's bound).
    Away from the corners the charge is the triangle delayed by ``delay + tau``.

    >>> d = AmplifierDrive(freq=10.0, charge_pp=6.5e-3, delay=0.0, time_constant=0.0)
    >>> [round(float(v) * 1e3, 3) for v in d.charge(np.array([0.0, 0.025, 0.05, 0.1]))]
    [0.0, 3.25, 6.5, 0.0]
    >>> lag = AmplifierDrive(10.0, 6.5e-3, 0.0, 0.2e-3)
    >>> round(float(lag.charge(np.array([0.0302]))[0] / d.charge(np.array([0.03]))[0]), 6)
    1.0
    """

    freq: float  # [Hz]
    charge_pp: float  # Q_pp [C] of the command's triangle
    delay: float  # [s]: the command's triangle is 0 at t = delay
    time_constant: float = 0.0  # tau [s]

    def charge(self, t: np.ndarray) -> np.ndarray:
        """The stack's charge [C] at ``t`` [s]."""
        t = np.asarray(t, dtype=float)
        f, tau = self.freq, self.time_constant
        q = _triangle(f * (t - self.delay - tau))
        if tau > 0:
            half = 0.5 / f
            k = np.floor((t - self.delay) / half)  # the last corner at or before t
            for back in range(3):
                s = (t - self.delay - (k - back) * half) / tau
                near = s < 40.0  # exp(-40): nothing left of the corner's rounding
                if not near.any():
                    continue
                sign = np.where(np.mod(k[near] - back, 2) == 0, 1.0, -1.0)  # minimum: +
                q[near] += tau * (4.0 * f) * sign * _corner_term(s[near])
        return self.charge_pp * q

    def cell_current(self, t: np.ndarray, dt: float) -> np.ndarray:
        """The current [A] averaged over each sample's cell ``[t - dt/2, t + dt/2]``."""
        return (self.charge(np.asarray(t) + 0.5 * dt) - self.charge(np.asarray(t) - 0.5 * dt)) / dt

    def corners(self, t0: float, t1: float) -> np.ndarray:
        """The command's corners in ``[t0, t1]`` [s] and, under a lag, the knots after each
        that hold its rounding (0.1-8 time constants) on a grid where the charge is linear
        between points to 0.2 % of the rounding's size."""
        half = 0.5 / self.freq
        k = np.arange(np.floor((t0 - self.delay) / half) - 1,
                      np.ceil((t1 - self.delay) / half) + 1)
        c = self.delay + k * half
        pts = [c]
        if self.time_constant > 0:
            for s in (0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0):
                pts.append(c + s * self.time_constant)
        out = np.concatenate(pts)
        return np.unique(out[(out >= t0) & (out <= t1)])

    def knots(self, t: np.ndarray) -> np.ndarray:
        """``t`` with the corners (and their rounding) added: the drive's grid."""
        t = np.asarray(t, dtype=float)
        return np.union1d(t, self.corners(float(t[0]), float(t[-1])))

    def shifted(self, delay: float = 0.0, lag: float | None = None,
                delay_per_lag: float = 0.0) -> AmplifierDrive:
        """The drive ``delay`` [s] later with time constant ``lag`` (unchanged if None), the
        command's delay moved by ``-delay_per_lag`` times the change of the time constant
        (where the phase is read off the current itself, the current holds its edges, not
        the command: :class:`pzh.amplifier.DriveEstimate`)."""
        tau = self.time_constant if lag is None else max(float(lag), 0.0)
        d = self.delay + delay - delay_per_lag * (tau - self.time_constant)
        return AmplifierDrive(self.freq, self.charge_pp, d, tau)

    def directions(self, t: np.ndarray, delay_per_lag: float = 0.0,
                   step: float | None = None) -> dict[str, np.ndarray]:
        """``dq/d gain``, ``dq/d delay`` [C/s] and ``dq/d lag`` [C/s] at ``t``: central
        differences of the exact charge (``step`` default a thousandth of the time constant,
        or of 1 % of a period), the lag's with ``delay_per_lag`` as :meth:`shifted`."""
        h = step or 1e-3 * max(self.time_constant, 0.01 / self.freq)
        up, dn = self.shifted(h), self.shifted(-h)
        out = {"gain": self.charge(t),
               "delay": (up.charge(t) - dn.charge(t)) / (2 * h)}
        lo = max(self.time_constant - h, 0.0)
        hi = self.time_constant + h
        a = self.shifted(0.0, hi, delay_per_lag)
        b = self.shifted(0.0, lo, delay_per_lag)
        out["lag"] = (a.charge(t) - b.charge(t)) / (hi - lo)
        return out
