"""Performance curves (first piece of the predictions issue)."""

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
    assert (df.dropna().speed_mm_s > 0).all()  # BA: towards side A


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
