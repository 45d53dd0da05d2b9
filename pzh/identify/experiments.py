"""One experiment in a fit: its samples cut to the fit grid, and the model's trace there with
its Jacobian (:func:`experiment_function`).

Fixed-valve tests (one-sided) take the modal integrator and central differences on one step
plan; tests with moving valves take IDAS with the variational equations
(:mod:`pzh.sensitivity`). Only the directions an experiment depends on are integrated.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pzh import modal
from pzh.amplifier import estimate_square_drive
from pzh.conditioning import square_current_charge
from pzh.drives import AmplifierDrive, Drive
from pzh.identify import summaries
from pzh.identify.records import Comparison, HarmonicTable
from pzh.identify.spec import (
    LAG_NAME,
    ExperimentSpec,
    FitSpec,
    SpecError,
    drive_delay_name,
    drive_gain_name,
    resolve_drive,
)
from pzh.identify.summaries import SummaryTest
from pzh.io import Experiment, load_experiment
from pzh.metrics import comparison_table, noise_level
from pzh.model import ModelOptions, UnitModel, build_model
from pzh.parameters import DriveParameter
from pzh.results import SimResult
from pzh.rig import Rig, load_rig
from pzh.sensitivity import forward_sensitivities
from pzh.simulate import SolverOptions, simulate, uses_modal
from pzh.steady import SteadyPlan, decide, middle_position, periodic_windows, settling_cycles
from pzh.valves import (
    TIMING_PARAMS,
    input_grid,
    recorded_schedule,
    split_timing,
    valve_times,
    with_timing,
)


@dataclass
class PreparedExperiment:
    """An experiment cut to the samples the fit uses, with its noise estimate."""

    exp: Experiment
    spec: ExperimentSpec
    t: np.ndarray  # fit samples [s], from 0
    y: np.ndarray  # measured displacement [um] at t
    w: np.ndarray  # drive (charge [C] or stack voltage [V]) on t
    sigma: float  # noise standard deviation [um]
    sel: np.ndarray  # samples inside the window
    drive_t: np.ndarray  # the drive's own grid [s]: t, the square wave's corners, or every
    drive_w: np.ndarray  # sample of a recorded voltage; the drive is linear in between
    summary: SummaryTest | None = None  # a tabulated test: its targets, not a trace
    amplifier: AmplifierDrive | None = None
    """The parametric drive estimated from the current (:mod:`pzh.amplifier`); the fit moves
    it by the test's drive parameters (:func:`drive_at`)."""
    delay_per_lag: float = 0.0  # the estimate's: how its delay moves with the time constant
    steady: SteadyPlan | None = None
    """A test simulated in its periodic steady state (:mod:`pzh.steady`); None: from rest."""

    @property
    def sim_t(self) -> np.ndarray:
        """The times the model's trace is needed at: the fit samples, or for a steady test
        its one simulated period's (:meth:`pzh.steady.SteadyPlan.sim_times`)."""
        return self.t if self.steady is None else self.steady.sim_times()

    def start_state(self, model: UnitModel, w0: float) -> np.ndarray:
        """The scaled state the simulation starts from: at rest, the stack at ``w0``, the
        output piston at the recording's start position (a steady test: where its
        simulated period falls at the recording's middle)."""
        x0, _ = model.rest_state(w0=w0)
        pos = self.exp.start_position if self.steady is None else self.steady.start_position
        if pos:
            ix = model.index["x_c"]
            x0[ix] = pos / model.x_scale[ix]
        return x0


def prepare(exp: Experiment, spec: ExperimentSpec, rig: Rig | None = None
            ) -> PreparedExperiment:
    step = max(1, int(round(exp.rate / (exp.freq * spec.points_per_cycle))))
    idx = np.arange(0, exp.t.size, step)
    t_rec = exp.t - exp.t[0]
    t = t_rec[idx]
    y = exp.xc_um[idx]
    # the drive on a grid where it is linear between points, which holds the fit samples:
    # an estimated square wave's corners fall between the fit samples (linear between them
    # it loses up to 1/ppc of its peak-to-peak at a corner); a recorded voltage carries the
    # load's ringing, which the fit samples do not resolve (measured: +2.3 % in pipe A's air
    # at 40 points per cycle)
    if spec.drive == "voltage":
        drive_t, drive_w = t_rec, exp.voltage
        exp.report.append("drive (voltage): the recorded stack voltage, through the stack law")
    elif spec.drive in ("current-fit", "commanded"):
        est = spec.drive_estimate or estimate_square_drive(t_rec, exp.raw["current"], exp.freq)
        amplifier = est.drive
        drive_t = amplifier.knots(t)
        drive_w = amplifier.charge(drive_t)
        exp.report.append(f"drive ({spec.drive}): {est.describe()}")
    elif spec.drive == "square-current":
        if exp.charge is None or not exp.freq:
            raise SpecError(f"{spec.path}: drive = \"square-current\" needs a current or "
                            "charge column and the drive frequency")
        w_full, (A, t0, _, rms) = square_current_charge(t_rec, exp.charge, exp.freq)
        drive_t, drive_w = t, w_full[idx]
        exp.report.append(f"drive: ideal square-current charge fitted ({A * 1e3:.4g} mC p-p, "
                          f"delay {t0 * 1e3:.3f} ms, rms misfit {rms / A * 100:.2f} % of p-p)")
    else:
        drive_t = t
        drive_w = (exp.charge if exp.charge is not None else exp.voltage)[idx]
    w = drive_w[np.searchsorted(drive_t, t)]  # t is part of the drive's grid
    sel = np.ones(t.size, dtype=bool)
    if spec.window:  # in the recording's own time, as the spec's check reads it
        t_abs = t + float(exp.t[0])
        sel = (t_abs >= spec.window[0]) & (t_abs <= spec.window[1])
    sigma = max(noise_level(exp.xc_um), 1e-6)
    pe = PreparedExperiment(exp, spec, t, y, w, sigma, sel, drive_t, drive_w)
    if spec.drive in ("current-fit", "commanded"):
        pe.amplifier = amplifier
        pe.delay_per_lag = est.delay_per_lag if est.phase_source == "current" else 0.0
    pe.steady = _steady_plan(pe, rig)
    return pe


def _steady_plan(pe: PreparedExperiment, rig: Rig | None) -> SteadyPlan | None:
    """The test's steady-state plan (:mod:`pzh.steady`) where it is simulated so, with the
    decision in its report; None where it is simulated from rest."""
    exp = pe.exp
    stated = pe.spec.steady if pe.spec.steady is not None else exp.steady
    every = stated == "every-cycle"
    stated = True if every else stated
    if stated is False or not exp.freq or pe.summary is not None:
        return None
    d = decide(exp.t - exp.t[0], exp.xc_um, exp.freq, pe.sigma, stated)
    if d.steady and pe.amplifier is None:
        if stated is True:
            said = ("steady" if pe.spec.steady is not None else
                    f"experiment.steady in {pe.spec.path.name}")
            value = '"every-cycle"' if every else "true"
            raise SpecError(f"{pe.spec.origin or pe.spec.path}: {said} = {value} needs a "
                            "periodic drive, the square wave estimated from the current (drive = "
                            f"\"auto\", \"current-fit\" or \"commanded\"), not drive = "
                            f"\"{pe.spec.drive}\"; set steady = false there or change the "
                            "entry's drive")
        exp.report.append("simulated from rest: the drive taken as recorded is not periodic "
                          f"(steady = \"auto\"; {d.reason.split('(', 1)[-1].rstrip(')')})")
        return None
    exp.report.append(d.reason)
    if not d.steady:
        return None
    rig = rig or load_rig(exp.rig)
    W = settling_cycles(slowest_decay(rig, exp.kind), exp.freq)
    pos = middle_position(pe.t, pe.y, exp.freq, W, exp.start_position, every) \
        if exp.kind == "pumping" and rig.load.stiffness == 0 else exp.start_position
    n = int(np.floor(pe.t[-1] * exp.freq + 1e-9)) + 1
    exp.report.append(f"steady state: {W} settling cycle(s) and " + (
        f"every one of the {n} recorded simulated (steady = \"every-cycle\")" if every else
        f"one period simulated for {n} recorded"))
    return SteadyPlan(exp.freq, W, pe.t, pos, every)


VISCOSITY_MARGIN = 2.0
"""The settling cycles hold for a viscosity this many times below the rig's (the lump
modes' decay is their laminar friction, about proportional to it)."""


def slowest_decay(rig: Rig, kind: str) -> float:
    """The decay rate [1/s] of the unit's slowest decaying mode, linearised at the rig's
    values in the valve states the test passes through (one valve open), over
    :data:`VISCOSITY_MARGIN`; the neutral modes (the drive, the output piston without a
    load spring) left out."""
    from pzh.linear import linear_model

    rates = []
    for valves in ("A-open", "B-open"):
        p = linear_model(rig, valves=valves).poles()
        rates.append(float(np.min(-p.real[-p.real > 1e-3])))
    return min(rates) / VISCOSITY_MARGIN


def drive_names(pe: PreparedExperiment) -> dict[str, str]:
    """The fit's names of this test's drive parameters: ``gain`` (a factor on the charge),
    and for a drive estimated from the current ``delay`` (a shift [s]) and ``lag`` (the
    amplifier's time constant [s], one for every test of a fit)."""
    out = {"gain": drive_gain_name(pe.spec.path)}
    if pe.amplifier is not None:
        out["delay"] = drive_delay_name(pe.spec.path)
        est = pe.spec.drive_estimate
        if est is not None and est.time_constant_source == "pooled":
            out["lag"] = LAG_NAME  # a stated time constant, or one kept apart, is held
    return out


def drive_at(pe: PreparedExperiment, values: dict[str, float]) -> AmplifierDrive | None:
    """The test's parametric drive at the fit's ``values`` (its delay shifted, the lag set;
    the gain applies on top), None for a drive taken as recorded."""
    if pe.amplifier is None:
        return None
    names = drive_names(pe)
    lag = values.get(names["lag"], pe.amplifier.time_constant) if "lag" in names else None
    return pe.amplifier.shifted(values.get(names["delay"], 0.0), lag, pe.delay_per_lag)


def _drive(model: UnitModel, pe: PreparedExperiment, values: dict[str, float] | None = None,
           knots: np.ndarray | None = None) -> Drive:
    """The experiment's drive as the model takes it (charge, or voltage under voltage
    control) at the fit's ``values``: a parametric drive on ``knots`` (default its own
    corners and the fit samples), a recorded one on its samples, times the gain."""
    values = values or {}
    g = values.get(drive_gain_name(pe.spec.path), 1.0)
    amp = drive_at(pe, values)
    if amp is None:
        t, w = pe.drive_t, pe.drive_w
    else:
        t = amp.knots(pe.sim_t) if knots is None else knots
        w = amp.charge(t)
    return Drive(t=t, w=g * w, kind="charge" if model.control != "voltage" else "voltage")


def _drive_directions(pe: PreparedExperiment, values: dict[str, float], t: np.ndarray,
                      free: list[str]) -> dict[str, np.ndarray]:
    """``dQ/dtheta`` on ``t`` of the test's free drive parameters at ``values``."""
    names = drive_names(pe)
    g = values.get(names["gain"], 1.0)
    amp = drive_at(pe, values)
    if amp is None:
        base = {"gain": pe.drive_w}
        t = pe.drive_t
    else:
        base = amp.directions(t, pe.delay_per_lag)
    return {names[k]: (v if k == "gain" else g * v) for k, v in base.items()
            if names.get(k) in free}


def _schedule(model: UnitModel, pe: PreparedExperiment, timing: dict[str, float]):
    """The test's valve schedule: its recorded commands (a steady test's repeated over its
    simulation, :func:`pzh.steady.periodic_windows`), the timing in ``timing``."""
    times = with_timing(valve_times(model.rig), timing)
    windows = pe.exp.valve_windows
    if pe.steady is not None and windows:
        t0 = float(pe.exp.t[0])
        windows = {v: [(a + t0, b + t0) for a, b in
                       periodic_windows([(a - t0, b - t0) for a, b in w], pe.steady.period,
                                        float(pe.sim_t[-1]))]
                   for v, w in windows.items()}
    return recorded_schedule(times, windows, float(pe.exp.t[0]), pe.exp.fixed_openings)


def experiment_function(model: UnitModel, pe: PreparedExperiment, free: list[str],
                        values: dict[str, float], solver: SolverOptions):
    """``f(theta) -> (x_c [um] at the fit samples, d x_c / d theta)`` for one experiment.

    Built for the numeric values in ``values`` (they decide the split grid: ramp ends move
    with the transition times); ``theta`` are the ``free`` parameters in SI. Only the
    directions the experiment depends on are integrated (its own drive gain, the model's
    parameters, the transition times where its valves move); the others are zero columns.

    At a fixed valve state (the one-sided tests) under ``method = "auto"`` the trace comes
    from the modal integrator and its Jacobian from central differences on one step plan
    (:func:`modal_sensitivities`); otherwise from IDAS with the variational equations
    (:mod:`pzh.sensitivity`).
    """
    timing_vals = {n: values[n] for n in TIMING_PARAMS if n in values}
    sched = _schedule(model, pe, timing_vals)
    own = set(drive_names(pe).values())
    timing_names = [n for n in free if n in TIMING_PARAMS and sched.windows]
    active = [n for n in free if n in model.p_names or n in own or n in timing_names]
    if uses_modal(solver, sched):
        f = modal_sensitivities(model, pe, active, values, solver, sched)
    else:
        f = _idas_sensitivities(model, pe, active, values, solver, sched)
    if pe.steady is None:
        return _zero_padded(f, free, active)
    trace = None if uses_modal(solver, sched) else \
        (lambda: _steady_trace(model, pe, values, solver, sched))
    theta0 = np.array([values[n] for n in active], dtype=float)
    return _zero_padded(_extended(f, pe.steady, theta0, trace), free, active)


STEADY_TOLERANCE = 0.01
"""IDAS's tolerances on a steady test's period, relative to the fit's: its advance per cycle
is multiplied by the cycles recorded, so its error must be far below the noise over them (at
the default 1e-5 / 1e-3 a 3 Hz offset25 cycle advances 1.7 % short of a tight run, with
+-0.3 % from cycle to cycle; at a hundredth of them within 0.01 %: docs/identification.md,
"Steady recordings"). Only the trace is integrated so; its Jacobian comes from the
variational equations at the fit's tolerances (the states and their sensitivities share one
error test, and at a hundredth of the tolerances the sensitivities cost 8x the run)."""


def steady_solver(solver: SolverOptions) -> SolverOptions:
    """IDAS at :data:`STEADY_TOLERANCE` times ``solver``'s tolerances: a steady test's
    period."""
    return replace(solver, method="idas", rtol=solver.rtol * STEADY_TOLERANCE,
                   atol=solver.atol * STEADY_TOLERANCE)


def _steady_trace(model: UnitModel, pe: PreparedExperiment, values: dict[str, float],
                  solver: SolverOptions, sched) -> np.ndarray:
    """x_c [um] of a steady test's simulated period at ``values``, by IDAS at
    :data:`STEADY_TOLERANCE` times the fit's tolerances (no sensitivities)."""
    drive = _drive(model, pe, values)
    res = simulate(model, drive, valves=sched, solver=steady_solver(solver),
                   params={k: v for k, v in values.items() if k in model.p_names},
                   x0=pe.start_state(model, float(drive.w[0])))
    return res.xc_um[np.searchsorted(res.t, pe.sim_t - 1e-12)]


def _extended(f, plan: SteadyPlan, theta0: np.ndarray, trace=None):
    """``f`` on a steady test's simulated period, extended to every recorded cycle; at the
    point ``theta0`` it was built for, the trace from ``trace()`` where given (a tighter
    run than ``f``'s)."""

    def evaluate(theta):
        y, J = f(theta)
        if trace is not None and np.array_equal(np.asarray(theta, float), theta0):
            y = trace()
        return plan.extend(y, J)

    return evaluate


def _zero_padded(f, free: list[str], active: list[str]):
    """``f`` of the ``active`` directions as a function of all ``free`` ones (zero columns)."""
    cols = [free.index(n) for n in active]

    def evaluate(theta):
        y, Ja = f(np.asarray(theta, float)[cols])
        J = np.zeros((y.size, len(free)))
        J[:, cols] = Ja
        return y, J

    return evaluate


FD_STEP = 1e-4
"""Relative step of :func:`modal_sensitivities`' central differences."""
DRIVE_TIME_STEP = 1e-7
"""Their step [s] in a drive's delay and time constant (a thousandth of a sample at 10 kHz;
the charge is smooth in both, :class:`pzh.drives.AmplifierDrive`)."""


def modal_sensitivities(model: UnitModel, pe: PreparedExperiment, free: list[str],
                        values: dict[str, float], solver: SolverOptions, sched):
    """``f(theta) -> (x_c [um], d x_c / d theta)`` of a fixed-valve experiment by the modal
    integrator, the Jacobian by central differences (relative step :data:`FD_STEP`).

    Every perturbed run takes the steps of the run at ``theta`` (``modal.integrate``'s
    ``plan``), so the trace is a smooth function of the parameters and the quotient's error
    is its truncation, O(step^2): on the lab set's osc-B-50Hz test the Jacobian agrees with
    IDAS's variational equations at rtol 1e-8 to 1e-5 relative (the gain's column 4e-4, the
    drive's start), at 0.8-1.5 s for five directions against 7 s for IDAS at its default
    tolerances, which must resolve every lump's ringing after every drive corner
    (``tests/test_identify.py``; docs/identification.md). Falls back to IDAS where the modal
    iteration does not converge.
    """
    knots = _drive(model, pe, values).t  # held for the perturbed runs: one step plan
    ix = model.index["x_c"]
    scale = model.x_scale[ix] * 1e6
    fallback = []

    def trace(v: dict[str, float], plan=None):
        drive = _drive(model, pe, v, knots)
        t_grid, U, _ = input_grid(drive, sched)
        rows = np.searchsorted(t_grid, pe.sim_t - 1e-12)
        x0 = pe.start_state(model, float(drive.w[0]))
        p = model.params({k: x for k, x in v.items() if k in model.p_names})
        run = modal.integrate(model, t_grid, np.asarray(U, dtype=float), x0, p,
                              tol=solver.atol, rtol=solver.rtol,
                              options=solver.modal_options, plan=plan)
        return run.X[ix, rows] * scale, run.plan

    def evaluate(theta):
        if fallback:
            return fallback[0](theta)
        v = dict(values)
        v.update(zip(free, map(float, theta), strict=True))
        try:
            y, plan = trace(v)
            J = np.zeros((y.size, len(free)))
            for j, n in enumerate(free):
                if getattr(DriveParameter.parse(n), "kind", None) in ("delay", "lag"):
                    h = DRIVE_TIME_STEP  # times of the drive: a fixed step in seconds
                else:
                    h = FD_STEP * (abs(v[n]) or 1.0)
                up, down = dict(v), dict(v)
                up[n] += h
                down[n] = v[n] - h if n != LAG_NAME else max(v[n] - h, 0.0)
                J[:, j] = (trace(up, plan)[0] - trace(down, plan)[0]) / (up[n] - down[n])
        except modal.ModalError:
            fallback.append(_idas_sensitivities(model, pe, free, values, solver, sched))
            return fallback[0](theta)
        return y, J

    return evaluate


def _idas_sensitivities(model: UnitModel, pe: PreparedExperiment, free: list[str],
                        values: dict[str, float], solver: SolverOptions, sched):
    """``f(theta) -> (x_c [um], d x_c / d theta)`` at the fit samples, from
    :func:`pzh.sensitivity.forward_sensitivities` (the drive at ``values``, its parameters'
    directions beside it)."""
    drive = _drive(model, pe, values)
    f = forward_sensitivities(model, drive, sched, free, values, solver,
                              directions=_drive_directions(pe, values, drive.t, free),
                              x0=pe.start_state(model, float(drive.w[0])))
    ix = model.index["x_c"]
    scale = model.x_scale[ix] * 1e6

    def evaluate(theta):
        tr = f(theta)
        rows = np.searchsorted(tr.t, pe.sim_t - 1e-12)  # the trajectory's column at each time
        return tr.x[ix, rows] * scale, tr.dx[ix][:, rows].T * scale

    return evaluate


def model_key(pe: PreparedExperiment) -> tuple[str, str]:
    """The model an experiment needs: its kind (the air law) and its control (a recorded
    stack voltage drives a voltage-controlled stack, anything else a charge)."""
    return pe.exp.kind, "voltage" if pe.spec.drive == "voltage" or (
        pe.exp.charge is None and pe.exp.voltage is not None) else "charge"


def _models(spec: FitSpec, exps: list[PreparedExperiment]
            ) -> dict[tuple[str, str], UnitModel]:
    """One model per kind of test and control (same air-law rule as pzh simulate and pzh
    synth: fluid.air_law = "auto" is linear for oscillation, polytropic for pumping)."""
    rig = load_rig(spec.rig)
    return {(k, c): build_model(rig, ModelOptions(pumping=k == "pumping", control=c))
            for k, c in {model_key(pe) for pe in exps}}


def _prepared(spec: FitSpec) -> list[PreparedExperiment]:
    """Every experiment of ``spec``, loaded and prepared for the fit, then its tabulated
    tests (:func:`prepare_summary`)."""
    rig = load_rig(spec.rig)
    return [prepare(load_experiment(e.path), e, rig) for e in spec.experiments] + \
        [prepare_summary(s, spec) for s in spec.summaries]


def prepare_summary(test: SummaryTest, spec: FitSpec) -> PreparedExperiment:
    """A tabulated test as the fit simulates it: the stated drive on its own grid (every
    sample a fit sample), no recording."""
    base = spec.source.parent if spec.source else Path(".")
    path = base / f"{test.name}.summary"  # names its drive gain drive.gain[NAME]
    exp = summaries.experiment(test, path, spec.rig)
    es = ExperimentSpec(path=path, drive="recorded", points_per_cycle=test.points_per_cycle,
                        drive_gain_sd=test.drive_gain_sd)
    t = exp.t - exp.t[0]
    return PreparedExperiment(exp=exp, spec=es, t=t, y=np.zeros_like(t), w=exp.charge,
                              sigma=1.0, sel=np.ones(t.size, dtype=bool), drive_t=t,
                              drive_w=exp.charge, summary=test)


def _load_experiments(spec: FitSpec
                      ) -> tuple[list[PreparedExperiment], dict[tuple[str, str], UnitModel]]:
    """The prepared experiments of ``spec`` and their models (:func:`_models`)."""
    exps = _prepared(spec)
    return exps, _models(spec, exps)


def _evaluate_experiment(exps, models, i: int, names: list[str], vals: dict[str, float],
                         solver: SolverOptions) -> tuple[np.ndarray, np.ndarray]:
    pe = exps[i]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = experiment_function(models[model_key(pe)], pe, names, vals, solver)
        y, J = f(np.array([vals[n] for n in names]))
    return np.asarray(y).ravel(), np.asarray(J)


def compare(pe: PreparedExperiment, y: np.ndarray) -> tuple[Comparison, np.ndarray]:
    """A simulated trace against its experiment, the displacement offset removed as in the
    fit: the comparison every report shows (the experiment and its file, noise, offset, rms,
    NRMSE, and the table 5.1/5.2 figures for an oscillation test) and the shifted trace."""
    off = float(np.mean((pe.y - y)[pe.sel]))
    ysim = y + off
    rms = float(np.sqrt(np.mean(((ysim - pe.y)[pe.sel]) ** 2)))
    table = None
    if pe.exp.kind == "oscillation":
        tab = comparison_table([dict(freq=pe.exp.freq, t_meas=pe.t, x_meas=pe.y,
                                     t_sim=pe.t, x_sim=ysim)])
        table = HarmonicTable(**{k: float(v) for k, v in tab.iloc[0].items()})
    return Comparison(name=pe.exp.name, file=str(pe.exp.csv), sha256=pe.exp.sha256,
                      kind=pe.exp.kind, freq_hz=pe.exp.freq, samples=int(pe.sel.sum()),
                      noise_um=pe.sigma, offset_um=off, rms_um=rms,
                      nrmse=rms / max(float(np.ptp(pe.y[pe.sel])), 1e-12),
                      table_5_1_5_2=table), ysim


@dataclass
class TestPrediction:
    """A recorded test simulated as a fit sees it (:func:`predict_test`)."""

    prepared: PreparedExperiment
    row: Comparison  # :func:`compare`'s: noise, offset, rms, NRMSE, the table 5.1/5.2 figures
    simulated: np.ndarray  # x_c [um] at the test's samples, offset removed
    result: SimResult


def predict_test(exp: Experiment, rig: Rig, values: dict[str, float] | None = None,
                 drive: str = "auto", solver: SolverOptions | None = None) -> TestPrediction:
    """Simulate one recorded test as a fit would: the drive ``drive`` means for it (``"auto"``:
    a noisy current by its square-wave estimate, a recorded charge as recorded, a stack
    voltage alone as the voltage), its recorded valve commands with the timing in
    ``values``, the model parameters in ``values``, every sample; compared with the record
    by :func:`compare`. A test recorded in steady operation (``steady``, :mod:`pzh.steady`)
    is its settling cycles and one period, extended to every recorded cycle, as in the fit;
    ``result`` is then that run. What ``pzh inspect --simulate`` shows."""
    spec = resolve_drive(ExperimentSpec(path=exp.source, drive=drive,
                                        points_per_cycle=_every_sample(exp)), exp,
                         str(exp.source))
    pe = prepare(exp, spec, rig)
    model_values, timing = split_timing(values)
    kind, control = model_key(pe)
    model = build_model(rig, ModelOptions(pumping=kind == "pumping", control=control))
    drv = _drive(model, pe)
    sched = _schedule(model, pe, timing)
    if pe.steady is not None and not uses_modal(solver or SolverOptions(), sched):
        solver = steady_solver(solver or SolverOptions())
    res = simulate(model, drv, valves=sched, params=model_values or None, solver=solver,
                   x0=pe.start_state(model, float(drv.w[0])))
    if pe.steady is not None:
        y = pe.steady.extend(res.xc_um[np.searchsorted(res.t, pe.sim_t - 1e-12)])[0]
    else:
        y = np.interp(pe.t, res.t, res.xc_um)
    row, ysim = compare(pe, y)
    return TestPrediction(prepared=pe, row=row, simulated=ysim, result=res)


def _every_sample(exp: Experiment) -> int:
    """The points per cycle that keep every sample of ``exp``."""
    return max(1, int(np.ceil(exp.rate / exp.freq))) if exp.freq else 1
