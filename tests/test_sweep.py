"""Sweeps: specs, sampling, sensitivity indices, backends, resumption and lost workers."""

import json
import os
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pzh.predict import pumping_point
from pzh.rig import load_rig
from pzh.sweep import SweepError, cases, load_sweep, run_sweep, spec_from_dict

OUTS = ["case", "speed_mm_s", "dx_per_cycle_um", "status"]

# 5 x 5 x 2 parameter sets at 4 operating points: 200 simulations of 2 cycles each
BIG = {
    "method": "grid", "cycles": 2, "outputs": ["speed_mm_s", "dx_per_cycle_um"],
    "operating": {"pattern": ["offset25-BA", "onset50-AB"], "freq_hz": [3.0, 5.0]},
    "parameters": {"air.cylinder": [0.001, 0.003, 0.01, 0.02, 0.04],
                   "valves.transition_time": ["20 ms", "30 ms", "40 ms", "45 ms", "50 ms"],
                   "loss.valves": [0.5, 2.0]},
}


def write_spec(tmp_path: Path, raw: dict) -> Path:
    lines = []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{json.dumps(kk)} = {json.dumps(vv)}" for kk, vv in v.items()]
    p = tmp_path / "sweep.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_grid_cases_are_the_product_and_each_row_is_pumping_point(tmp_path):
    spec = load_sweep(write_spec(tmp_path, {**BIG, "parameters": {
        "air.cylinder": [0.002, 0.02], "valves.transition_time": ["30 ms", "50 ms"]},
        "operating": {"pattern": ["offset25-BA"], "freq_hz": [3.0]}}))
    cs = cases(spec)
    assert len(cs) == 4 and cs[1]["valves.transition_time"] == pytest.approx(0.05)
    run = run_sweep(spec, tmp_path / "out", backend="serial", progress=False)
    assert run.ran == 4 and (run.table.status == "ok").all()
    rig = load_rig()
    for _, row in run.table.iterrows():
        ref = pumping_point(rig, "offset25-BA", 3.0, {"air.cylinder": row["air.cylinder"]},
                            cycles=2, transition_time=row["valves.transition_time"])
        assert row.speed_mm_s == pytest.approx(ref.speed_mm_s, rel=1e-12)
    # faster valves pump more per cycle at 3 Hz (less of the window spent opening)
    t = run.table
    for air in (0.002, 0.02):
        s = t[t["air.cylinder"] == air].sort_values("valves.transition_time").speed_mm_s
        assert s.iloc[0] > s.iloc[1] > 0
    on_disk = pd.read_csv(tmp_path / "out" / "results.csv")
    assert list(on_disk.case) == [0, 1, 2, 3]
    assert pd.read_parquet(tmp_path / "out" / "results.parquet").shape == on_disk.shape


def test_sobol_finds_an_inert_parameter_and_the_one_that_matters(tmp_path):
    """stack.max_current only flags the amplifier limit; it cannot change the speed, so its
    total index must vanish while the transition time's dominates."""
    spec = spec_from_dict({
        "method": "sobol", "samples": 16, "cycles": 2, "seed": 4, "outputs": ["speed_mm_s"],
        "operating": {"pattern": ["offset25-BA"], "freq_hz": [4.0]},
        "parameters": {"valves.transition_time": ["20 ms", "60 ms"],
                       "stack.max_current": ["1 A", "3 A"],
                       "air.cylinder": [0.001, 0.03]},
        "log": {"air.cylinder": True}})
    X = np.array([[c["valves.transition_time"], c["stack.max_current"], c["air.cylinder"]]
                  for c in cases(spec)])
    assert X.shape == (16 * (3 + 2), 3)
    assert X[:, 2].min() >= 0.001 and X[:, 2].max() <= 0.03
    assert np.median(X[:, 2]) < 0.01  # log-uniform, not uniform (median ~0.0055)
    run = run_sweep(spec, None, backend="serial", progress=False)
    idx = run.indices.set_index("parameter")
    assert abs(idx.loc["stack.max_current", "ST"]) < 1e-9
    assert idx.loc["valves.transition_time", "ST"] > 0.5
    assert idx.loc["valves.transition_time", "ST"] > idx.loc["air.cylinder", "ST"]


def test_morris_ranks_the_same_way(tmp_path):
    spec = spec_from_dict({
        "method": "morris", "samples": 4, "cycles": 2, "seed": 2, "outputs": ["speed_mm_s"],
        "operating": {"pattern": ["offset25-BA"], "freq_hz": [4.0]},
        "parameters": {"valves.transition_time": ["20 ms", "60 ms"],
                       "stack.max_current": ["1 A", "3 A"]}})
    run = run_sweep(spec, None, backend="serial", progress=False)
    idx = run.indices.set_index("parameter")
    assert idx.loc["stack.max_current", "mu_star"] == pytest.approx(0.0, abs=1e-12)
    assert idx.loc["valves.transition_time", "mu_star"] > 0.01


def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path):
    raw = {**BIG, "parameters": {"air.cylinder": [0.002, 0.01, 0.02],
                                 "loss.valves": [0.5, 2.0]},
           "operating": {"pattern": ["offset25-BA"], "freq_hz": [3.0]}}
    spec = spec_from_dict(raw)
    full = run_sweep(spec, None, backend="serial", progress=False).table

    def stop_after_two(row, n):
        if n == 2:
            raise KeyboardInterrupt

    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, backend="serial", progress=False, on_row=stop_after_two)
    assert len((out / "results.jsonl").read_text().splitlines()) == 2
    with (out / "results.jsonl").open("a") as fh:  # a line cut by a crash
        fh.write('{"case": 5, "speed_')
    again = run_sweep(spec, out, backend="serial", progress=False)
    assert (again.resumed, again.ran) == (2, 4)
    pd.testing.assert_frame_equal(again.table[OUTS], full[OUTS])
    other = spec_from_dict({**raw, "cycles": 3})
    with pytest.raises(SweepError, match="different sweep"):
        run_sweep(other, out, backend="serial", progress=False)


def _die_once(spec, case):
    """A case function whose worker process dies the first time it meets case 3."""
    from pzh.sweep import run_case

    marker = Path(os.environ["PZH_TEST_MARKER"])
    if case["case"] == 3 and not marker.exists():
        marker.write_text("died")
        os._exit(1)
    return run_case(spec, case)


def test_local_pool_replaces_a_dead_worker(tmp_path, monkeypatch):
    monkeypatch.setenv("PZH_TEST_MARKER", str(tmp_path / "marker"))
    spec = spec_from_dict({**BIG, "parameters": {"air.cylinder": [0.002, 0.01, 0.02]},
                           "operating": {"pattern": ["offset25-BA"], "freq_hz": [3.0, 5.0]}})
    ref = run_sweep(spec, None, backend="serial", progress=False).table
    run = run_sweep(spec, tmp_path / "o", backend="local", jobs=2, progress=False,
                    case_function=_die_once)
    assert (tmp_path / "marker").exists()
    assert (run.table.status == "ok").all()
    pd.testing.assert_frame_equal(run.table[OUTS], ref[OUTS])


def test_200_simulations_on_a_dask_cluster_equal_the_local_ones_despite_a_killed_worker(
        tmp_path):
    from dask.distributed import Client, LocalCluster

    spec = spec_from_dict(BIG)
    assert len(cases(spec)) >= 200
    local = run_sweep(spec, tmp_path / "local", backend="local", jobs=2, progress=False)
    assert local.ran == 200 and (local.table.status == "ok").all()

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    killed = []

    def kill_a_worker(row, n):
        if n == 40 and not killed:
            pids = client.run(os.getpid)
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        run = run_sweep(spec, tmp_path / "dask", backend="dask",
                        scheduler=cluster.scheduler_address, progress=False,
                        on_row=kill_a_worker)
    finally:
        client.close()
        cluster.close()
    assert killed and run.ran == 200
    pd.testing.assert_frame_equal(run.table[OUTS], local.table[OUTS])
    jl = (tmp_path / "dask" / "results.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["case"] for x in jl) == list(range(200))


@pytest.mark.parametrize("patch,match", [
    ({"parameters": {"air.nowhere": [0.1, 0.2]}}, "parameters.air.nowhere: unknown"),
    ({"method": "sobol", "samples": 10, "parameters": {"loss.valves": [0.5, 2.0]}},
     "samples = 10: Sobol"),
    ({"method": "sobol", "parameters": {"air.cylinder": [0.02, 0.01]}}, "low < high"),
    ({"outputs": ["speed"]}, "outputs: 'speed' unknown"),
    ({"operating": {"pattern": ["sideways"]}}, "operating.pattern"),
    ({"parameters": {"valves.transition_time": ["fast"]}}, "valves.transition_time"),
    ({"colour": "red"}, "colour: unknown key; allowed here: rig, method"),
])
def test_bad_specs_name_the_key(tmp_path, patch, match):
    with pytest.raises(SweepError, match=match) as e:
        load_sweep(write_spec(tmp_path, {**BIG, **patch}))
    assert "sweep.toml" in str(e.value)


def test_sweep_cli(tmp_path, capsys):
    from pzh.cli import main

    p = write_spec(tmp_path, {"method": "morris", "samples": 2, "cycles": 2,
                              "outputs": ["speed_mm_s"],
                              "operating": {"pattern": ["offset25-BA"], "freq_hz": [4.0]},
                              "parameters": {"valves.transition_time": ["20 ms", "60 ms"],
                                             "air.cylinder": [0.001, 0.03]}})
    assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--backend", "serial",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "6 cases (6 run now, 0 from before)" in text and "mu_star" in text
    assert (tmp_path / "o" / "indices.csv").exists()
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
