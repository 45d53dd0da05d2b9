"""Identification: exact Jacobian against central differences, and spec validation."""

import os
from pathlib import Path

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


def test_modal_jacobian_of_a_one_sided_test_matches_the_variational_equations(tmp_path):
    """A fixed-valve test's Jacobian (modal integrator, central differences on one step plan)
    against IDAS's variational equations at tight tolerances, drive gain included."""
    from pzh.identify import ExperimentSpec, drive_gain_name

    p = synthesize(tmp_path, "o", pattern="one-sided-B", freq=10.0, cycles=2,
                   params={"air.pipe_B": 0.005}, settings=SynthSettings(rate=4e3, seed=3))
    m = build_model(load_rig())
    pe = prepare(load_experiment(p["toml"]), ExperimentSpec(p["toml"], points_per_cycle=40))
    gain = drive_gain_name(p["toml"])
    names = ["air.pipe_B", "fluid.viscosity", gain, "valves.transition_time"]
    vals = {"air.pipe_B": 0.005, "fluid.viscosity": 0.19, gain: 1.02,
            "valves.transition_time": 0.05}
    theta = np.array([vals[n] for n in names])
    y, J = experiment_function(m, pe, names, vals, SolverOptions())(theta)
    tight = SolverOptions(method="idas", rtol=1e-8, atol=1e-8, max_order=5)
    y_ref, J_ref = experiment_function(m, pe, names, vals, tight)(theta)
    assert np.abs(y - y_ref).max() < 1e-3  # um; the trace itself, modal at atol 1e-3
    for j, n in enumerate(names[:3]):
        scale = np.abs(J_ref[:, j]).max()
        assert scale > 0
        assert np.abs(J[:, j] - J_ref[:, j]).max() < 1e-3 * scale, n
    assert not J[:, 3].any() and not J_ref[:, 3].any()  # the valves do not move


def _trace(model, pe, values: dict, solver: SolverOptions) -> np.ndarray:
    """x_c [um] at an experiment's fit samples by a plain simulation (no directions beside
    it): the drive and valve schedule at ``values``, as the fit makes them."""
    from pzh.identify.experiments import _drive, _schedule
    from pzh.simulate import simulate
    from pzh.valves import TIMING_PARAMS

    res = simulate(model, _drive(model, pe, values),
                   valves=_schedule(model, pe, {k: v for k, v in values.items()
                                                if k in TIMING_PARAMS}),
                   params={k: v for k, v in values.items() if k in model.p_names},
                   solver=solver)
    rows = np.searchsorted(res.t, pe.t - 1e-12)
    return res.xc_um[rows]


def test_drive_parameters_jacobian_matches_central_differences(tmp_path):
    """The directions of a drive's gain, delay and amplifier lag (a lagged square current,
    0.2 ms, fitted from its current) in both paths, the modal integrator's central
    differences on one step plan (one-sided test) and IDAS's variational equations
    (pumping test), against central differences of tight IDAS runs whose drive grid moves
    with the parameters: each column within 3 % in norm, and every sample further than two
    time constants from a drive corner within 2 % of the column's scale. (The kink of the
    delay's direction at a corner falls inside one IDAS step: the pumping test's delay
    column is 12 % off at the one sample on a corner and 1.3 % at the next, 0.3 % elsewhere;
    the one-sided test's columns are within 0.5 %.)"""
    from pzh.identify import ExperimentSpec
    from pzh.identify.spec import LAG_NAME, drive_delay_name, drive_gain_name, resolve_drive

    tight = SolverOptions(method="idas", rtol=1e-9, atol=1e-9, max_order=5)
    for pat, f, cycles, pumping in (("one-sided-B", 20.0, 2, False),
                                    ("offset25-BA", 4.0, 1, True)):
        p = synthesize(tmp_path, pat[:3], pattern=pat, freq=f, cycles=cycles,
                       transition_time=0.05,
                       settings=SynthSettings(rate=4e3, seed=3, current_noise=0.05,
                                              amplifier_time_constant=0.2e-3))
        ex = load_experiment(p["toml"])
        es = resolve_drive(ExperimentSpec(p["toml"], points_per_cycle=40), ex, "x")
        from dataclasses import replace

        es = replace(es, drive_estimate=replace(es.drive_estimate,  # as a fit pools it
                                                time_constant_source="pooled"))
        pe = prepare(ex, es)
        assert pe.amplifier is not None
        m = build_model(load_rig(), ModelOptions(pumping=pumping))
        gain, delay = drive_gain_name(p["toml"]), drive_delay_name(p["toml"])
        names = ["air.pipe_B", gain, delay, LAG_NAME]
        vals = {"air.pipe_B": 0.005, gain: 1.02, delay: 1e-5, LAG_NAME: 0.18e-3}
        theta = np.array([vals[n] for n in names])
        _, J = experiment_function(m, pe, names, vals, SolverOptions())(theta)
        t_out = pe.t[pe.sel]
        half = 0.5 / pe.exp.freq
        corners = pe.amplifier.delay + vals[delay] + half * np.arange(-2, 2 * cycles + 3)
        away = np.abs(t_out[:, None] - corners[None, :]).min(axis=1) > 2 * vals[LAG_NAME]
        steps = {"air.pipe_B": 1e-6, gain: 1e-5, delay: 1e-6, LAG_NAME: 1e-6}
        for j, n in enumerate(names):
            vp, vm = dict(vals), dict(vals)
            vp[n] += steps[n]
            vm[n] -= steps[n]
            yp, ym = _trace(m, pe, vp, tight), _trace(m, pe, vm, tight)
            fd = (yp - ym) / (2 * steps[n])
            scale = np.abs(fd).max()
            assert scale > 0
            assert np.linalg.norm(J[:, j] - fd) < 3e-2 * np.linalg.norm(fd), (pat, n)
            assert np.abs(J[:, j] - fd)[away].max() < 2e-2 * scale, (pat, n)


def test_the_default_fit_raises_no_shape_warning_at_its_estimate():
    """pzh fit's default spec evaluated once at the recorded estimate: no experiment's
    residual is correlated beyond what white noise passes over the five tests, and no drive
    leaves a periodic residual in its current."""
    import json
    from dataclasses import replace

    from pzh.cli import DEFAULT_SPEC
    from pzh.identify import fit

    spec = load_spec(DEFAULT_SPEC)
    rec = json.loads((DEFAULT_SPEC.parent / "results" / "lab" / "result.json").read_text())
    est = {k: v["estimate"] for k, v in rec["parameters"].items()}
    spec.free = [replace(p, guess=est[p.name]) if p.name in est else p for p in spec.free]
    spec.max_nfev, spec.validation = 1, []
    r = fit(spec, progress=False, jobs=2)
    assert max(e.rms_over_noise for e in r.experiments) < 1.5
    shape = [w for w in r.warnings if "correlated" in w or "periodic residual" in w]
    assert not shape, shape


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
    other = tmp_path / "other.toml"  # (its header names its rig too)
    (tmp_path / "other.csv").write_text((pump_exp.parent / "p.csv").read_text().replace(
        "# rig: nasser2000-double-ended", "# rig: nasser2000-single-ended"))
    other.write_text(pump_exp.read_text().replace('rig = "nasser2000-double-ended"',
                                                  'rig = "nasser2000-single-ended"')
                     .replace('csv = "p.csv"', 'csv = "other.csv"'))
    with pytest.raises(SpecError, match="one fit is one rig"):
        load_spec(spec('"air.pipe_A" = { guess = 0.01, min = 0.001, max = 0.1 }', exp=other))


def test_default_spec_loads():
    """pzh fit's default: the lab-like set, every drive from its noisy current with the
    level's standard error as its gain's prior (450 mA rms: 1 % at 50 Hz over 20 cycles,
    6-9 % for the pumping tests' 6 cycles at 3-5 Hz)."""

    from pzh.cli import DEFAULT_SPEC

    assert DEFAULT_SPEC.name == "lab.toml"
    spec = load_spec(DEFAULT_SPEC)
    physical = [p for p in spec.free if not p.name.startswith("drive.")]
    kinds = [e.path.stem.split("-")[0] for e in spec.experiments]
    assert kinds.count("osc") >= 3 and len(kinds) - kinds.count("osc") >= 2
    assert len(physical) == 5 and len(spec.validation) == 1
    assert {p.transform for p in physical} == {"log"}
    assert {e.drive for e in spec.experiments} == {"current-fit"}
    sd = {p.name: spec.priors[p.name][1] for p in spec.free if p.name.startswith("drive.gain[")}
    assert len(sd) == 5 and all(0.005 < v < 0.12 for v in sd.values()), sd
    assert max(sd.values()) > 0.05  # a pumping test's level is genuinely uncertain
    # the pumping tests take their phase from the valve commands (no delay to fit), the
    # one-sided tests from the current (a delay each, its error the prior); one lag
    phase = {e.path.stem: e.drive_estimate.phase_source for e in spec.experiments}
    assert phase == {"osc-B-10Hz": "current", "osc-B-50Hz": "current",
                     "osc-A-50Hz": "current", "offset25-BA-3Hz": "valves",
                     "onset50-BA-5Hz": "valves"}, phase
    delays = [p.name for p in spec.free if p.name.startswith("drive.delay[")]
    assert sorted(delays) == [f"drive.delay[{n}]" for n in ("osc-A-50Hz", "osc-B-10Hz",
                                                             "osc-B-50Hz")]
    assert [p.name for p in spec.free].count("drive.lag") == 1


def test_clean_spec_loads():
    from pathlib import Path

    spec = load_spec(Path(__file__).resolve().parents[1] / "identification" / "caseII.toml")
    physical = [p for p in spec.free if not p.name.startswith("drive.")]
    assert len(spec.experiments) == 4 and len(physical) == 6
    # the drive from each recorded current: one gain per experiment, its prior the level's
    # standard error (10 mA rms of noise: 0.05-0.6 %); one amplifier lag for the fit
    assert {e.drive for e in spec.experiments} == {"current-fit"}
    gains = [p for p in spec.free if p.name.startswith("drive.gain[")]
    assert len(gains) == 4 and all(0.0003 < spec.priors[p.name][1] < 0.01 for p in gains)
    assert "drive.lag" in spec.priors


TRUTH_AIR = {"air.pump": 0.009, "air.valves": 0.009, "air.connectors": 0.009,
             "air.pipe_B": 0.009, "air.cylinder": 0.009, "air.pipe_A": 0.0225}
RECOVERY_SPEC = """
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "p3.toml"
points_per_cycle = 60
[[experiments]]
file = "p5.toml"
points_per_cycle = 60
[[experiments]]
file = "o30.toml"
points_per_cycle = 40
[parameters]                 # every guess a factor of 3 off the truth
"air.pipe_A" = { guess = 0.0075, min = 1e-6, max = 0.2 }
"air.pipe_B" = { guess = 0.027, min = 1e-6, max = 0.2 }
"air.cylinder" = { guess = 0.003, min = 1e-6, max = 0.2 }
"valves.transition_time" = { guess = 0.0167, min = 0.002, max = 0.09 }
"loss.valves" = { guess = 3.0, min = 0.05, max = 20.0 }
"loss.pipe_B" = { guess = 0.333, min = 0.05, max = 20.0 }
[fixed]
"air.pump" = 0.009
"air.valves" = 0.009
"air.connectors" = 0.009
[solver]
max_nfev = 30
"""


def test_synthetic_recovery_from_a_factor_3_start(tmp_path):
    """Air over three groups, the transition time and two loss multipliers from offset25 at
    3 Hz, onset50 at 5 Hz and a one-sided test at 30 Hz, 1 % displacement noise (the current
    recorded without noise: the drive's own error is studied in docs/identification.md).
    Every truth lies in its 95 % interval; the well-determined ones (interval within +-5 %)
    are within 5 % of the truth, and the transition time is one of them."""
    from pzh.identify import fit

    for name, pat, f, cyc, rate in [("p3", "offset25", 3.0, 3, 5e3), ("p5", "onset50", 5.0, 3, 5e3),
                                    ("o30", "one-sided-B", 30.0, 6, 6e3)]:
        synthesize(tmp_path, name, pattern=pat, freq=f, cycles=cyc, transition_time=0.05,
                   params=TRUTH_AIR, settings=SynthSettings(rate=rate, current_noise=0.0,
                                                            seed=11))
    (tmp_path / "spec.toml").write_text(RECOVERY_SPEC)
    r = fit(load_spec(tmp_path / "spec.toml"), progress=False, jobs=2)
    truth = {**TRUTH_AIR, "valves.transition_time": 0.05, "loss.valves": 1.0,
             "loss.pipe_B": 1.0}
    truth.update({n: 1.0 for n in r.names if n.startswith("drive.gain[")})  # exact drives
    assert r.status == "converged"
    sharp = []
    for n in r.names:
        if n.startswith("drive.delay[") or n == "drive.lag":
            continue  # the drives are exact; their shift and lag are nuisances at 0
        lo, hi = r.interval95[n]
        assert lo <= truth[n] <= hi, (n, r.estimate[n], lo, hi)
        if 1.96 * r.std_error[n] <= 0.05 * r.estimate[n]:
            sharp.append(n)
            assert abs(r.estimate[n] / truth[n] - 1) < 0.05, n
    assert "valves.transition_time" in sharp


def test_parameters_the_data_cannot_separate_are_named(tmp_path):
    """Every resistance is proportional to viscosity times its group's loss multiplier, so
    one test cannot tell the viscosity from a common scale of all multipliers: the report
    must say so rather than print confident numbers."""
    from pzh.identify import fit

    synthesize(tmp_path, "o30", pattern="one-sided-B", freq=30.0, cycles=4,
               settings=SynthSettings(rate=6e3, current_noise=0.0, seed=3))
    groups = ["pump", "valves", "connectors", "pipe_B", "cylinder", "pipe_A"]
    lines = "\n".join(f'"loss.{g}" = {{ guess = 1.5, min = 0.05, max = 20.0 }}'
                      for g in groups)
    (tmp_path / "spec.toml").write_text(f"""
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "o30.toml"
points_per_cycle = 30
[parameters]
"fluid.viscosity" = {{ guess = 0.2, min = 0.01, max = 2.0 }}
{lines}
[solver]
max_nfev = 4
""")
    spec = load_spec(tmp_path / "spec.toml")
    r = fit(spec, progress=False, jobs=1)
    assert r.singular_values[-1] < 1e-4
    assert any("cannot separate" in w for w in r.warnings)
    assert any(w.startswith("fluid.viscosity is poorly determined") for w in r.warnings)
    assert r.interval95["fluid.viscosity"][1] / r.interval95["fluid.viscosity"][0] > 100
    # no interval leaves its parameter's bounds, and the table says which to distrust
    for fp in spec.free:
        lo, hi = r.interval95[fp.name]
        assert fp.lower <= lo <= hi <= fp.upper, (fp.name, lo, hi)
    assert r.interval_method["fluid.viscosity"] != "gauss-newton"
    assert "poorly determined" in r.summary() or "at a bound" in r.summary()


def test_a_parameter_no_test_depends_on_is_not_determined(tmp_path):
    """The transition time freed on a one-sided test (its valves never move): its Jacobian
    column is zero, so it is named as not determined, with its bounds as its interval and
    an infinite standard error, not the zero the pseudo-inverse gives."""
    import math

    from pzh.identify import fit

    synthesize(tmp_path, "o30", pattern="one-sided-B", freq=30.0, cycles=3,
               settings=SynthSettings(rate=6e3, seed=5))
    (tmp_path / "spec.toml").write_text("""
[[experiments]]
file = "o30.toml"
points_per_cycle = 30
[parameters]
"valves.transition_time" = { guess = "40 ms", min = "5 ms", max = "90 ms" }
"fluid.viscosity" = { guess = 0.2, min = 0.01, max = 2.0 }
[solver]
max_nfev = 2
""")
    r = fit(load_spec(tmp_path / "spec.toml"), progress=False, jobs=1)
    n = "valves.transition_time"
    assert r.interval_method[n] == "not determined: no test depends on it"
    assert r.interval95[n] == (0.005, 0.09) and math.isinf(r.std_error[n])
    assert any(w.startswith(f"{n}: no fitted test depends on it") for w in r.warnings)
    assert r.interval_method["fluid.viscosity"] == "gauss-newton"
    assert np.all(np.isfinite(r.singular_values))


def test_an_estimate_at_a_bound_is_named_so():
    """The thesis-tables fit stopped with the pump's air at its lower bound (1e-5, by
    3.6e-6 in log) and the output mass at its upper one (1 kg, by 1.6e-5): both are at a
    bound; the viscosity, 29 % above its lower bound, is not."""
    import math

    from pzh.identify.fit import at_bound
    from pzh.identify.spec import FreeParameter

    def near(value: float, lo: float, hi: float) -> bool:
        return at_bound(FreeParameter("p", value, lo, hi, "log"), math.log(value))

    assert near(1.0000358506930085e-05, 1e-5, 0.03)
    assert near(0.9999843225694982, 0.065, 1.0)
    assert not near(0.012859761636020216, 0.01, 0.035)
    assert not near(0.0101, 0.01, 0.035)  # 1 % above in a range of 3.5x


def test_profile_likelihood_agrees_with_gauss_newton_where_the_problem_is_linear(tmp_path):
    """Two air fractions from one 10 Hz one-sided test. Pipe B's is nearly linear: its
    profile interval matches the Gauss-Newton one and the cost rises about quadratically
    (0.64 of the 95 % threshold at 0.8 of the Gauss-Newton half-width, past it at 1.6).
    The cylinder's is not: its cost rises faster towards less air (measured 1.1 and 0.2 of
    the threshold at -0.8 and +0.8), so only the profile's own properties are asserted for
    it: it holds the estimate, never falls below the optimum and passes the threshold."""
    from pzh.identify import fit

    synthesize(tmp_path, "o10", pattern="one-sided-B", freq=10.0, cycles=4,
               params={"air.pipe_B": 0.009, "air.cylinder": 0.009},
               settings=SynthSettings(rate=4e3, current_noise=0.0, seed=3))
    (tmp_path / "spec.toml").write_text("""
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "o10.toml"
points_per_cycle = 40
[parameters]
"air.pipe_B" = { guess = 0.003, min = 1e-6, max = 0.2 }
"air.cylinder" = { guess = 0.027, min = 1e-6, max = 0.2 }
[solver]
max_nfev = 15
profile = 2
""")
    r = fit(load_spec(tmp_path / "spec.toml"), progress=False, jobs=1)
    assert {pr.name for pr in r.profile} == {"air.pipe_B", "air.cylinder"}
    for pr in r.profile:
        n = pr.name
        (a, b), (c, d) = pr.interval95, pr.gauss_newton95
        assert a < r.estimate[n] < b
        dc = np.array(pr.delta_cost)
        assert dc.min() > -1e-3 * pr.threshold
        inner, outer = dc[[1, 3]] / pr.threshold, dc[[0, 4]] / pr.threshold
        assert np.all(outer > 1.0), outer
        if n == "air.pipe_B":
            width = d - c
            assert abs(a - c) < 0.15 * width and abs(b - d) < 0.15 * width, n
            assert np.all((0.3 < inner) & (inner < 1.3)), inner


def test_random_walk_of_the_integrated_current_does_not_reach_the_model(tmp_path):
    """Thesis fig. 5.3-5.5: 400 mA rms of shunt noise at 10 kHz on a 10 Hz test. By default
    the drive is the square wave fitted to the current: within its stated level error of the
    true charge, where the integrated current (offset and drift removed) wanders by
    several percent of the stroke."""
    from pzh.conditioning import triangle

    p = synthesize(tmp_path, "noisy", pattern="one-sided-B", freq=10.0, cycles=6,
                   settings=SynthSettings(rate=10e3, seed=4, current_noise=0.4))
    f = tmp_path / "s.toml"
    f.write_text(SPEC.format(exp=p["toml"].name,
                             params='"air.cylinder" = { guess = 0.01, min = 1e-5, max = 0.2 }'))
    spec = load_spec(f)
    e = spec.experiments[0]
    assert e.drive == "current-fit" and e.drive_gain_sd == e.drive_estimate.relative_se
    assert "drive.gain[noisy]" in spec.priors
    ex = load_experiment(p["toml"])
    pe = prepare(ex, e)
    truth = 6.5e-3 * triangle(10.0 * pe.t)
    integrated = ex.charge[::max(1, int(round(ex.rate / (10.0 * 100))))][:pe.t.size]
    walk = np.abs(integrated - truth).max() / 6.5e-3
    used = np.abs(pe.w - truth).max() / 6.5e-3
    assert walk > 0.02
    assert used < 3 * e.drive_estimate.relative_se + 0.005
    assert used < walk / 3


@pytest.mark.parametrize("mass, warned", [(None, None), (0.3, "shape"), (0.65, "size")])
def test_a_fit_says_when_the_model_does_not_explain_the_data(tmp_path, mass, warned):
    """A one-sided test fitted with a wrong output-piston mass (10x) leaves a residual 1.8x
    the noise, correlated from sample to sample: the fit warns and names the experiment;
    with 4.6x the residual stays below 1.5x the noise (1.37) but its lag-1
    autocorrelation (0.29) is above what white noise passes (0.150 on 241 samples): the
    shape warning names it; with the true mass the residual is at the noise (1.1x) and
    there is no warning."""
    from pzh.identify import fit

    p = synthesize(tmp_path, "osc50", pattern="one-sided-B", freq=50.0, cycles=6,
                   params={"air.cylinder": 0.005}, settings=SynthSettings(rate=10e3, seed=3))
    f = tmp_path / "s.toml"
    fixed = f'[fixed]\n"mechanics.output_piston_mass" = {mass}\n' if mass else ""
    f.write_text(SPEC.format(exp=p["toml"].name, params='"air.cylinder" = { guess = 0.01, '
                             'min = 1e-5, max = 0.2 }').replace(
                                 "[parameters]", "points_per_cycle = 40\n[parameters]")
                 + fixed)
    r = fit(load_spec(f), progress=False)
    lof = [w for w in r.warnings if "do not explain" in w]
    ratio = r.experiments[0].rms_over_noise
    shape = [w for w in r.warnings if "correlated from sample to sample" in w]
    if warned == "size":
        assert ratio > 1.5 and len(lof) == 1 and "osc50" in lof[0]
    elif warned == "shape":
        assert 1.2 < ratio < 1.5 and not lof
        assert len(shape) == 1 and shape[0].startswith("osc50:"), r.warnings
    else:
        assert ratio < 1.3 and not lof and not shape


def test_validation_experiments_are_predicted_not_fitted(tmp_path):
    """A [[validation]] test is simulated with the fitted parameters and reported with the
    fit's metrics; its drive gain (from its noisy current) is fitted to it alone. Valve A's
    one-sided test, held out of a fit of valve B's, is predicted at its noise level."""
    from pzh.identify import fit, write_report, write_result

    for name, pat, seed in (("oB", "one-sided-B", 5), ("oA", "one-sided-A", 6)):
        synthesize(tmp_path, name, pattern=pat, freq=50.0, cycles=6,
                   params={"air.cylinder": 0.005},
                   settings=SynthSettings(rate=10e3, seed=seed, current_noise=0.2))
    f = tmp_path / "s.toml"
    f.write_text(SPEC.format(exp="oB.toml", params='"air.cylinder" = { guess = 0.01, '
                             'min = 1e-5, max = 0.2 }').replace(
                                 "[parameters]", "points_per_cycle = 40\n[[validation]]\n"
                                 "file = \"oA.toml\"\npoints_per_cycle = 40\n[parameters]"))
    spec = load_spec(f)
    assert [p.name for p in spec.free] == ["air.cylinder", "drive.lag", "drive.gain[oB]",
                                           "drive.delay[oB]"]  # not oA's
    r = fit(spec, progress=False)
    (v,) = r.validation
    assert v.name == "oA" and v.kind == "oscillation"
    assert v.rms_over_noise < 1.5 and not any("validation" in w for w in r.warnings)
    # the gain takes up the drive's error and what the fitted air does to this test's stroke
    assert abs(v.drive_gain - 1) < 0.05 and v.drive_gain_se > 0
    assert abs(v.table_5_1_5_2.fund_pct) < 1.0  # the fundamental within 1 %
    out = tmp_path / "out"
    assert "## Validation" in write_report(write_result(r, out)).read_text()


def test_a_stated_amplifier_setting_joins_the_current_estimate(tmp_path):
    """offset25 at 3 Hz, 3 cycles, 400 mA rms: the current alone gives the level to about
    11 %; with the setting stated to 2 % (``[drive]``) the drive is their inverse-variance
    combination, its error below both, and the gain's prior that error."""
    import math

    p = synthesize(tmp_path, "p3", pattern="offset25", freq=3.0, cycles=3,
                   transition_time=0.05,
                   settings=SynthSettings(rate=10e3, seed=8, current_noise=0.4,
                                          commanded_tolerance=0.02))
    ex = load_experiment(p["toml"])
    assert ex.commanded.charge_pp == pytest.approx(6.5e-3) and ex.commanded.tolerance == 0.02
    f = tmp_path / "s.toml"
    f.write_text(SPEC.format(exp="p3.toml", params='"air.cylinder" = { guess = 0.01, '
                             'min = 1e-5, max = 0.2 }'))
    e = load_spec(f).experiments[0]
    assert e.drive == "commanded"
    from pzh.amplifier import estimate_square_drive

    alone = estimate_square_drive(ex.t - ex.t[0], ex.raw["current"], 3.0)
    assert alone.relative_se > 0.06
    expect = 1 / math.sqrt(1 / (0.02 * 6.5e-3) ** 2 + 1 / alone.charge_pp_se**2)
    # (the level re-fitted at the time constant the fit holds: within a few percent)
    assert e.drive_estimate.charge_pp_se == pytest.approx(expect, rel=0.03)
    assert e.drive_gain_sd == pytest.approx(e.drive_estimate.charge_pp_se
                                            / e.drive_estimate.charge_pp)
    assert abs(e.drive_estimate.charge_pp / 6.5e-3 - 1) < 3 * e.drive_gain_sd
    assert e.drive_estimate.phase_source == "valves"  # a pumping test that records them


def test_the_drive_phase_from_the_valve_commands(tmp_path):
    """offset25 at 3 Hz, 3 cycles, 400 mA rms, no stated amplitude: by default the drive's
    delay comes from the valve command edges and the pattern (true delay 0: the synthetic
    drive starts its triangle at the first sample), far more precisely than the current
    gives it, and no delay is fitted; ``phase = "current"`` takes the current's, with a
    delay to fit; commands that contradict the pattern's timing (shifted by a quarter
    period) leave the current's phase and say why; ``phase = "valves"`` on a one-sided
    test is refused in one line."""
    p = synthesize(tmp_path, "p3", pattern="offset25", freq=3.0, cycles=3,
                   transition_time=0.05,
                   settings=SynthSettings(rate=10e3, seed=8, current_noise=0.4))
    f = tmp_path / "s.toml"
    f.write_text(SPEC.format(exp="p3.toml", params='"air.cylinder" = { guess = 0.01, '
                             'min = 1e-5, max = 0.2 }'))
    spec = load_spec(f)
    e = spec.experiments[0]
    from pzh.amplifier import estimate_square_drive

    ex = load_experiment(p["toml"])
    alone = estimate_square_drive(ex.t - ex.t[0], ex.raw["current"], 3.0)
    est = e.drive_estimate
    assert est.phase_source == "valves" and e.drive_delay_sd == 0
    assert abs(est.delay) < 4 * est.delay_se and abs(est.delay) < 1e-4  # s
    assert est.delay_se < 0.1 * alone.delay_se
    assert not [q for q in spec.free if q.name.startswith("drive.delay[")]
    text = p["toml"].read_text()
    p["toml"].write_text(text + '\n[drive]\nphase = "current"\n')
    spec = load_spec(f)
    e = spec.experiments[0]
    assert e.drive_estimate.phase_source == "current" and e.drive_delay_sd > 0
    assert spec.priors["drive.delay[p3]"] == (0.0, e.drive_delay_sd)
    # the commands a quarter period late against the declared pattern
    import pandas as pd

    csv = p["csv"]
    lines = csv.read_text().splitlines()
    head = [x for x in lines if x.startswith("#")]
    df = pd.read_csv(csv, comment="#")
    shift = int(round(ex.rate / 3.0 / 4))
    for c in ("valve_A_V", "valve_B_V"):
        df[c] = np.roll(df[c].to_numpy(), shift)
    csv.write_text("\n".join(head) + "\n" + df.to_csv(index=False))
    p["toml"].write_text(text)
    e = load_spec(f).experiments[0]
    assert e.drive_estimate.phase_source == "current"
    assert any("do not follow the pattern" in n for n in e.drive_estimate.notes)
    o = synthesize(tmp_path, "o", pattern="one-sided-B", freq=50.0, cycles=2,
                   settings=SynthSettings(rate=5e3, seed=1, commanded_tolerance=0.02))
    o["toml"].write_text(o["toml"].read_text() + 'phase = "valves"\n')
    f.write_text(SPEC.format(exp="o.toml", params='"air.cylinder" = { guess = 0.01, '
                             'min = 1e-5, max = 0.2 }'))
    with pytest.raises(SpecError, match='drive.phase = "valves" in o.toml needs the valve'):
        load_spec(f)


def test_bad_drive_tables_are_refused(tmp_path):
    """Each malformed [drive] table is refused in one line naming the key (a 50 Hz test:
    a time constant beyond T/10 = 2 ms is no square-current source)."""
    from pzh.io import ExperimentError

    p = synthesize(tmp_path, "o", pattern="one-sided-B", freq=50.0, cycles=2,
                   settings=SynthSettings(rate=5e3, seed=1))
    base = p["toml"].read_text()
    for table, match in (('[drive]\ncharge = "6.5 mC"\nslew = 3\n', "unknown key"),
                         ('[drive]\ntolerance = "2 %"\n', "accuracy of a stated charge"),
                         ('[drive]\ncharge = "6.5 mC"\nlevel = "0.6 A"\n', "both charge"),
                         ('[drive]\ntime_constant = "-1 ms"\n', "time_constant must be"),
                         ('[drive]\nbandwidth = "0 Hz"\n', "bandwidth must be"),
                         ('[drive]\nmains = "400 Hz"\n', "drive.mains"),
                         ('[drive]\nmains = false\n', "drive.mains: Input should be"),
                         ('[drive]\nmains = ["50 Hz"]\n', "drive.mains"),
                         ('[drive]\ntime_constant = "3 V"\n', "drive.time_constant"),
                         ('[drive]\ntime_constant = "5 ms"\n', "beyond a tenth"),
                         ('[drive]\nbandwidth = "10 Hz"\n', "drive.bandwidth: a time"),
                         ('[drive]\ntime_constant = "1 ms"\nbandwidth = "1 kHz"\n',
                          "both time_constant and bandwidth"),
                         ('[drive]\ncharge = "6.5 mC"\nphase = "trigger"\n', "phase"),
                         ('[drive]\ncharge = "6.5 V"\n', "drive.charge")):
        p["toml"].write_text(base + table)
        with pytest.raises(ExperimentError, match=match):
            load_experiment(p["toml"])


LAB = Path(__file__).resolve().parents[1] / "measurements" / "lab"


def test_lab_recordings_the_default_way(tmp_path):
    """The lab-like recordings (450 mA rms of shunt-current noise, 0.3 um of vibrometer
    noise, made on a network twice as fine as the fit's by IDAS at rtol 1e-7), fitted the
    default way (every drive from its current, its gain a nuisance parameter): every truth
    inside its 95 % interval, the transition time and the viscosity within 5 %, no warning
    but the one that pipe B's air is poorly determined, and the opposite pumping direction,
    held out, predicted within twice its noise.

    In CI two one-sided tests and one pumping test (three air fractions, the transition
    time and the viscosity free, started at the rig's nominal values); ``PZH_FULL=1`` fits
    identification/lab.toml itself (five tests from a factor-3 start)."""
    import json

    from pzh.identify import fit

    if os.environ.get("PZH_FULL") == "1":
        spec = load_spec(Path(__file__).resolve().parents[1] / "identification" / "lab.toml")
    else:
        exps = "".join(f'[[experiments]]\nfile = "{LAB / n}.toml"\npoints_per_cycle = {k}\n'
                       for n, k in (("osc-B-50Hz", 40), ("osc-A-50Hz", 40),
                                    ("offset25-BA-3Hz", 60)))
        (tmp_path / "lab.toml").write_text(f"""
[fit]
rig = "nasser2000-double-ended"
{exps}
[[validation]]
file = "{LAB / 'offset25-AB-3Hz'}.toml"
points_per_cycle = 60
[parameters]
"air.pipe_A" = {{ guess = 0.005, min = 1e-6, max = 0.2 }}
"air.pipe_B" = {{ guess = 0.005, min = 1e-6, max = 0.2 }}
"air.cylinder" = {{ guess = 0.005, min = 1e-6, max = 0.2 }}
"valves.transition_time" = {{ guess = 0.05, min = 0.002, max = 0.09 }}
"fluid.viscosity" = {{ guess = 0.38, min = 0.005, max = 2.0 }}
[fixed]
"air.pump" = 0.004
"air.valves" = 0.004
"air.connectors" = 0.004
[solver]
max_nfev = 30
""")
        spec = load_spec(tmp_path / "lab.toml")
    truth = json.loads((LAB / "osc-B-50Hz.truth.json").read_text())["params"]
    truth["valves.transition_time"] = json.loads(
        (LAB / "offset25-BA-3Hz.truth.json").read_text())["transition_time_s"]
    r = fit(spec, progress=False, jobs=2)
    # pipe B's air is poorly determined from these tests (and says so); nothing else warns
    assert not [w for w in r.warnings if "pipe_B is poorly determined" not in w], r.warnings
    for p in spec.free:
        if p.name.startswith("drive."):
            continue  # the drives' nuisances (gains, delays, the lag)
        lo, hi = r.interval95[p.name]
        assert lo < truth[p.name] < hi, (p.name, lo, truth[p.name], hi)
    for n in ("valves.transition_time", "fluid.viscosity"):
        assert abs(r.estimate[n] / truth[n] - 1) < 0.05, (n, r.estimate[n], truth[n])
    (v,) = r.validation
    assert v.rms_over_noise < 2.0, v


def test_a_recorded_stack_voltage_drives_a_voltage_controlled_stack(tmp_path):
    """Recordings with a stack-voltage column (0.02 V of noise) beside a noisy shunt current
    (450 mA rms), 10 kHz: ``drive = "voltage"`` drives a voltage-controlled model with the
    recorded voltage and fits no gain; the transition time and pipe A's air come back within
    2 % (measured +0.5 % and +0.9 %). The default stays the current: behind a current
    amplifier the voltage carries the unit's ringing, which the samples resolve only in
    part (at 4 kHz the same fit is off by +0.8 % and +1.9 %, outside its intervals)."""
    from pzh.identify import fit

    settings = dict(current_noise=0.45, displacement_noise_abs=0.3e-6, voltage_noise=0.02)
    truth = {"air.pipe_A": 0.006, "valves.transition_time": 0.03}
    synthesize(tmp_path, "o", pattern="one-sided-B", freq=30.0, cycles=6,
               params={"air.pipe_A": 0.006},
               settings=SynthSettings(rate=10e3, seed=5, **settings))
    synthesize(tmp_path, "p", pattern="offset25-BA", freq=3.0, cycles=2, transition_time=0.03,
               params={"air.pipe_A": 0.006},
               settings=SynthSettings(rate=10e3, seed=6, **settings))
    text = """
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "o.toml"
points_per_cycle = 40{drive}
[[experiments]]
file = "p.toml"
points_per_cycle = 60{drive}
[parameters]
"air.pipe_A" = {{ guess = 0.003, min = 1e-5, max = 0.1 }}
"valves.transition_time" = {{ guess = 0.05, min = 0.005, max = 0.09 }}
[solver]
max_nfev = 20
"""
    (tmp_path / "auto.toml").write_text(text.format(drive=""))
    assert {e.drive for e in load_spec(tmp_path / "auto.toml").experiments} == {"current-fit"}
    (tmp_path / "spec.toml").write_text(text.format(drive='\ndrive = "voltage"'))
    spec = load_spec(tmp_path / "spec.toml")
    assert {e.drive for e in spec.experiments} == {"voltage"}
    assert [p.name for p in spec.free] == list(truth)  # no drive gains
    r = fit(spec, progress=False, jobs=2)
    for n, v in truth.items():
        assert abs(r.estimate[n] / v - 1) < 0.02, (n, r.estimate[n])
    assert all(e.drive.source == "voltage" for e in r.experiments)


def test_a_low_frequency_pumping_tests_transition_time_interval_covers_the_truth(tmp_path):
    """docs/scripts/phase_coverage.py's design: offset25 BA at 4 Hz, 6 cycles, 600 mA rms
    of shunt noise, made on a network twice as fine as the fit's, fitted the default way
    (the phase from the valve commands). The transition time's 95 % interval holds the truth
    in a share consistent with 95 %: in CI over 5 seeds at least 4 (a calibrated interval
    fails that with probability 0.023); ``PZH_FULL=1`` runs the script's 50 seeds and asks
    for the binomial central 95 % range (44-50)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "docs" / "scripts" / "phase_coverage.py"
    spec = importlib.util.spec_from_file_location("phase_coverage", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    full = os.environ.get("PZH_FULL") == "1"
    seeds = list(range(5000, 5050 if full else 5005))
    study.make(tmp_path, seeds)
    rows = [study.fit_one(tmp_path, s) for s in seeds]
    k, n, (lo, hi) = study.coverage(rows)
    assert (lo <= k <= n) if full else k >= 4, rows


def test_a_stated_time_constant_and_mains_are_held(tmp_path):
    """Two one-sided tests on one amplifier (0.2 ms, 60 Hz pickup): one file states the time
    constant and the mains frequency, the other does not. The stated test keeps its own time
    constant, held (no drive.lag in its directions), and its pickup exactly at the stated
    60 Hz; the other's time constant is the fit's drive.lag, pooled from its current alone;
    a current without a square wave is refused naming the file."""
    from pzh.identify.experiments import drive_at, drive_names

    for name, seed in (("s", 1), ("u", 2)):
        synthesize(tmp_path, name, pattern="one-sided-B", freq=30.0, cycles=10,
                   settings=SynthSettings(rate=10e3, seed=seed, current_noise=0.3,
                                          amplifier_time_constant=0.2e-3,
                                          mains_frequency=60.0, mains_amplitude=0.08))
    f = tmp_path / "s.toml"
    f.write_text(f.read_text() + '\n[drive]\ntime_constant = "0.2 ms"\nmains = "60 Hz"\n')
    spec = tmp_path / "fit.toml"
    spec.write_text(SPEC.format(exp="s.toml", params='"air.cylinder" = { guess = 0.01, '
                                'min = 1e-5, max = 0.2 }')
                    + '[[experiments]]\nfile = "u.toml"\n')
    sp = load_spec(spec)
    s_, u_ = sp.experiments
    assert s_.drive_estimate.time_constant_source == "stated"
    assert s_.drive_estimate.time_constant == pytest.approx(0.2e-3)
    assert s_.drive_estimate.mains.freq == 60.0
    assert u_.drive_estimate.time_constant_source == "pooled"
    assert sp.priors["drive.lag"][0] == pytest.approx(
        u_.drive_estimate.time_constant)
    pe_s = prepare(load_experiment(s_.path), s_)
    pe_u = prepare(load_experiment(u_.path), u_)
    assert "lag" not in drive_names(pe_s) and drive_names(pe_u)["lag"] == "drive.lag"
    assert drive_at(pe_s, {"drive.lag": 1e-3}).time_constant == pytest.approx(0.2e-3)
    assert drive_at(pe_u, {"drive.lag": 1e-3}).time_constant == pytest.approx(1e-3)
    # a current column that holds no square wave
    import pandas as pd

    csv = tmp_path / "u.csv"
    lines = csv.read_text().splitlines()
    head = [x for x in lines if x.startswith("#")]
    df = pd.read_csv(csv, comment="#")
    df["current_mA"] = 5.0
    csv.write_text("\n".join(head) + "\n" + df.to_csv(index=False))
    with pytest.raises(SpecError, match="u.toml: the current is constant"):
        load_spec(spec)


CLUSTER_SPEC = """
[fit]
rig = "nasser2000-double-ended"
[[experiments]]
file = "b30.toml"
points_per_cycle = 40
[[experiments]]
file = "a50.toml"
points_per_cycle = 40
[parameters]
"air.pipe_A" = { guess = 0.01, min = 1e-6, max = 0.2 }
"air.pipe_B" = { guess = 0.002, min = 1e-6, max = 0.2 }
[solver]
max_nfev = 2
"""


def test_a_fit_on_a_dask_cluster_equals_the_fit_on_worker_processes(tmp_path):
    """pzh fit --scheduler: the experiments of each evaluation on the workers of a dask
    LocalCluster (two processes) give the estimates and cost of --jobs 2 within 1e-6
    relative; the spec reaches each worker once."""
    from dask.distributed import LocalCluster

    from pzh.identify import fit

    for name, pat, f in (("b30", "one-sided-B", 30.0), ("a50", "one-sided-A", 50.0)):
        synthesize(tmp_path, name, pattern=pat, freq=f, cycles=3,
                   params={"air.pipe_A": 0.004, "air.pipe_B": 0.006},
                   settings=SynthSettings(rate=4e3, seed=5, current_noise=0.0))
    (tmp_path / "spec.toml").write_text(CLUSTER_SPEC)
    spec = load_spec(tmp_path / "spec.toml")
    local = fit(spec, progress=False, jobs=2)
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    try:
        remote = fit(spec, progress=False, scheduler=cluster.scheduler_address)
    finally:
        cluster.close()
    assert remote.nfev == local.nfev
    assert abs(remote.cost - local.cost) <= 1e-6 * local.cost
    for n in local.names:
        assert abs(remote.estimate[n] - local.estimate[n]) <= 1e-6 * abs(local.estimate[n]), n


def test_a_staged_start_fits_the_fixed_valve_tests_first(tmp_path):
    """``[solver] start = "staged"``: the one-sided test alone moves the parameters it
    depends on towards the truth (its own cost falls below a tenth of the guess's) and
    leaves the valve timing and the pumping test's drive at the guess; ``"guess"`` and a
    spec without fixed-valve tests skip it."""
    import time

    from pzh.identify.experiments import _prepared
    from pzh.identify.fit import _Evaluator, _Objective, _staged_start

    for name, pat, f, cyc, rate in [("p3", "offset25", 3.0, 2, 5e3),
                                    ("o30", "one-sided-B", 30.0, 6, 6e3)]:
        synthesize(tmp_path, name, pattern=pat, freq=f, cycles=cyc, transition_time=0.05,
                   params=TRUTH_AIR, settings=SynthSettings(rate=rate, current_noise=0.0,
                                                            seed=11))
    text = RECOVERY_SPEC.replace('[[experiments]]\nfile = "p5.toml"\npoints_per_cycle = 60\n',
                                 "")
    (tmp_path / "spec.toml").write_text(text)
    spec = load_spec(tmp_path / "spec.toml")
    exps = _prepared(spec)
    ev = _Evaluator(spec, exps, jobs=1)
    phi0 = np.array([p.to_phi(p.guess) for p in spec.free])
    phi, nfev, note = _staged_start(spec, exps, ev, SolverOptions(), False,
                                    time.perf_counter(), phi0)
    names = [p.name for p in spec.free]
    moved = {n for n, a, b in zip(names, phi0, phi, strict=True) if a != b}
    assert "valves.transition_time" not in moved
    assert "drive.gain[p3]" not in moved
    assert {"air.pipe_B", "loss.pipe_B"} & moved
    assert 0 < nfev <= spec.max_nfev and "staged start" in note
    one_sided = [i for i, pe in enumerate(exps) if pe.exp.kind == "oscillation"]
    obj = _Objective(spec, exps, ev, SolverOptions(), False, time.perf_counter(),
                     only=one_sided)
    cost = [0.5 * float(obj(x).r @ obj(x).r) for x in (phi0, phi)]
    assert cost[1] < 0.1 * cost[0], cost
    from dataclasses import replace

    assert _staged_start(replace(spec, start="guess"), exps, ev, SolverOptions(), False,
                         time.perf_counter(), phi0) is None
    pumping_only = [i for i, pe in enumerate(exps) if pe.exp.kind == "pumping"]
    assert _staged_start(spec, [exps[i] for i in pumping_only], ev, SolverOptions(), False,
                         time.perf_counter(), phi0) is None


def test_a_window_is_read_in_the_recording_s_own_time(tmp_path):
    """A record whose time column starts at 0.5 s: ``window = [0.52 s, 0.58 s]`` (checked
    against 0.5 s onwards by the spec) selects the samples from 0.52 to 0.58 s of that
    column, not 0.52 s after its first sample."""
    import pandas as pd

    from pzh.identify import prepare
    from pzh.identify.spec import ExperimentSpec, resolve_drive

    p = synthesize(tmp_path, "o", pattern="one-sided-B", freq=50.0, cycles=5,
                   settings=SynthSettings(rate=5e3, seed=2))
    df = pd.read_csv(p["csv"], comment="#")
    df["time_s"] += 0.5
    df.to_csv(p["csv"], index=False)
    exp = load_experiment(p["toml"])
    spec = resolve_drive(ExperimentSpec(p["toml"], window=(0.52, 0.58), points_per_cycle=40),
                         exp, str(p["toml"]))
    pe = prepare(exp, spec)
    t_abs = pe.t[pe.sel] + float(exp.t[0])
    assert t_abs.min() >= 0.52 - 1e-9 and t_abs.max() <= 0.58 + 1e-9
    assert t_abs.min() < 0.53 and t_abs.max() > 0.57
