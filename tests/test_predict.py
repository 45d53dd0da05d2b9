"""Performance curves, covariance bands, timing optimiser and load limit (pzh.predict)."""

import numpy as np
import pytest

from pzh.cli import main
from pzh.predict import params_from_result, performance_curve
from pzh.rig import load_rig


def test_curve_limits_and_the_turn_down_of_onset50(tmp_path):
    rig = load_rig()
    df = performance_curve(rig, ["offset25", "onset50"], np.array([1.0, 5.0, 9.0, 11.0]),
                           cycles=3)
    off = df[df.pattern == "offset25-BA"]
    on = df[df.pattern == "onset50-BA"]
    assert off.overlap_free_limit_hz.iloc[0] == pytest.approx(1 / (4 * 0.05))  # table 5.3
    assert on.overlap_free_limit_hz.iloc[0] == pytest.approx(1 / (2 * 0.05))  # eq. 2.65
    # onset50 overlaps at every edge; its displacement per cycle falls with frequency
    assert on.overlap.iloc[:3].all()
    assert on.dx_per_cycle_um.iloc[0] > on.dx_per_cycle_um.iloc[1] > on.dx_per_cycle_um.iloc[2]
    # 11 Hz: the 50 ms valves cannot follow (t_tr > T/2): listed, not simulated
    assert np.isnan(on.speed_mm_s.iloc[3])
    assert (on.speed_mm_s.iloc[:3] > 0).all()  # BA: towards side A
    # offset25 overlaps only above 1/(4 t_tr) = 5 Hz, and its speed turns down there
    assert list(off.overlap.iloc[:3]) == [False, False, True]
    assert off.speed_mm_s.iloc[1] > 0 and off.speed_mm_s.iloc[2] < 0.5 * off.speed_mm_s.iloc[1]


@pytest.mark.parametrize("t_tr, limit", [(0.03, 8.3), (0.07, 3.6)])
def test_offset25_overlap_starts_at_the_table_5_3_frequency(t_tr, limit):
    """Table 5.3 rounds 1/(4 t_tr): 8.3 Hz for 30 ms, 3.6 Hz for 70 ms."""
    df = performance_curve(load_rig(), ["offset25"], np.array([0.97 * limit, 1.03 * limit]),
                           cycles=2, transition_time=t_tr)
    assert df.overlap_free_limit_hz.iloc[0] == pytest.approx(limit, rel=0.01)
    assert list(df.overlap) == [False, True]


def test_predict_cli_with_a_fit_result(tmp_path, capsys):
    from pathlib import Path

    res = Path(__file__).resolve().parents[1] / "identification" / "results" / \
        "caseII-default.result.json"
    p = params_from_result(res)
    assert 0 < p["air.pipe_A"] < 0.2 and "air.pump" in p
    out = tmp_path / "p.csv"
    assert main(["predict", "--params", str(res), "--freqs", "2:4:2", "--pattern",
                 "offset25-AB", "--out", str(out), "--plot", str(tmp_path / "p.png")]) == 0
    import pandas as pd

    df = pd.read_csv(out)
    assert list(df.columns[:4]) == ["pattern", "freq_hz", "speed_mm_s", "dx_per_cycle_um"]
    assert (df.speed_mm_s < 0).all()  # AB: towards side B


def test_covariance_samples_reproduce_the_fit_uncertainty():
    """Samples are drawn in the fit's (log) space: their spread matches the reported one."""
    import json
    from pathlib import Path

    from pzh.predict import parameter_samples

    res = Path(__file__).resolve().parents[1] / "identification" / "results" / \
        "caseII-default.result.json"
    doc = json.loads(res.read_text())
    draws = parameter_samples(res, 4000, seed=3)
    names = [n for n in doc["correlation"]["names"] if not n.startswith("drive.")]
    logs = {n: np.log([d[n] for d in draws]) for n in names}
    for n in names:
        est, se = doc["parameters"][n]["estimate"], doc["parameters"][n]["std_error"]
        assert np.mean(logs[n]) == pytest.approx(np.log(est), abs=4 * se / est / np.sqrt(4000))
        assert np.std(logs[n]) == pytest.approx(se / est, rel=0.06)
    keep = [doc["correlation"]["names"].index(n) for n in names]
    C = np.array(doc["correlation"]["matrix"])[np.ix_(keep, keep)]
    emp = np.corrcoef(np.vstack([logs[n] for n in names]))
    assert np.abs(emp - C).max() < 0.06
    assert all(d["air.pump"] == doc["fixed"]["air.pump"] for d in draws[:5])


def test_load_work_balances_the_pressure_work_and_the_blocked_force():
    """Over a steady cycle the piston's kinetic energy returns to itself, so the pressure
    work on the piston equals the work done on the load (F dx), and pumping stops at the
    blocked force."""
    from pzh.predict import blocked_force, pumping_point

    rig = load_rig()
    for F in (100.0, 200.0):
        r = pumping_point(rig, "offset25-BA", 3.0, cycles=3, load_force=F)
        assert r.hydraulic_work_mJ == pytest.approx(F * r.dx_per_cycle_um * 1e-3,
                                                       rel=5e-3)
        assert 0 < r.efficiency < 0.05  # the stack's reactive energy is not recovered
    lim = blocked_force(rig, "offset25-BA", 3.0, cycles=3)
    from pzh.network import build_network

    A = build_network(rig).piston_area("cylinder.B")
    assert 100.0 < lim.force < 2 * rig.fluid.fill_pressure * A  # closed unit: p_i bounds it
    ok = pumping_point(rig, "offset25-BA", 3.0, cycles=3, load_force=lim.force)
    assert 0 < ok.dx_per_cycle_um < lim.dx_free_um
    assert ok.min_pressure_kPa * 1e3 > rig.fluid.vapour_pressure
    bad = pumping_point(rig, "offset25-BA", 3.0, cycles=3,
                        load_force=lim.force + lim.resolution)
    assert 0 < lim.resolution < 1.0
    assert (bad.dx_per_cycle_um <= 0 if lim.limited_by == "stall"
            else bad.min_pressure_kPa * 1e3 <= rig.fluid.vapour_pressure)
    # AB pumps the other way: the same load magnitude opposes it
    ab = pumping_point(rig, "offset25-AB", 3.0, cycles=3, load_force=150.0)
    ab0 = pumping_point(rig, "offset25-AB", 3.0, cycles=3)
    assert ab0.dx_per_cycle_um < ab.dx_per_cycle_um < 0


def test_timing_optimiser_beats_the_thesis_patterns():
    """The optimiser searches a family containing offset25 (phase 0.2, duty 0.25) and onset50
    (phase 0, duty 0.5). onset50 is a point of its 4 x 4 grid, so the optimum beating it
    says nothing; what is checked is the optimum against timings it never evaluated,
    simulated here: offset25 (off the grid), two near onset50 and two near the optimum.
    None is faster (1 % allowed: the speed over 3 cycles is jagged at that scale in the
    phase)."""
    from pzh.predict import duty_pattern, optimise_timing, pumping_point

    rig = load_rig()
    opt = optimise_timing(rig, 5.0, 0.05, grid=4, cycles=3)
    seen = {(round(a, 4), round(b, 4)) for a, b in zip(opt.table.phase, opt.table.duty,
                                                        strict=True)}
    assert (0.0, 0.5) in seen  # onset50 is on the grid
    probes = [(0.2, 0.25), (0.04, 0.46), (0.96, 0.46), (0.15, 0.1), (0.23, 0.07)]
    assert not seen & set(probes)
    speed = {pq: pumping_point(rig, duty_pattern(*pq), 5.0, cycles=3).speed_mm_s
             for pq in probes}
    offset25 = pumping_point(rig, "offset25-BA", 5.0, cycles=3).speed_mm_s
    assert offset25 == pytest.approx(speed[(0.2, 0.25)], rel=1e-6)  # the family holds it
    onset50 = pumping_point(rig, "onset50-BA", 5.0, cycles=3).speed_mm_s
    on_grid = opt.table[(opt.table.phase == 0.0) & (opt.table.duty == 0.5)].speed_mm_s
    assert on_grid.iloc[0] == pytest.approx(onset50, rel=1e-6)  # and onset50
    assert all(v > 0 for v in speed.values())  # all pump towards side A
    assert max(speed.values()) <= 1.01 * opt.speed_mm_s, (speed, opt.speed_mm_s)
    assert opt.speed_mm_s > 2 * offset25 and opt.speed_mm_s > 1.5 * onset50
    again = pumping_point(rig, opt.pattern, 5.0, cycles=3).speed_mm_s
    assert again == pytest.approx(opt.speed_mm_s, rel=1e-3)


def test_amplifier_limits_are_flagged():
    rig = load_rig()
    r = pumping_point_at(rig, 3e-3)
    assert r.limits_exceeded == ""
    hot = pumping_point_at(rig, 7e-3)  # 7 mC on 39 uF is ~180 V > 150 V
    assert "voltage" in hot.limits_exceeded and hot.max_voltage_V > 150


def pumping_point_at(rig, amplitude):
    from pzh.predict import pumping_point

    return pumping_point(rig, "offset25-BA", 3.0, cycles=2, amplitude=amplitude)
