"""Active valves: command windows, timing patterns and the opening ``s(t)`` (thesis sec. 2.7, 4.3).

A valve has a *command* (open or closed) and an *opening* ``s in [0, 1]`` that ramps linearly
after each command edge (fig. 2.26; docs/model.md, Valves). A window shorter than the
opening time leaves the valve partly open when the close command comes (eq. 2.65: above
``1/(2 t_tr)`` a valve never opens fully). How it closes from there is the valve's ``motion``:

- ``"stroke"`` (default, the thesis's convention of fig. 5.59-5.61): every command edge starts
  a transition that lasts the full transition time, from wherever the valve is. A valve closed
  after a short window is still closing ``t_close`` after the command, so offset25 overlaps
  above ``1/(4 t_tr)`` (table 5.3) and pumping drops there, as measured (fig. 5.46);
- ``"rate"``: the valve moves at a fixed rate (``1/t_open`` up, ``1/t_close`` down), so a
  partial opening closes in proportionally less time (a rate-limited spool); offset25 then
  never overlaps with equal opening and closing times.

``s(t)`` is piecewise linear. :func:`opening_pieces` returns it as pieces ``s = a + b t`` on
intervals whose ends are the command edges and the ramp ends. The *structure* (which ramp
ends where) is decided with numeric transition times; the coefficients ``a, b`` are written
with whatever the transition times are, numbers or CasADi symbols, so the same code gives the
numbers for a simulation and the exact derivative with respect to the transition times.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from pzh.drives import Drive
from pzh.errors import InputError

Num = Any

PATTERNS = ("one-sided-A", "one-sided-B", "onset50", "onset50-BA", "onset50-AB", "offset25",
            "offset25-BA", "offset25-AB")


class PatternError(InputError):
    """A timing pattern or transition time that cannot be realised; the message says why."""


@dataclass(frozen=True)
class Pattern:
    """Command windows per valve as fractions of the period ``[start, end)``, repeating.

    ``always_open`` valves are open from before t = 0 (one-sided operation).
    """

    name: str
    windows: dict[str, tuple[tuple[float, float], ...]]
    always_open: tuple[str, ...] = ()

    @property
    def is_pumping(self) -> bool:
        return not self.always_open and all(self.windows.get(v) for v in ("A", "B"))

    @property
    def direction(self) -> str:
        """"BA" if the piston moves towards side A (B open while the stack pushes), else "AB"."""
        first = {v: min(w[0] for w in self.windows[v]) for v in ("A", "B") if self.windows.get(v)}
        if len(first) < 2:
            return ""
        return "BA" if first["B"] <= first["A"] else "AB"

    def command_windows(self, freq: float, t_end: float) -> dict[str, list[tuple[float, float]]]:
        """Absolute command windows ``(t_open, t_close)`` of each valve up to ``t_end`` [s]."""
        T = 1.0 / freq
        out: dict[str, list[tuple[float, float]]] = {}
        for v in ("A", "B"):
            if v in self.always_open:
                out[v] = [(-np.inf, np.inf)]
                continue
            wins = []
            k = 0
            while k * T < t_end:
                for a, b in self.windows.get(v, ()):
                    t0, t1 = (k + a) * T, (k + b) * T
                    if t0 < t_end:
                        wins.append((t0, t1))
                k += 1
            out[v] = sorted(wins)
        return out


def parse_pattern(name: str) -> Pattern:
    """A pattern by name: ``one-sided-A|B``, ``onset50[-BA|-AB]``, ``offset25[-BA|-AB]`` or
    ``duty:B=0.2-0.45,A=0.7-0.95`` (open from-to as fractions of the period, stack pushing
    during ``[0, 0.5]``).

    >>> parse_pattern("offset25").windows["B"]
    ((0.2, 0.45),)
    >>> parse_pattern("onset50-AB").direction
    'AB'
    """
    n = name.strip()
    if n == "one-sided-A":
        return Pattern(n, {"A": (), "B": ()}, always_open=("A",))
    if n == "one-sided-B":
        return Pattern(n, {"A": (), "B": ()}, always_open=("B",))
    if n in ("onset50", "onset50-BA"):  # eq. 4.27
        return Pattern("onset50-BA", {"B": ((0.0, 0.5),), "A": ((0.5, 1.0),)})
    if n == "onset50-AB":
        return Pattern(n, {"A": ((0.0, 0.5),), "B": ((0.5, 1.0),)})
    if n in ("offset25", "offset25-BA"):  # eq. 5.3
        return Pattern("offset25-BA", {"B": ((0.2, 0.45),), "A": ((0.7, 0.95),)})
    if n == "offset25-AB":
        return Pattern(n, {"A": ((0.2, 0.45),), "B": ((0.7, 0.95),)})
    if n.startswith("duty:"):
        windows: dict[str, list[tuple[float, float]]] = {"A": [], "B": []}
        for part in filter(None, n[5:].split(",")):
            m = re.fullmatch(r"\s*([AB])\s*=\s*([0-9.]+)\s*-\s*([0-9.]+)\s*", part)
            if not m:
                raise PatternError(f"pattern {name!r}: cannot read {part!r}; write e.g. "
                                   "duty:B=0.2-0.45,A=0.7-0.95 (fractions of the period)")
            v, a, b = m.group(1), float(m.group(2)), float(m.group(3))
            if not (0.0 <= a < 1.0 and a < b <= a + 1.0):
                raise PatternError(f"pattern {name!r}: valve {v} window {a}-{b} must satisfy "
                                   "0 <= start < 1 and start < end <= start + 1")
            windows[v].append((a, b))
        for v, ws in windows.items():
            ws.sort()
            for (a0, b0), (a1, _) in zip(ws, ws[1:], strict=False):
                if a1 < b0:
                    raise PatternError(f"pattern {name!r}: valve {v} has overlapping windows "
                                       f"{a0}-{b0} and {a1}-...; merge them")
            if ws and ws[-1][1] > ws[0][0] + 1.0:
                raise PatternError(f"pattern {name!r}: valve {v}'s last window runs into its "
                                   "first one of the next period")
        if not windows["A"] and not windows["B"]:
            raise PatternError(f"pattern {name!r}: no window given")
        return Pattern(n, {k: tuple(v) for k, v in windows.items()})
    raise PatternError(f"unknown pattern {name!r}; use one of {', '.join(PATTERNS)} "
                       "or duty:B=0.2-0.45,A=0.7-0.95")


@dataclass(frozen=True)
class ValveTimes:
    """Transition times of one valve [s]: ramp up after an open command, down after a close."""

    opening: float
    closing: float
    motion: str = "stroke"  # "stroke": every transition lasts its time; "rate": fixed speed

    def __post_init__(self) -> None:
        if self.opening < 0 or self.closing < 0:
            raise PatternError("valve transition times must be >= 0 s")
        if self.motion not in ("stroke", "rate"):
            raise PatternError(f"valve motion {self.motion!r}: use 'stroke' or 'rate'")


def check_timing(pattern: Pattern, freq: float, times: dict[str, ValveTimes]) -> None:
    """Refuse transition times longer than half a period (sec. 2.7): the valve would never
    settle within a stroke and the pattern's intent is lost."""
    half = 0.5 / freq
    for v, tv in times.items():
        for label, t in (("opening", tv.opening), ("closing", tv.closing)):
            if t > half:
                raise PatternError(
                    f"valve {v}: {label} time {t:g} s is longer than half a period "
                    f"({half:g} s at {freq:g} Hz); lower the frequency below "
                    f"{1 / (2 * t):g} Hz (eq. 2.65) or give a shorter transition time")


@dataclass(frozen=True)
class Piece:
    """``s(t) = a + b t`` on ``[t0, t1]``; ``a, b`` may be CasADi expressions."""

    t0: float
    t1: float
    a: Num
    b: Num
    kind: str  # "closed", "opening", "open", "closing"


def opening_pieces(
    windows: list[tuple[float, float]],
    t_end: float,
    t_open: Num,
    t_close: Num,
    t_open_num: float | None = None,
    t_close_num: float | None = None,
    motion: str = "stroke",
) -> list[Piece]:
    """The opening of one valve on ``[0, t_end]`` as linear pieces (see the module docstring).

    ``windows`` are absolute command windows (``(-inf, inf)`` for always open). ``t_open``,
    ``t_close`` are the ramp times (numbers or symbols); ``*_num`` their numeric values, which
    decide the structure (default: the same numbers). ``motion`` is ``"stroke"`` (every
    transition lasts its full time) or ``"rate"`` (fixed speed).

    >>> [(round(p.t1, 9), p.kind) for p in opening_pieces([(0.1, 0.3)], 0.5, 0.05, 0.05)]
    [(0.1, 'closed'), (0.15, 'opening'), (0.3, 'open'), (0.35, 'closing'), (0.5, 'closed')]
    >>> p = opening_pieces([(0.1, 0.12)], 0.5, 0.05, 0.05)[2]  # closes from 40 % open ...
    >>> p.kind, round(p.a + p.b * p.t0, 9), round(p.t1, 9)  # ... over the full 50 ms
    ('closing', 0.4, 0.17)
    >>> p = opening_pieces([(0.1, 0.12)], 0.5, 0.05, 0.05, motion="rate")[2]
    >>> round(p.a + p.b * p.t0, 9), round(p.t1, 9)  # at the full-stroke rate: 20 ms
    (0.4, 0.14)
    """
    stroke = motion == "stroke"
    to_n = float(t_open) if t_open_num is None else t_open_num
    tc_n = float(t_close) if t_close_num is None else t_close_num
    pieces: list[Piece] = []
    t = 0.0
    level: Num = 0.0  # symbolic level at time t
    level_n = 0.0
    # closing in progress: its slope (symbolic, numeric) and the time it reaches 0
    close_b: Num = 0.0
    close_b_n = 0.0
    t_zero = 0.0
    if windows and windows[0][0] == -np.inf:
        return [Piece(0.0, t_end, 1.0, 0.0, "open")]

    def add(t0, t1, a, b, kind):
        if t1 > t0 + 1e-15 and t0 < t_end:
            pieces.append(Piece(t0, min(t1, t_end), a, b, kind))

    def start_closing(t0):
        nonlocal close_b, close_b_n, t_zero
        if stroke:  # from level L to 0 in t_close
            close_b, close_b_n = -level / t_close, -level_n / tc_n
            t_zero = t0 + tc_n
        else:
            close_b, close_b_n = -1.0 / t_close, -1.0 / tc_n
            t_zero = t0 + level_n * tc_n

    def ramp(t0, t_reach, t_stop, b, b_n, kind, end, hold):
        """From the current level at slope ``b`` from ``t0``: it reaches ``end`` at
        ``t_reach`` and holds there (``hold``) until ``t_stop``, or stops part way."""
        nonlocal level, level_n
        if t_reach <= t_stop:
            add(t0, t_reach, level - b * t0, b, kind)
            add(t_reach, t_stop, end, 0.0, hold)
            level, level_n = end, end
        else:
            add(t0, t_stop, level - b * t0, b, kind)
            level = level + b * (t_stop - t0)
            level_n = level_n + b_n * (t_stop - t0)

    for w_open, w_close in windows:
        w_open = max(w_open, 0.0)
        # closing (or closed) from t to w_open
        if level_n > 0.0:
            ramp(t, t_zero, w_open, close_b, close_b_n, "closing", 0.0, "closed")
        else:
            add(t, w_open, 0.0, 0.0, "closed")
            level, level_n = 0.0, 0.0
        # opening from w_open to w_close
        t = w_open
        if to_n == 0.0:
            level, level_n = 1.0, 1.0
            ob, ob_n, t_full = 0.0, 0.0, t
        elif stroke:  # from level L to 1 in t_open
            ob, ob_n, t_full = (1.0 - level) / t_open, (1.0 - level_n) / to_n, t + to_n
        else:
            ob, ob_n, t_full = 1.0 / t_open, 1.0 / to_n, t + (1.0 - level_n) * to_n
        ramp(t, t_full, w_close, ob, ob_n, "opening", 1.0, "open")
        t = w_close
        if tc_n == 0.0:
            level, level_n = 0.0, 0.0
        elif level_n > 0.0:
            start_closing(t)
        if t >= t_end:
            break
    # after the last window
    if t < t_end:
        if level_n > 0.0:
            ramp(t, t_zero, t_end, close_b, close_b_n, "closing", 0.0, "closed")
        else:
            add(t, t_end, 0.0, 0.0, "closed")
    return pieces


def piece_at(pieces: list[Piece], t: float) -> Piece:
    """The piece containing time ``t`` (the first one for t before the start)."""
    for p in pieces:
        if t <= p.t1:
            return p
    return pieces[-1]


def overlap_free_limit(pattern: Pattern, t_tr: float) -> float:
    """Highest frequency at which no valve is still closing while the other is opening [Hz].

    Both valves share one transition time ``t_tr`` here. For ``offset25`` the gap between one
    window's close and the other's open is ``0.25 T``, so ``F_max = 1/(4 t_tr)`` (table 5.3);
    for ``onset50`` every edge is shared, so any ``t_tr > 0`` overlaps: the limit is then the
    frequency ``1/(2 t_tr)`` above which the valve can no longer open fully (eq. 2.65).

    >>> round(overlap_free_limit(parse_pattern("offset25"), 0.05), 9)
    5.0
    """
    gaps = []
    for v, other in (("A", "B"), ("B", "A")):
        for _, close in pattern.windows.get(v, ()):
            opens = [a for a, _ in pattern.windows.get(other, ())]
            if opens:
                gaps.append(min((a - close) % 1.0 for a in opens))
    gap = min(gaps) if gaps else 0.0
    if gap == 0.0:
        return 1.0 / (2.0 * t_tr)
    return gap / t_tr


def schedule_from_commands(
    t: np.ndarray,
    command: np.ndarray,
    open_level: float = 6.0,
    closed_level: float = -1.5,
    debounce: float = 0.0,
) -> list[tuple[float, float]]:
    """Command windows from a sampled command voltage (thesis: +6 V open, -1.5 V closed).

    Thresholds with hysteresis at 1/3 and 2/3 between the two levels decide that an edge
    happened; its time is where the signal crosses the middle level, interpolated linearly
    between the two samples around the crossing (a step between samples is thus placed half a
    sample after the last sample before it, not at the first one after it, which would make
    every edge late by half a sample on average). Windows (or gaps) shorter than
    ``debounce`` [s] are dropped as chatter. A valve commanded open at the first sample
    opens at that sample (the caller decides whether it was open before:
    :func:`pzh.io.load_experiment` does so for oscillation tests); one still open at the last
    sample stays open (+inf).

    >>> t = np.linspace(0, 1, 101); c = np.where((t > 0.2) & (t < 0.6), 6.0, -1.5)
    >>> [(round(float(a), 3), round(float(b), 3)) for a, b in schedule_from_commands(t, c)]
    [(0.205, 0.595)]
    """
    t = np.asarray(t, dtype=float)
    c = np.asarray(command, dtype=float)
    hi = closed_level + 2.0 * (open_level - closed_level) / 3.0
    lo = closed_level + (open_level - closed_level) / 3.0
    mid = 0.5 * (open_level + closed_level)

    def crossing(i: int) -> float:
        """Time where the signal passes ``mid`` at or before sample i (after sample i - 1)."""
        j = i
        while j > 0 and (c[j - 1] - mid) * (c[i] - mid) > 0:
            j -= 1  # a slow edge: walk back to the samples around the mid level
        if j == 0:
            return float(t[0])
        a, b = c[j - 1], c[j]
        return float(t[j - 1] + (t[j] - t[j - 1]) * (mid - a) / (b - a)) if b != a else float(t[j])

    state = c[0] > hi
    start = t[0] if state else None
    wins: list[list[float]] = []
    for i, ci in enumerate(c):
        if not state and ci > hi:
            state, start = True, crossing(i)
        elif state and ci < lo:
            state = False
            wins.append([start, crossing(i)])
    if state:
        wins.append([start, np.inf])
    merged: list[list[float]] = []
    for w in wins:
        if merged and w[0] - merged[-1][1] < debounce:
            merged[-1][1] = w[1]
        else:
            merged.append(w)
    return [(a, b) for a, b in merged if b - a >= debounce]


# ------------------------------------------------------------------------ schedules

def fixed_openings(pattern: Pattern) -> tuple[float, float]:
    """``(s_A, s_B)`` of a pattern that holds its valves (one-sided operation)."""
    return (1.0 if "A" in pattern.always_open else 0.0,
            1.0 if "B" in pattern.always_open else 0.0)


VALVE_STATES: dict[str, tuple[float, float]] = {
    **{n: fixed_openings(parse_pattern(n)) for n in ("one-sided-B", "one-sided-A")},
    "B-open": (0.0, 1.0), "A-open": (1.0, 0.0), "both": (1.0, 1.0), "none": (0.0, 0.0),
}
"""The fixed valve states by name, ``(s_A, s_B)``: the one-sided patterns and their aliases."""


@dataclass(frozen=True)
class ValveSchedule:
    """Command windows of both valves with their transition times: what the valves do.

    ``fixed`` holds constant openings for valves held in one state (one-sided operation, or a
    partial opening); the other valves follow their ``windows``.
    """

    windows: dict[str, list[tuple[float, float]]]
    times: dict[str, ValveTimes]
    label: str = ""
    fixed: dict[str, float] = field(default_factory=dict)
    pattern: Pattern | None = None
    freq: float | None = None

    @property
    def is_pumping(self) -> bool:
        return self.pattern is not None and self.pattern.is_pumping


def valve_times(rig, transition_time: float | None = None) -> dict[str, ValveTimes]:
    """Opening and closing times of both valves from the rig (or one value for all)."""
    t = rig.valves.transition_time if transition_time is None else transition_time
    return {v: ValveTimes(opening=t, closing=t, motion=rig.valves.motion) for v in ("A", "B")}


def make_schedule(
    valves: str | tuple[float, float] | Pattern | ValveSchedule,
    rig,
    freq: float | None = None,
    t_end: float = 0.0,
    transition_time: float | None = None,
) -> ValveSchedule:
    """A :class:`ValveSchedule` from a fixed state name, a pair ``(s_A, s_B)``, a pattern
    (name or :class:`Pattern`, needing the drive frequency) or a schedule (returned as is)."""
    if isinstance(valves, ValveSchedule):
        return valves
    times = valve_times(rig, transition_time)
    if isinstance(valves, tuple):
        s_A, s_B = (float(v) for v in valves)
        if not (0.0 <= s_A <= 1.0 and 0.0 <= s_B <= 1.0):
            raise InputError(f"valve openings must be in [0, 1] (got {valves})")
        return ValveSchedule({}, times, f"s_A={s_A:g}, s_B={s_B:g}", fixed={"A": s_A, "B": s_B})
    if isinstance(valves, str) and valves in VALVE_STATES:
        s_A, s_B = VALVE_STATES[valves]
        return ValveSchedule({}, times, valves, fixed={"A": s_A, "B": s_B})
    pattern = valves if isinstance(valves, Pattern) else parse_pattern(valves)
    if pattern.always_open:
        s_A, s_B = fixed_openings(pattern)
        return ValveSchedule({}, times, pattern.name, fixed={"A": s_A, "B": s_B},
                             pattern=pattern)
    if freq is None:
        raise InputError(f"pattern {pattern.name} needs the drive frequency")
    check_timing(pattern, freq, times)
    return ValveSchedule(pattern.command_windows(freq, t_end), times,
                         f"{pattern.name} at {freq:g} Hz", pattern=pattern, freq=freq)


def valve_pieces(schedule: ValveSchedule, t_end: float, timing: dict | None = None):
    """Opening pieces of both valves; ``timing`` may replace the transition times by symbols:
    ``{"A": (t_open, t_close), "B": (...)}``."""
    out = {}
    for v in ("A", "B"):
        if v in schedule.fixed:
            out[v] = [Piece(0.0, t_end, schedule.fixed[v], 0.0,
                            "open" if schedule.fixed[v] > 0 else "closed")]
            continue
        tv = schedule.times[v]
        to, tc = timing[v] if timing and v in timing else (tv.opening, tv.closing)
        out[v] = opening_pieces(schedule.windows.get(v, []), t_end, to, tc,
                                tv.opening, tv.closing, tv.motion)
    return out


def input_grid(drive: Drive, schedule: ValveSchedule, timing: dict | None = None):
    """The time grid (drive grid plus every command edge and ramp end) and the inputs on it.

    Returns ``(t, U, pieces)``: ``U`` has one column per interval ``(t_k, t_k+1]`` with rows
    ``rate, a_A, b_A, a_B, b_B``; numeric, or a CasADi MX matrix when ``timing`` is symbolic.
    """
    t0, t_end = float(drive.t[0]), float(drive.t[-1])
    pieces = valve_pieces(schedule, t_end, timing)
    cuts = [p.t0 for ps in pieces.values() for p in ps] + [p.t1 for ps in pieces.values()
                                                           for p in ps]
    t = np.union1d(drive.t, [c for c in cuts if t0 < c < t_end])
    tol = 1e-9 * max(t_end - t0, 1.0)
    keep = np.concatenate([[True], np.diff(t) > tol])
    t = t[keep]
    t[-1] = t_end
    mids = 0.5 * (t[1:] + t[:-1])
    k = np.clip(np.searchsorted(drive.t, mids) - 1, 0, drive.rate.size - 1)
    rate = drive.rate[k]
    # the piece of every interval: the first whose end is not before the interval's middle
    which = {v: np.minimum(np.searchsorted([p.t1 for p in pieces[v]], mids),
                           len(pieces[v]) - 1) for v in ("A", "B")}
    symbolic = timing is not None and any(
        isinstance(x, (ca.MX, ca.SX)) for v in pieces for p in pieces[v] for x in (p.a, p.b))
    if not symbolic:
        U = np.vstack([rate] + [np.array([getattr(p, c) for p in pieces[v]], float)[which[v]]
                                for v in ("A", "B") for c in ("a", "b")])
        return t, U, pieces
    rows = {v: [(pieces[v][j].a, pieces[v][j].b) for j in which[v]] for v in ("A", "B")}
    cols = [ca.vertcat(float(rate[i]), rows["A"][i][0], rows["A"][i][1], rows["B"][i][0],
                       rows["B"][i][1]) for i in range(mids.size)]
    return t, ca.horzcat(*cols), pieces


def valve_modes(pieces: dict, t_end: float) -> list[tuple[float, float, str]]:
    """Mode segments: both closed, A open, B open, opening/closing, both open (overlap)."""
    cuts = sorted({0.0, t_end, *(p.t0 for ps in pieces.values() for p in ps),
                   *(p.t1 for ps in pieces.values() for p in ps)})
    out: list[tuple[float, float, str]] = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b - a <= 1e-12:
            continue
        m = 0.5 * (a + b)
        kind = {v: piece_at(pieces[v], m).kind for v in ("A", "B")}
        moving = [v for v in kind if kind[v] in ("opening", "closing")]
        not_closed = [v for v in kind if kind[v] != "closed"]
        if len(not_closed) == 2:
            mode = "overlap"
        elif moving:
            mode = f"{moving[0]} {kind[moving[0]]}"
        elif not_closed:
            mode = f"{not_closed[0]} open"
        else:
            mode = "both closed"
        if out and out[-1][2] == mode:
            out[-1] = (out[-1][0], b, mode)
        else:
            out.append((a, b, mode))
    return out


TIMING_PARAMS = (
    "valves.transition_time",
    "valves.A.opening_time", "valves.A.closing_time",
    "valves.B.opening_time", "valves.B.closing_time",
)


def _timing_key(name: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The valves and the ``ValveTimes`` fields a timing parameter name sets."""
    if name not in TIMING_PARAMS:
        raise InputError(f"unknown timing parameter {name!r}; use one of "
                         f"{', '.join(TIMING_PARAMS)}")
    if name == "valves.transition_time":
        return ("A", "B"), ("opening", "closing")
    _, v, kind = name.split(".")
    return (v,), (kind.removesuffix("_time"),)


def split_timing(params: dict[str, float] | None) -> tuple[dict[str, float], dict[str, float]]:
    """A parameter set split into model parameters and timing parameters
    (:data:`TIMING_PARAMS`, which act through the schedule, not the model)."""
    params = dict(params or {})
    timing = {n: float(params.pop(n)) for n in TIMING_PARAMS if n in params}
    return params, timing


def with_timing(times: dict[str, ValveTimes], timing: dict[str, float]) -> dict[str, ValveTimes]:
    """``times`` with the timing parameters of ``timing`` applied (the common
    ``valves.transition_time`` first, then the per-valve ones)."""
    out = dict(times)
    for name in sorted(timing, key=lambda n: n != "valves.transition_time"):
        valves, kinds = _timing_key(name)
        for v in valves:
            out[v] = ValveTimes(**{"opening": out[v].opening, "closing": out[v].closing,
                                   "motion": out[v].motion,
                                   **{k: float(timing[name]) for k in kinds}})
    return out


def timing_value(name: str, times: dict[str, ValveTimes]) -> float:
    """The value of a timing parameter in ``times`` (valve A's for the common one)."""
    valves, kinds = _timing_key(name)
    return float(getattr(times[valves[0]], kinds[0]))


def timing_symbols(names: list[str], schedule: ValveSchedule, th: ca.MX) -> dict:
    """Map timing parameter names to the (t_open, t_close) of each valve, as symbols in ``th``
    where named and as the schedule's numbers otherwise."""
    timing = {v: [schedule.times[v].opening, schedule.times[v].closing] for v in ("A", "B")}
    for i, n in enumerate(names):
        valves, kinds = _timing_key(n)
        for v in valves:
            for k in kinds:
                timing[v][0 if k == "opening" else 1] = th[i]
    return {v: tuple(timing[v]) for v in timing}


def recorded_schedule(
    times: dict[str, ValveTimes],
    windows: dict[str, list[tuple[float, float]]] | None,
    t0: float,
    fixed: dict[str, float] | None = None,
) -> ValveSchedule:
    """The schedule of a recording: its command windows shifted to start at ``t0``, or fixed
    openings (valve B open by default) when no commands were recorded. Commands that hold
    every valve in one state for the whole record (a one-sided test) are that fixed state,
    so that such a run takes the fixed-state integrator."""
    if windows and all(w in ([], [(-np.inf, np.inf)]) for w in windows.values()):
        return ValveSchedule({}, times, "recorded commands (fixed)",
                             fixed={v: 1.0 if windows.get(v) else 0.0 for v in ("A", "B")})
    if windows:
        wins = {v: [(a - t0, b - t0) for a, b in windows.get(v, [])] for v in ("A", "B")}
        return ValveSchedule(wins, times, "recorded commands")
    return ValveSchedule({}, times, "fixed", fixed=fixed or {"A": 0.0, "B": 1.0})
