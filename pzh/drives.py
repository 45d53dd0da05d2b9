"""Stack drives: what the amplifier does to the stack, as a piecewise-linear drive state.

The DAE integrates the drive state ``w`` (stack charge, or stack voltage under voltage control)
from a *rate* that is constant on each interval of the time grid. That represents exactly an
ideal square-wave current (a triangular charge, thesis fig. 2.5), a sampled charge or voltage
interpolated linearly, and a sampled current integrated with the trapezoidal rule. Corners of
the waveform fall on grid points, so the integrator never steps across a kink.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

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
            raise ValueError("a drive needs matching 1-D arrays t and w with at least 2 samples")
        if not np.all(np.isfinite(t)) or not np.all(np.isfinite(w)):
            raise ValueError("drive samples must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError("drive time must be strictly increasing")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "w", w)

    @property
    def rate(self) -> np.ndarray:
        """dw/dt on each interval (current [A] for a charge drive)."""
        return np.diff(self.w) / np.diff(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _grid(freq: float, cycles: float | None, duration: float | None, points_per_cycle: int):
    if freq <= 0:
        raise ValueError(f"frequency must be > 0 Hz (got {freq})")
    if points_per_cycle < 4 or points_per_cycle % 2:
        raise ValueError("points_per_cycle must be an even number >= 4 (corners on the grid)")
    if (cycles is None) == (duration is None):
        raise ValueError("give either cycles or duration")
    T = 1.0 / freq
    total = cycles * T if cycles is not None else duration
    if not total > 0:
        raise ValueError("the drive must last longer than 0 s")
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
            raise ValueError("current samples need a matching time vector of >= 2 samples")
        w = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        return Drive(t=t, w=w, kind="charge", label="sampled current")
    if kind == "charge":
        return Drive(t=t, w=v, kind="charge", label="sampled charge")
    if kind == "voltage":
        return Drive(t=t, w=v, kind="voltage", label="sampled voltage")
    raise ValueError(f"unknown drive kind {kind!r}; use charge, current or voltage")
