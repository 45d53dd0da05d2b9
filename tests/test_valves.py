"""Valve openings, timing patterns and command schedules."""

import numpy as np
import pytest

from pzh.valves import (
    PatternError,
    ValveTimes,
    check_timing,
    opening_pieces,
    overlap_free_limit,
    parse_pattern,
    schedule_from_commands,
)


def _s(pieces, t):
    for p in pieces:
        if p.t0 <= t <= p.t1:
            return p.a + p.b * t
    raise AssertionError(t)


def test_opening_ramps_linearly_and_is_continuous():
    ps = opening_pieces([(0.1, 0.3), (0.5, 0.7)], 1.0, 0.05, 0.02)
    for a, b in zip(ps, ps[1:], strict=False):
        assert a.t1 == pytest.approx(b.t0)
        assert a.a + a.b * a.t1 == pytest.approx(b.a + b.b * b.t0, abs=1e-12)
    assert _s(ps, 0.125) == pytest.approx(0.5)  # half way up the 50 ms opening ramp
    assert _s(ps, 0.31) == pytest.approx(0.5)  # half way down the 20 ms closing ramp
    assert _s(ps, 0.2) == 1.0 and _s(ps, 0.4) == 0.0
    assert [p.kind for p in ps].count("opening") == 2


def test_short_window_leaves_valve_partly_open():
    """Sec. 2.7, eq. 2.65: above 1/(2 t_tr) a valve never opens fully."""
    t_tr, f = 0.05, 15.0
    T = 1 / f
    first = (T / 2) / t_tr  # reached at the first close command, from closed
    rate = opening_pieces([(0.0, T / 2), (T, 1.5 * T)], 2 * T, t_tr, t_tr, motion="rate")
    peak = max(max(p.a + p.b * p.t0, p.a + p.b * p.t1) for p in rate)
    assert peak == pytest.approx(first) and peak < 1.0
    assert _s(rate, T) == 0.0  # closed again at the full-stroke rate before the next window
    stroke = opening_pieces([(0.0, T / 2), (T, 1.5 * T)], 2 * T, t_tr, t_tr)
    assert _s(stroke, T / 2) == pytest.approx(first)
    # every transition lasts t_tr: closing from 2/3 open is interrupted at T by the next
    # open command, 1/3 of the way down; the next opening starts from there
    left = first * (1 - (T / 2) / t_tr)
    assert _s(stroke, T) == pytest.approx(left)
    assert _s(stroke, 1.5 * T) == pytest.approx(left + (1 - left) * (T / 2) / t_tr)
    assert max(max(p.a + p.b * p.t0, p.a + p.b * p.t1) for p in stroke) < 1.0


def test_stroke_motion_makes_offset25_overlap_above_table_5_3():
    """Table 5.3: with 25 % offset windows, the closing valve is still moving when the other
    opens once 0.25 T < t_tr (stroke motion); with rate motion it never is."""
    from pzh.valves import valve_modes
    t_tr = 0.05
    for f, motion, overlaps in [(4.5, "stroke", False), (5.5, "stroke", True),
                                (5.5, "rate", False), (9.0, "rate", False)]:
        wins = parse_pattern("offset25").command_windows(f, 3 / f)
        pieces = {v: opening_pieces(wins[v], 3 / f, t_tr, t_tr, motion=motion) for v in "AB"}
        modes = {m for _, _, m in valve_modes(pieces, 3 / f)}
        assert ("overlap" in modes) == overlaps, (f, motion)


def test_zero_transition_time_switches_instantly():
    ps = opening_pieces([(0.1, 0.3)], 0.5, 0.0, 0.0)
    assert [p.kind for p in ps] == ["closed", "open", "closed"]


def test_patterns():
    assert parse_pattern("onset50").windows == {"B": ((0.0, 0.5),), "A": ((0.5, 1.0),)}
    assert parse_pattern("offset25").direction == "BA"
    assert parse_pattern("offset25-AB").direction == "AB"
    d = parse_pattern("duty:B=0.1-0.4,A=0.6-0.9")
    assert d.windows["B"] == ((0.1, 0.4),) and d.is_pumping
    wins = parse_pattern("offset25").command_windows(2.0, 1.0)
    assert wins["B"] == [(0.1, 0.225), (0.6, 0.725)]


@pytest.mark.parametrize("bad, msg", [
    ("offset99", "unknown pattern"),
    ("duty:B=0.5-0.2", "start < end"),
    ("duty:B=0.1-0.5,B=0.4-0.6", "overlapping"),
    ("duty:C=0.1-0.2", "cannot read"),
])
def test_bad_patterns_fail_clearly(bad, msg):
    with pytest.raises(PatternError, match=msg):
        parse_pattern(bad)


def test_transition_longer_than_half_period_is_refused():
    times = {"A": ValveTimes(0.05, 0.05), "B": ValveTimes(0.2, 0.05)}
    with pytest.raises(PatternError, match=r"valve B: opening time 0.2 s is longer than half"):
        check_timing(parse_pattern("onset50"), 3.0, times)


@pytest.mark.parametrize("t_tr, f_max", [(0.01, 25.0), (0.03, 8.333), (0.05, 5.0),
                                         (0.07, 3.571), (0.09, 2.778)])
def test_overlap_free_limit_matches_table_5_3(t_tr, f_max):
    assert overlap_free_limit(parse_pattern("offset25"), t_tr) == pytest.approx(f_max, rel=1e-3)
    assert overlap_free_limit(parse_pattern("onset50"), t_tr) == pytest.approx(1 / (2 * t_tr))


def test_schedule_from_noisy_commands_with_debounce():
    rng = np.random.default_rng(0)
    t = np.arange(0, 1, 1e-4)
    cmd = np.where((t % 0.5) < 0.25, 6.0, -1.5) + rng.normal(0, 0.2, t.size)
    cmd[3000:3003] = 6.0  # a 0.3 ms glitch while closed
    wins = schedule_from_commands(t, cmd, debounce=2e-3)
    assert len(wins) == 2
    assert wins[0][0] == pytest.approx(0.0, abs=1e-3)
    assert wins[0][1] == pytest.approx(0.25, abs=1e-3)
    assert wins[1][0] == pytest.approx(0.5, abs=1e-3)
    assert wins[1][1] == pytest.approx(0.75, abs=1e-3)
    # without the debounce the glitch is a window of its own, 0.3 ms long
    raw = schedule_from_commands(t, cmd)
    assert len(raw) == 3 and raw[1][1] - raw[1][0] == pytest.approx(3e-4, abs=1e-4)


def test_valve_open_at_the_first_sample():
    t = np.linspace(0, 1, 101)
    assert schedule_from_commands(t, np.full(t.size, 6.0)) == [(0.0, np.inf)]
