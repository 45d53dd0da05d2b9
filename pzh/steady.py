"""A test recorded in steady operation: one simulated period stands for every recorded cycle.

Once the start-up transient has died out, a test driven by a periodic charge with periodic
valve commands repeats itself: the oscillation tests exactly, the pumping tests up to the
output piston's advance per cycle ``Delta`` (with no load spring its position is neutral,
an eigenvalue 1 of the period map). The model is then simulated from rest for ``W``
settling cycles and one more, and that last cycle ``x(W T + tau)`` stands for every
recorded cycle ``c``::

    x(t) = x_sim(W T + tau(t)) + (c(t) - W) Delta,    tau(t) = t - c(t) T,

with ``Delta = x_sim((W+1) T) - x_sim(W T)``; its Jacobian is the same map of the
variational equations'. The cost of an evaluation is that of ``W + 1`` periods whatever the
length of the recording, and the least squares over all samples against the one period is
the least squares of the synchronous (cycle) average, the cycles' noise averaged.

What it assumes, and its stated error:

- **Settled**: the slowest decaying mode of the linearised unit (all valve states; on the
  default rig a lump mode at 3.2 kHz decaying at 280 1/s, 3.6 ms) has fallen below
  :data:`SETTLED` by the compared cycle: ``W = ceil(ln(1/SETTLED) / (sigma_min T))``, at
  least 1 (:func:`settling_cycles`).
- **Position**: with variable chamber volumes the period depends on the output piston's
  position, which moves ``Delta`` per cycle; the simulated period is placed at the middle
  of the recording (the piston at ``start_position + c_mid Delta``), so the shape's error
  is zero there and grows to ``+-(n/2) d(shape)/d(position) Delta`` at the two ends, with
  zero mean. ``docs/identification.md`` ("Steady recordings") has the measured figure.
- **Periodic inputs**: the drive is the parametric square-wave drive estimated from the
  current (a recorded charge carries its integration drift and is not periodic); each valve's
  command windows, their phase and length averaged over the recorded cycles, repeated, stand
  for every cycle simulated (the controller's clock; :func:`periodic_windows`).

``steady = "every-cycle"`` simulates the settling cycles and then every recorded cycle
instead: the reference the one period is measured against, at a cost that grows with the
recording. ``steady = "auto"`` (:func:`decide`) compares the recording's first two cycles with its
second and third: a test recorded from rest shows its start-up there, a steady one does
not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats


def is_steady_value(v: object) -> bool:
    """Whether ``v`` is a value of the ``steady`` key: true, false (booleans, not 1 or 0),
    ``"auto"`` or ``"every-cycle"``."""
    return v is True or v is False or v in ("auto", "every-cycle")


SETTLED = 1e-4
"""What is left of the start-up transient, relative, at the compared cycle."""
DECISION_LEVEL = 1e-3
"""The false-alarm rate of :func:`decide`'s test on a steady recording's first two cycles."""


@dataclass(frozen=True)
class SteadyDecision:
    """Whether a recording is taken as steady, and why (one line for the report)."""

    steady: bool
    reason: str
    first_vs_second: float  # mean square difference of the first two cycles over 2 sigma^2
    scatter: float  # cycle-to-cycle rms scatter of the cycles' shapes over the noise


def cycle_shapes(t: np.ndarray, y: np.ndarray, freq: float) -> np.ndarray:
    """The recording's whole cycles, one row each, on the first cycle's sample phases
    (nearest sample), the straight line through the whole recording removed (a pumping
    test's advance)."""
    T = 1.0 / freq
    n = int(np.floor((t[-1] - t[0]) / T + 1e-9))
    if n < 2:
        return np.empty((n, 0))
    line = np.polyval(np.polyfit(t - t[0], y, 1), t - t[0])
    r = y - line
    first = t - t[0] < T * (1 - 1e-9)
    phases = t[first] - t[0]
    dt = float(t[1] - t[0])
    rows = []
    for c in range(n):
        idx = np.clip(np.round((phases + c * T) / dt).astype(int), 0, t.size - 1)
        rows.append(r[idx])
    return np.array(rows)


def decide(t: np.ndarray, y: np.ndarray, freq: float, sigma: float,
           stated: bool | str = "auto") -> SteadyDecision:
    """``steady = stated`` for a recording ``y`` [um] on ``t`` [s] with white noise
    ``sigma`` [um]. ``"auto"`` takes it as steady when its first two cycles agree as well as
    its second and third do (the mean squares of the two differences compared by an F test
    at :data:`DECISION_LEVEL`; the second pair holds the noise and whatever else varies
    from cycle to cycle, so a start-up transient is what sets the first apart); with two
    cycles only, against the noise alone (chi-square). True or False is kept, with the
    same figures reported."""
    shapes = cycle_shapes(t, y, freq)
    if shapes.shape[0] < 2:
        return SteadyDecision(False, "fewer than two whole cycles: simulated from rest",
                              math.nan, math.nan)
    m = shapes.shape[1]
    q = float(np.mean((shapes[0] - shapes[1]) ** 2) / (2 * sigma ** 2))
    if shapes.shape[0] >= 3:
        ref = float(np.mean((shapes[1] - shapes[2]) ** 2) / (2 * sigma ** 2))
        bound = ref * float(stats.f.ppf(1 - DECISION_LEVEL, m, m))
        against = "its second and third"
    else:
        bound = float(stats.chi2.ppf(1 - DECISION_LEVEL, m) / m)
        against = "the noise"
    mean_shape = shapes[1:].mean(axis=0)
    scatter = float(np.sqrt(np.mean((shapes[1:] - mean_shape) ** 2)) / sigma)
    figures = (f"its first two cycles differ by {math.sqrt(q):.2f}x the noise, "
               f"{against} by {math.sqrt(bound):.2f}x at most for steady; the later cycles "
               f"scatter by {scatter:.2f}x the noise")
    if stated == "auto":
        steady = q <= bound
        how = "steady state (steady = \"auto\"" if steady else "from rest (steady = \"auto\""
        return SteadyDecision(steady, f"simulated {how}: {figures})", q, scatter)
    what = "steady state" if stated else "from rest"
    return SteadyDecision(bool(stated), f"simulated {what} as stated ({figures})", q, scatter)


def settling_cycles(decay_rate: float, freq: float) -> int:
    """``W``: the whole periods after which a transient decaying at ``decay_rate`` [1/s] is
    below :data:`SETTLED`, at least one."""
    if not decay_rate > 0:
        raise ValueError(f"decay rate {decay_rate!r}: the unit has no decaying mode")
    return max(1, math.ceil(math.log(1.0 / SETTLED) * freq / decay_rate - 1e-9))


@dataclass(frozen=True)
class SteadyPlan:
    """One period simulated after ``settle`` settling cycles, mapped onto the fit samples."""

    freq: float
    settle: int  # W
    t: np.ndarray  # the fit samples [s], from 0
    start_position: float  # the output piston at the simulation's start [m]
    every_cycle: bool = False
    """Simulate the settling cycles and then every recorded cycle (``steady =
    "every-cycle"``): no periodic assumption, the reference the one period is checked
    against; its cost grows with the recording."""

    @property
    def period(self) -> float:
        return 1.0 / self.freq

    @property
    def cycle(self) -> np.ndarray:
        """The recorded cycle of every fit sample."""
        return np.floor(self.t / self.period + 1e-9).astype(int)

    def sim_times(self) -> np.ndarray:
        """The simulation's output times: its start, the compared period's two ends and
        every fit sample's phase in it."""
        T, W = self.period, self.settle
        if self.every_cycle:
            return np.unique(np.concatenate([[0.0], W * T + self.t]))
        tau = self.t - self.cycle * T
        return np.unique(np.concatenate([[0.0, W * T, (W + 1) * T], W * T + tau]))

    def extend(self, y: np.ndarray, J: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray | None]:
        """The trace (and Jacobian) at the fit samples from the simulation's at
        :meth:`sim_times`: the compared period plus ``(c - W) Delta``."""
        s = self.sim_times()
        T, W = self.period, self.settle
        if self.every_cycle:
            rows = np.searchsorted(s, W * T + self.t - 1e-12)
            return y[rows], None if J is None else J[rows]
        c = self.cycle
        rows = np.searchsorted(s, W * T + (self.t - c * T) - 1e-12)
        i0, i1 = np.searchsorted(s, [W * T - 1e-12, (W + 1) * T - 1e-12])
        k = (c - W).astype(float)
        out = y[rows] + k * (y[i1] - y[i0])
        if J is None:
            return out, None
        return out, J[rows] + k[:, None] * (J[i1] - J[i0])[None, :]


def periodic_windows(windows: list[tuple[float, float]], period: float, t_end: float
                     ) -> list[tuple[float, float]]:
    """A valve's recorded command windows [s, from the recording's start] as one period
    repeats them over ``[0, t_end]``: each window's opening phase and length averaged over
    the recording's whole cycles (the edges are read at the samples, so one cycle's are up
    to half a sample off and would shift the advance of every simulated cycle alike; the
    mean over ``n`` cycles is ``sqrt(n)`` times closer), then repeated by whole periods.
    Cycles with another number of windows than the rest are left out of the mean; the
    first cycle's window that opened before the recording is not counted."""
    if any(a == -np.inf or b == np.inf for a, b in windows):
        return list(windows)  # held open or closed throughout
    by_cycle: dict[int, list[tuple[float, float]]] = {}
    for a, b in windows:
        if a >= 0:
            c = int(np.floor(a / period + 1e-9))
            by_cycle.setdefault(c, []).append((a - c * period, b - a))
    if not by_cycle:
        return list(windows)
    counts = [len(v) for v in by_cycle.values()]
    m = max(set(counts), key=counts.count)
    same = [sorted(v) for v in by_cycle.values() if len(v) == m]
    one = np.mean(np.array(same), axis=0)  # m x (phase, length)
    n = int(np.ceil(t_end / period)) + 1
    return [(float(ph + j * period), float(ph + ln + j * period)) for j in range(-1, n + 1)
            for ph, ln in one if ph + ln + j * period > 0 and ph + j * period < t_end]


def middle_position(t: np.ndarray, y_um: np.ndarray, freq: float, settle: int,
                    start_position: float, every_cycle: bool = False) -> float:
    """The piston's position [m] at the simulation's start that puts its compared period at
    the recording's middle cycle (``every_cycle``: its first cycle at the recording's
    start): the recording's own advance per cycle (a straight line through it) times the
    cycles between."""
    advance = float(np.polyfit(t, y_um, 1)[0]) * 1e-6 / freq  # [m] per cycle
    n = int(np.floor((t[-1] - t[0]) * freq + 1e-9))
    middle = 0.0 if every_cycle else (n - 1) / 2.0
    return start_position + (middle - settle) * advance
