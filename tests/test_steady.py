"""A test recorded in steady operation, simulated as one period (pzh.steady).

The one-period trace is judged against a full transient from rest by ``pzh.simulate`` (the
run the recording would be, had it been simulated cycle by cycle), not against itself."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from pzh.drives import Drive
from pzh.errors import InputError
from pzh.identify import ExperimentSpec, experiment_function, prepare
from pzh.identify.experiments import model_key
from pzh.identify.spec import SpecError, drive_gain_name, resolve_drive
from pzh.io import load_experiment
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions, simulate
from pzh.steady import SteadyPlan, decide, settling_cycles
from pzh.synth import SynthSettings, synthesize
from pzh.valves import make_schedule

ROOT = Path(__file__).resolve().parents[1]
LAB = {"air.pipe_A": 0.006, "air.pipe_B": 0.003, "air.cylinder": 0.002,
       "fluid.viscosity": 0.19, "valves.transition_time": 0.03}


def test_one_period_extended_is_the_periodic_trace_with_its_advance():
    """x(t) = p(t mod T) + 2.5 t/T: the period simulated after W cycles, extended, gives it
    back at every sample of every cycle, and the Jacobian the same way."""
    f, W = 3.0, 2
    t = np.arange(0, 7 / f, 1 / 997.0)  # a rate not commensurate with the period
    plan = SteadyPlan(f, W, t, 0.0)
    s = plan.sim_times()

    def periodic(x):
        return np.sin(2 * np.pi * f * x) + 0.3 * np.cos(6 * np.pi * f * x) + 2.5 * f * x

    y, J = plan.extend(periodic(s), np.column_stack([periodic(s), 2 * s]))
    np.testing.assert_allclose(y, periodic(t), atol=1e-9)
    np.testing.assert_allclose(J[:, 0], periodic(t), atol=1e-9)
    np.testing.assert_allclose(J[:, 1], 2 * t, atol=1e-9)  # a pure advance extends to itself


def test_every_cycle_is_the_run_after_its_settling_cycles():
    f, W = 5.0, 3
    t = np.arange(0, 4 / f, 1 / 1000.0)
    plan = SteadyPlan(f, W, t, 0.0, every_cycle=True)
    s = plan.sim_times()
    assert s[0] == 0.0 and s[-1] == pytest.approx(W / f + t[-1])
    y, J = plan.extend(np.cos(s) + s, np.column_stack([s]))
    np.testing.assert_allclose(y, np.cos(W / f + t) + W / f + t, atol=1e-12)
    np.testing.assert_allclose(J[:, 0], W / f + t, atol=1e-12)


def test_recorded_commands_repeat_over_the_simulation():
    """Each window's phase and length averaged over the recorded cycles (edges a sample
    off either way average out), repeated by whole periods: a window open across a cycle's
    end, and one open at the recording's start, come out once per period over the span."""
    from pzh.steady import periodic_windows

    T = 0.2
    rec = [(-0.05, 0.04), (0.151, 0.24), (0.349, 0.44), (0.55, 0.64)]  # 0.09 s open
    out = periodic_windows(rec, T, 1.0)
    assert out[0][0] < 0 < out[0][1]  # the one open at the start
    starts = np.array([a for a, _ in out])
    np.testing.assert_allclose(np.diff(starts), T)
    np.testing.assert_allclose([b - a for a, b in out], 0.09)
    assert out[-1][0] < 1.0 <= out[-1][1]
    assert periodic_windows([(-np.inf, np.inf)], T, 1.0) == [(-np.inf, np.inf)]
    assert periodic_windows([], T, 1.0) == []


def test_settling_cycles_leave_a_ten_thousandth_of_the_transient():
    # exp(-rate W T) <= 1e-4: ln(1e4) / 280 = 33 ms, one period at 3 Hz, 2 at 50 Hz
    assert settling_cycles(280.0, 3.0) == 1
    assert settling_cycles(280.0, 50.0) == math.ceil(math.log(1e4) * 50 / 280)
    assert settling_cycles(140.0, 50.0) == 4
    with pytest.raises(ValueError):
        settling_cycles(0.0, 3.0)


def test_the_bundled_recordings_from_rest_are_found_to_be_from_rest():
    """Every lab recording starts from rest (its truth file says so): "auto" sees the
    start-up in its first two cycles."""
    from pzh.metrics import noise_level

    for path in sorted((ROOT / "measurements" / "lab").glob("*.toml")):
        e = load_experiment(path)
        d = decide(e.t - e.t[0], e.xc_um, e.freq, noise_level(e.xc_um))
        assert not d.steady, (path.name, d.reason)
        assert "from rest" in d.reason


def _steady_recording(tmp_path, pattern, freq, cycles, settle):
    paths = synthesize(tmp_path, "steady", pattern=pattern, freq=freq, cycles=cycles,
                       amplitude=6.0e-3, transition_time=0.03,
                       settings=SynthSettings(rate=1e4, seed=3, current_noise=0.45,
                                              displacement_noise_abs=3e-7,
                                              settle_cycles=settle))
    exp = load_experiment(paths["toml"])
    spec = resolve_drive(ExperimentSpec(paths["toml"], points_per_cycle=60), exp,
                         str(paths["toml"]))
    return paths, exp, prepare(exp, spec)


def _one_period_against_transient(pe, pattern, settle, solver):
    """The steady evaluation at the values the recording was made with (the rig's, t_tr =
    30 ms: its start position is where they took the piston), and a full transient from
    rest over the settling and recorded cycles at the same drive, on the same samples."""
    from pzh.model import parameter_defaults

    kind, _ = model_key(pe)
    model = build_model(load_rig(), ModelOptions(pumping=kind == "pumping"))
    names = [*LAB, drive_gain_name(pe.spec.path)]
    values = {**{n: v for n, v in parameter_defaults(load_rig()).items() if n in LAB},
              "valves.transition_time": 0.03, names[-1]: 1.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        y, J = experiment_function(model, pe, names, values, SolverOptions())(
            np.array([values[n] for n in names]))
    T = 1.0 / pe.exp.freq
    t_full = np.concatenate([np.arange(0.0, settle * T, T / 400), settle * T + pe.t])
    knots = pe.amplifier.knots(t_full)
    drive = Drive(t=knots, w=pe.amplifier.charge(knots), kind="charge", freq=pe.exp.freq)
    # the recorded commands, as the steady run takes them (each window's phase and length
    # averaged over the cycles; read at the samples they are half a sample longer than
    # the pattern's, worth 0.09 % of the advance at 3 Hz), repeated over the whole run
    from pzh.steady import periodic_windows
    from pzh.valves import recorded_schedule, valve_times

    t0 = float(pe.exp.t[0])
    sched = recorded_schedule(valve_times(model.rig, 0.03), {
        v: periodic_windows([(a - t0, b - t0) for a, b in w], T, float(knots[-1]))
        for v, w in pe.exp.valve_windows.items()}, 0.0, pe.exp.fixed_openings) \
        if pe.exp.valve_windows and kind == "pumping" else \
        make_schedule(pattern, model.rig, pe.exp.freq, float(knots[-1]), 0.03)
    res = simulate(model, drive, valves=sched, solver=solver,
                   params={k: v for k, v in values.items() if k in model.p_names})
    y_full = np.interp(settle * T + pe.t, res.t, res.xc_um)
    err = (y - y.mean()) - (y_full - y_full.mean())
    return err, J


def test_a_steady_one_sided_recording_is_one_period_of_its_transient(tmp_path):
    pattern, settle = "one-sided-B", 6
    _, exp, pe = _steady_recording(tmp_path, pattern, 50.0, 10, settle)
    assert pe.steady is not None, exp.report
    assert any("steady state" in line for line in exp.report)
    assert pe.steady.sim_times()[-1] == pytest.approx((pe.steady.settle + 1) / 50.0)
    err, J = _one_period_against_transient(pe, pattern, settle, SolverOptions())
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * pe.sigma  # measured 0.003 um, noise 0.28
    assert np.all(np.isfinite(J)) and np.any(J != 0)


def test_a_steady_pumping_recording_is_one_period_of_its_transient(tmp_path):
    """offset25-BA at 3 Hz, four cycles of settling before six recorded: the one period
    placed at the middle cycle, advanced cycle by cycle, against a tight transient on the
    same commands. Its error grows from the middle, the piston's position moving the
    chamber volumes (measured: the cycle's mean shape moves 0.046 um per cycle of travel,
    74 um; rms 0.12 um, 0.33 um at the ends; noise 0.32 um)."""
    pattern, settle = "offset25-BA", 4
    _, exp, pe = _steady_recording(tmp_path, pattern, 3.0, 6, settle)
    assert pe.steady is not None, exp.report
    assert exp.start_position > 0  # the settling cycles moved the piston
    err, _ = _one_period_against_transient(   # a reference ten times tighter than the period
        pe, pattern, settle, SolverOptions(method="idas", rtol=1e-9, atol=1e-7, max_order=5))
    assert np.sqrt(np.mean(err ** 2)) < 0.5 * pe.sigma
    assert np.max(np.abs(err)) < 1.5 * pe.sigma
    c = pe.steady.cycle
    means = np.array([err[c == k].mean() for k in range(6)])
    assert abs(means[2] + means[3]) < 0.02  # zero at the middle, where the period sits


def test_steady_needs_a_periodic_drive(tmp_path):
    paths, exp, _ = _steady_recording(tmp_path, "one-sided-B", 50.0, 6, 4)
    spec = ExperimentSpec(paths["toml"], points_per_cycle=40, drive="recorded", steady=True)
    with pytest.raises(SpecError, match="steady = true needs a periodic drive"):
        prepare(load_experiment(paths["toml"]), spec)
    auto = ExperimentSpec(paths["toml"], points_per_cycle=40, drive="recorded")
    pe = prepare(load_experiment(paths["toml"]), auto)
    assert pe.steady is None
    assert any("not periodic" in line for line in pe.exp.report)


@pytest.mark.parametrize("line, words", [
    ('steady = "yes"', "experiment.steady = 'yes'; use true"),
    ("steady = 1", "experiment.steady = 1; use true.*every-cycle"),
    ('steady = "true"', "experiment.steady = 'true'; use true"),
    ('start_position = "40 mm"', "end stops"),
    ('start_position = "3 s"', "start_position"),
])
def test_steady_keys_are_checked(tmp_path, line, words):
    paths, _, _ = _steady_recording(tmp_path, "one-sided-B", 50.0, 4, 1)
    text = paths["toml"].read_text()
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("start_position"))
    paths["toml"].write_text(text.replace('frequency = "50 Hz"',
                                          f'frequency = "50 Hz"\n{line}'))
    with pytest.raises(InputError, match=words):
        load_experiment(paths["toml"])


def test_a_long_run_starts_whatever_its_length():
    """IDAS's initial-condition iteration is scaled by the first output time, not the end
    of the run: 11 s of offset25 pumping at 3 Hz (34 cycles) integrates (without, IDAS
    stopped at its start with IDA_LINESEARCH_FAIL)."""
    from pzh.drives import triangular_charge

    model = build_model(load_rig(), ModelOptions(pumping=True))
    drive = triangular_charge(3.0, 6.0e-3, cycles=34, points_per_cycle=200)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(model, drive, valves="offset25-BA", transition_time=0.03)
    assert res.t[-1] == pytest.approx(34 / 3.0)
    assert np.all(np.isfinite(res.xc_um)) and res.xc_um[-1] > 1000.0  # it pumped


def test_inspect_simulates_a_steady_recording_as_the_fit_does(tmp_path):
    """``pzh inspect --simulate`` (``predict_test``) on a steady one-sided recording: one
    period, every cycle, within the noise at the truth; simulated from rest instead, its
    first cycle's start-up shows."""
    from pzh.identify.experiments import predict_test

    paths, exp, _ = _steady_recording(tmp_path, "one-sided-B", 50.0, 8, 6)
    truth = None  # the recording was made at the rig's own values
    steady = predict_test(load_experiment(paths["toml"]), load_rig(), truth)
    assert steady.prepared.steady is not None
    assert steady.row.rms_um < 1.2 * steady.row.noise_um
    text = paths["toml"].read_text().replace('frequency = "50 Hz"',
                                             'frequency = "50 Hz"\nsteady = false')
    paths["toml"].write_text(text)
    rest = predict_test(load_experiment(paths["toml"]), load_rig(), truth)
    assert rest.prepared.steady is None
    assert rest.row.rms_um > steady.row.rms_um
