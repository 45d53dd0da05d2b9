"""Identification: exact Jacobian against central differences, and spec validation."""

import numpy as np
import pytest

from pzh.identify import (
    SpecError,
    experiment_function,
    load_spec,
    prepare,
)
from pzh.io import load_experiment
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions
from pzh.synth import SynthSettings, synthesize

SPEC = """
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "{exp}"
[parameters]
{params}
"""


@pytest.fixture(scope="module")
def pump_exp(tmp_path_factory):
    d = tmp_path_factory.mktemp("exp")
    p = synthesize(d, "p", pattern="onset50", freq=5.0, cycles=1, transition_time=0.05,
                   params={"air.pipe_A": 0.02}, settings=SynthSettings(rate=1e3, seed=2))
    return p["toml"]


def test_exact_jacobian_matches_central_differences(pump_exp):
    """Including the transition-time column, to 1e-5 relative (tight tolerances)."""
    from pzh.identify import ExperimentSpec

    m = build_model(load_rig(), ModelOptions(pumping=True, inertia_cutoff=5e3))
    names = ["air.pipe_A", "loss.valves", "valves.transition_time"]
    vals = {"air.pipe_A": 0.02, "loss.valves": 1.0, "valves.transition_time": 0.05}
    pe = prepare(load_experiment(pump_exp), ExperimentSpec(pump_exp, points_per_cycle=40))
    so = SolverOptions(rtol=1e-10, atol=1e-10, max_order=5)
    y, J = experiment_function(m, pe, names, vals, so)(np.array([vals[n] for n in names]))
    for j, n in enumerate(names):
        h = vals[n] * 1e-4
        vp, vm = dict(vals), dict(vals)
        vp[n] += h
        vm[n] -= h
        yp, _ = experiment_function(m, pe, names, vp, so)(np.array([vp[k] for k in names]))
        ym, _ = experiment_function(m, pe, names, vm, so)(np.array([vm[k] for k in names]))
        fd = (yp - ym) / (2 * h)
        scale = np.abs(fd).max()
        assert scale > 0
        assert np.abs(J[:, j] - fd).max() < 1e-5 * scale, n


def test_bad_specs_fail_before_simulating(tmp_path, pump_exp):
    def spec(params, exp=pump_exp, extra=""):
        f = tmp_path / "s.toml"
        f.write_text(SPEC.format(exp=exp, params=params) + extra)
        return f

    with pytest.raises(SpecError, match="parameters.air.pipe_Z: unknown parameter"):
        load_spec(spec('"air.pipe_Z" = { guess = 0.01, min = 0.001, max = 0.1 }'))
    with pytest.raises(SpecError, match="guess 0.5 must lie strictly between"):
        load_spec(spec('"air.pipe_A" = { guess = 0.5, min = 0.001, max = 0.1 }'))
    with pytest.raises(SpecError, match="no such experiment description"):
        load_spec(spec('"air.pipe_A" = { guess = 0.01, min = 0.001, max = 0.1 }',
                       exp=str(tmp_path / "missing.toml")))
    other = tmp_path / "other.toml"
    other.write_text(pump_exp.read_text().replace('rig = "nasser2000-double-ended"',
                                                  'rig = "nasser2000-single-ended"')
                     .replace('csv = "p.csv"', f'csv = "{pump_exp.parent / "p.csv"}"'))
    with pytest.raises(SpecError, match="one fit is one rig"):
        load_spec(spec('"air.pipe_A" = { guess = 0.01, min = 0.001, max = 0.1 }', exp=other))


def test_default_spec_loads():
    from pathlib import Path

    spec = load_spec(Path(__file__).resolve().parents[1] / "identification" / "caseII.toml")
    assert len(spec.experiments) == 4 and len(spec.free) == 6
    assert {p.transform for p in spec.free} == {"log"}
