"""Lab files: round trip through pzh synth, and every malformed CSV gives a clear error."""

import json
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pzh.drives import triangular_charge
from pzh.io import ExperimentError, load_experiment
from pzh.metrics import harmonics, noise_level
from pzh.model import build_model
from pzh.rig import load_rig
from pzh.simulate import simulate
from pzh.synth import SynthSettings, synthesize

DESC = """
[experiment]
name = "t"
csv = "data.csv"
kind = "oscillation"
frequency = "10 Hz"
[columns]
time = {{ column = "t", unit = "{tu}" }}
current = {{ column = "i", unit = "mA" }}
displacement = {{ column = "x", unit = "um" }}
"""


def _write(tmp_path, csv_text, tu="s", desc=DESC):
    (tmp_path / "data.csv").write_text(csv_text)
    f = tmp_path / "exp.toml"
    f.write_text(desc.format(tu=tu))
    return f


def _good_csv(n=400):
    t = np.arange(n) / 2000.0
    i = np.where((t * 10) % 1 < 0.5, 130.0, -130.0)
    x = 10 * np.sin(2 * np.pi * 10 * t)
    return "t,i,x\n" + "".join(f"{a:.6f},{b:.3f},{c:.4f}\n" for a, b, c in zip(t, i, x,
                                                                             strict=True))


def test_round_trip_reproduces_clean_charge_and_displacement(tmp_path):
    """A synthetic file read back reproduces the clean signals within the noise level."""
    s = SynthSettings(rate=10e3, current_noise=0.01, current_offset=0.02,
                      displacement_noise=0.01, vibrometer_half_range=20e-6, seed=3)
    p = synthesize(tmp_path, "rt", pattern="one-sided-B", freq=20.0, cycles=4, settings=s)
    e = load_experiment(p["toml"])
    truth = json.loads(p["truth"].read_text())
    m = build_model(load_rig())
    ppc = int(round(10e3 / 20 / 2)) * 2
    clean = simulate(m, triangular_charge(20.0, 6.5e-3, cycles=4, points_per_cycle=ppc),
                     params=truth["params"])
    assert e.t.size == clean.t.size
    # charge: the integrated noise is a random walk of sigma_i * sqrt(T dt)
    q_sigma = s.current_noise * np.sqrt(e.t[-1] / e.rate)
    dq = e.charge - clean["charge_mC"] * 1e-3
    assert np.abs(dq).max() < 4 * q_sigma + 2 * s.current_noise / e.rate
    # displacement: unwrapped (it left the +-20 um range) and within the noise
    assert any("undone at" in r and "0 jump" not in r for r in e.report)
    dx = e.xc_um - (clean.xc_um - clean.xc_um[0])
    sigma = truth["displacement_noise_m"] * 1e6
    assert abs(np.mean(dx)) < 4 * sigma  # referred to one noisy first sample
    assert np.std(dx) == pytest.approx(sigma, rel=0.15)
    assert noise_level(e.xc_um) == pytest.approx(sigma, rel=0.15)


def test_pumping_commands_become_windows(tmp_path):
    p = synthesize(tmp_path, "pump", pattern="offset25", freq=3.0, cycles=2,
                   settings=SynthSettings(rate=4e3, seed=1))
    e = load_experiment(p["toml"])
    T, dt = 1 / 3.0, 1 / e.rate
    opens = np.array([a for a, _ in e.valve_windows["B"]])
    closes = np.array([b for _, b in e.valve_windows["A"]])
    assert np.abs(opens - np.array([0.2, 1.2]) * T).max() <= dt + 1e-9  # one sample at most
    assert np.abs(closes - np.array([0.95, 1.95]) * T).max() <= dt + 1e-9


def test_fft_metric_recovers_a_triangle_and_a_sine():
    """Table 5.1's harmonics: a triangle has odd harmonics 1/n^2 of the fundamental."""
    n, cycles = 1000, 8
    t = np.arange(n * cycles) / (n * 10.0)
    ph = (t * 10.0) % 1.0
    tri = np.where(ph < 0.5, 4 * ph - 1, 3 - 4 * ph)
    h = harmonics(t, tri, 10.0, orders=(1, 2, 3, 5, 7))
    assert h[1] == pytest.approx(8 / np.pi**2, rel=1e-3)
    for k in (3, 5, 7):
        assert h[k] / h[1] == pytest.approx(1 / k**2, rel=1e-3)
    assert h[2] < 1e-9
    sine = 3.0 * np.sin(2 * np.pi * 10.0 * t + 0.3)
    assert harmonics(t, sine, 10.0)[1] == pytest.approx(3.0, rel=1e-3)


@pytest.mark.parametrize("csv, msg", [
    ("", "is empty"),
    ("t,i,x\n", "no data rows"),
    ("t,i\n0,1\n", r"column\(s\) \['x'\] not found"),
    ("t,i,x,x\n0,1,2,3\n", "duplicated column"),
    ("t,i,x\n0,1,2\n0.001,abc,3\n", r"line 3, column 'i': 'abc' is not a number"),
    ("t,i,x\n0,1,2\n0.001,,3\n0.002,1,1\n0.003,1,1\n", "missing value"),
    ("t,i,x\n0,1,2\n0.002,1,3\n0.001,1,1\n0.003,1,1\n", "time does not increase"),
    ("t,i,x\n0,1,2\n0.001,1,3\n0.003,1,1\n0.004,1,1\n", "not uniformly sampled"),
    ("t,i,x\n0,1,2\n0.001,1,1e400\n0.002,1,1\n0.003,1,1\n", "infinite"),
    ("t,i,x\n0,1,2\n0.001,1,5e7\n0.002,1,1\n0.003,1,1\n", "implausible"),
])
def test_malformed_csv_messages(tmp_path, csv, msg):
    with pytest.raises(ExperimentError, match=msg):
        load_experiment(_write(tmp_path, csv))


def test_wrong_units_and_keys(tmp_path):
    with pytest.raises(ExperimentError, match=r"columns.time.unit.*not a time"):
        load_experiment(_write(tmp_path, _good_csv(), tu="mm"))
    bad = DESC.replace('kind = "oscillation"', 'kind = "osc"')
    with pytest.raises(ExperimentError, match="experiment.kind"):
        load_experiment(_write(tmp_path, _good_csv(), desc=bad))
    bad = DESC.replace("[columns]", "[columns]\nspeed = {{ column = \"v\", unit = \"m/s\" }}")
    with pytest.raises(ExperimentError, match="columns.speed: unknown role"):
        load_experiment(_write(tmp_path, _good_csv(), desc=bad))


def test_header_block_and_gap_interpolation(tmp_path):
    csv = "# rig: test bench 2\n# operator = KN\n" + _good_csv()
    lines = csv.splitlines()
    lines[10] = lines[10].split(",")[0] + ",," + lines[10].split(",")[2]
    desc = DESC + '[conditioning]\ngaps = "interpolate"\n'
    e = load_experiment(_write(tmp_path, "\n".join(lines) + "\n", desc=desc))
    assert e.metadata == {"rig": "test bench 2", "operator": "KN"}
    assert any("1 missing value(s) interpolated" in r for r in e.report)


def test_lowpass_refuses_to_touch_the_harmonics(tmp_path):
    desc = DESC + '[conditioning]\nlowpass = "50 Hz"\n'
    with pytest.raises(ExperimentError, match="12.5 x the fundamental"):
        load_experiment(_write(tmp_path, _good_csv(), desc=desc))


cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.text(alphabet=string.ascii_letters + string.digits + " .,-+eE", max_size=8),
    st.just(""),
)


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=st.lists(st.sampled_from(["t", "i", "x", "y", "t"]), min_size=0, max_size=5),
       rows=st.lists(st.lists(cell, min_size=0, max_size=5), min_size=0, max_size=12))
def test_any_malformed_csv_gives_a_clear_error_or_a_valid_result(tmp_path, header, rows):
    """Never a traceback from deep inside pandas, never a silently wrong result."""
    text = ",".join(header) + "\n" + "".join(",".join(r) + "\n" for r in rows)
    f = _write(tmp_path, text)
    try:
        e = load_experiment(f)
    except ExperimentError as exc:
        assert "data.csv" in str(exc) or "exp.toml" in str(exc)
        return
    # accepted: then it must really be a clean, uniform, finite trace
    assert np.all(np.isfinite(e.t)) and np.all(np.diff(e.t) > 0)
    assert np.all(np.isfinite(e.displacement)) and np.all(np.isfinite(e.charge))
