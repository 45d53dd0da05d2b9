"""Parameter identification: fit the unknowns of a rig to several lab experiments at once.

Weighted least squares on the piston displacement of every experiment, with the exact
Jacobian: each experiment's simulation is one CasADi MX graph (valve inputs written with the
transition times, IDAS forward sensitivities through every valve mode), so derivatives with
respect to air fractions, loss multipliers, viscosity, masses and transition times are exact
to the integrator's tolerance. The displacement offset of each experiment is eliminated
analytically (variable projection: the residual and its Jacobian are centred per experiment).
Solved with ``scipy.optimize.least_squares`` (trust-region reflective, bounds) on transformed
parameters (log for positive ones: air fractions span decades). See docs/identification.md.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import tomllib
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from pzh import __version__, modal
from pzh.conditioning import DriveEstimate, estimate_square_drive, square_current_charge
from pzh.drives import Drive
from pzh.files import save_figure, write_text
from pzh.io import Experiment, ExperimentError, load_experiment
from pzh.metrics import comparison_table, displacement_per_cycle, noise_level
from pzh.model import ModelOptions, UnitModel, build_model
from pzh.rig import load_rig
from pzh.sensitivity import forward_sensitivities
from pzh.simulate import SolverOptions, uses_modal
from pzh.valves import (
    TIMING_PARAMS,
    input_grid,
    recorded_schedule,
    valve_times,
    with_timing,
)


class SpecError(ValueError):
    """A fit specification is invalid; the message names the key and the fix."""


@dataclass(frozen=True)
class FreeParameter:
    name: str
    guess: float
    lower: float
    upper: float
    transform: str  # "log" or "linear"

    def to_phi(self, v: float) -> float:
        return math.log(v) if self.transform == "log" else v

    def from_phi(self, p: float) -> float:
        return math.exp(p) if self.transform == "log" else p


DRIVES = ("auto", "recorded", "current-fit", "commanded", "square-current")


def drive_gain_name(path: Path) -> str:
    """Name of the drive-gain nuisance parameter of the experiment described in ``path``."""
    return f"drive.gain[{Path(path).stem}]"


@dataclass
class ExperimentSpec:
    path: Path
    weight: float = 1.0
    window: tuple[float, float] | None = None
    points_per_cycle: int = 100
    drive: str = "auto"
    """Where the model's charge comes from:

    - ``"auto"`` (default): a recorded charge (or voltage) column as recorded; a recorded
      current by ``"commanded"`` where the experiment file states the amplifier's setting
      (``[drive]``), else by ``"current-fit"``.
    - ``"commanded"``: the stated setting and the current's estimate combined (inverse
      variance), the phase from the current.
    - ``"recorded"``: the charge conditioned from the DAQ's columns (a current integrated,
      offset and drift removed: its random walk stays in the drive).
    - ``"current-fit"``: the triangular charge of the square-wave current fitted to the
      current samples themselves (:func:`pzh.conditioning.estimate_square_drive`): unbiased,
      with a stated level error that the drive gain carries into the fit.
    - ``"square-current"``: a triangle fitted to the integrated charge (the random walk
      biases it; kept for comparison)."""
    drive_gain_sd: float | None = None
    """Standard deviation of the drive's gain (1 +- sd): above 0 the fit estimates a gain on
    this experiment's charge (``drive.gain[NAME]``) with that Gaussian prior, so the error of
    the drive is in the intervals instead of in the physical parameters. Unset: the level's
    relative standard error for ``"current-fit"`` (the noise's own figure), else 0; 0 holds
    the gain at 1."""
    drive_estimate: DriveEstimate | None = None  # filled for "current-fit" by load_spec


@dataclass
class FitSpec:
    name: str
    source: Path | None
    rig: str
    experiments: list[ExperimentSpec]
    free: list[FreeParameter]
    validation: list[ExperimentSpec] = field(default_factory=list)
    """Experiments simulated with the fitted parameters and reported, not fitted."""
    fixed: dict[str, float] = field(default_factory=dict)
    priors: dict[str, tuple[float, float]] = field(default_factory=dict)
    max_nfev: int = 40
    multistart: int = 0
    profile: int = 0  # profile likelihood for this many of the worst-determined parameters
    seed: int = 0
    time_budget: float = 600.0
    raw: dict = field(default_factory=dict)


# ------------------------------------------------------------------------- the spec


def _q(value: Any, dim: str, key: str, src: Path | None) -> float:
    from pzh.units import UnitError, parse_quantity

    try:
        return parse_quantity(value, dim, key)
    except UnitError as exc:
        raise SpecError(f"{src}: {exc}") from None


def _experiment_entry(e: dict, where: str, src: Path) -> ExperimentSpec:
    """One ``[[experiments]]`` (or ``[[validation]]``) entry, checked."""
    if "file" not in e:
        raise SpecError(f"{src}: {where}.file is required")
    extra = set(e) - {"file", "weight", "window", "points_per_cycle", "drive", "drive_gain_sd"}
    if extra:
        raise SpecError(f"{src}: {where}: unknown key(s) {sorted(extra)}; allowed: file, "
                        "weight, window, points_per_cycle, drive, drive_gain_sd")
    w = float(e.get("weight", 1.0))
    if not w > 0:
        raise SpecError(f"{src}: {where}.weight must be > 0")
    win = None
    if "window" in e:
        a, b = (_q(v, "time", f"{where}.window", src) for v in e["window"])
        if not b > a:
            raise SpecError(f"{src}: {where}.window must be [start, end], start < end")
        win = (a, b)
    drive = str(e.get("drive", "auto"))
    if drive not in DRIVES:
        raise SpecError(f"{src}: {where}.drive = {drive!r}; use one of {', '.join(DRIVES)}")
    gain_sd = float(e["drive_gain_sd"]) if "drive_gain_sd" in e else None
    if gain_sd is not None and not 0.0 <= gain_sd < 0.2:
        raise SpecError(f"{src}: {where}.drive_gain_sd = {gain_sd:g}: give the drive's "
                        "relative uncertainty in [0, 0.2), e.g. 0.01")
    return ExperimentSpec((src.parent / e["file"]).resolve(), w, win,
                          int(e.get("points_per_cycle", 100)), drive, gain_sd)


def load_spec(path: str | Path) -> FitSpec:
    """Read and check a fit specification (TOML) before anything is simulated."""
    src = Path(path)
    if not src.exists():
        raise SpecError(f"{src}: no such fit specification")
    try:
        raw = tomllib.loads(src.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{src}: not valid TOML ({exc})") from None
    unknown = set(raw) - {"fit", "experiments", "validation", "parameters", "fixed", "priors",
                          "solver"}
    if unknown:
        raise SpecError(f"{src}: unknown table(s) {sorted(unknown)}; allowed: [fit], "
                        "[[experiments]], [[validation]], [parameters], [fixed], [priors], "
                        "[solver]")
    fit = raw.get("fit", {})
    rig = fit.get("rig", "nasser2000-double-ended")
    exps = raw.get("experiments")
    if not exps:
        raise SpecError(f"{src}: no [[experiments]]; give at least one experiment description")
    especs = [_experiment_entry(e, f"experiments[{i}]", src) for i, e in enumerate(exps)]
    vspecs = [replace(_experiment_entry(e, f"validation[{i}]", src), drive_gain_sd=0.0)
              for i, e in enumerate(raw.get("validation", []))]
    model = build_model(load_rig(rig))
    allowed = set(model.p_names) | set(TIMING_PARAMS)
    params = raw.get("parameters", {})
    if not params:
        raise SpecError(f"{src}: [parameters] is empty; free at least one parameter")
    free = []
    for name, p in params.items():
        if name not in allowed:
            raise SpecError(f"{src}: parameters.{name}: unknown parameter; parameters are "
                            f"{', '.join(sorted(allowed))}")
        try:
            g, lo, hi = float(p["guess"]), float(p["min"]), float(p["max"])
        except (KeyError, TypeError, ValueError):
            raise SpecError(f"{src}: parameters.{name}: write {{ guess = ..., min = ..., "
                            "max = ... } in SI units") from None
        if not lo < g < hi:
            raise SpecError(f"{src}: parameters.{name}: the guess {g:g} must lie strictly "
                            f"between min {lo:g} and max {hi:g}")
        tr = p.get("transform", "log" if lo > 0 else "linear")
        if tr not in ("log", "linear"):
            raise SpecError(f"{src}: parameters.{name}.transform must be 'log' or 'linear'")
        if tr == "log" and lo <= 0:
            raise SpecError(f"{src}: parameters.{name}: a log transform needs min > 0")
        if name.startswith("air.") and not (0 <= lo and hi < 1):
            raise SpecError(f"{src}: parameters.{name}: air fractions lie in [0, 1)")
        free.append(FreeParameter(name, g, lo, hi, tr))
    fixed = {}
    for name, v in raw.get("fixed", {}).items():
        if name not in allowed:
            raise SpecError(f"{src}: fixed.{name}: unknown parameter")
        if name in params:
            raise SpecError(f"{src}: {name} is both free and fixed")
        fixed[name] = float(v)
    priors = {}
    for name, p in raw.get("priors", {}).items():
        if name not in params:
            raise SpecError(f"{src}: priors.{name}: a prior needs a free parameter of that name")
        priors[name] = (float(p["mean"]), float(p["sd"]))
    sol = raw.get("solver", {})
    budget = _q(sol["time_budget"], "time", "solver.time_budget", src) \
        if "time_budget" in sol else 600.0
    spec = FitSpec(name=fit.get("name", src.stem), source=src, rig=rig, experiments=especs,
                   free=free, validation=vspecs, fixed=fixed, priors=priors,
                   max_nfev=int(sol.get("max_nfev", 40)),
                   multistart=int(sol.get("multistart", 0)), seed=int(sol.get("seed", 0)),
                   profile=int(sol.get("profile", 0)),
                   time_budget=budget, raw=raw)
    # every experiment must load and be on this rig
    for table, entries in (("experiments", spec.experiments), ("validation", spec.validation)):
        for i, e in enumerate(entries):
            try:
                ex = load_experiment(e.path)
            except ExperimentError as exc:
                raise SpecError(f"{src}: {table}[{i}]: {exc}") from None
            if ex.rig != rig:
                raise SpecError(f"{src}: {table}[{i}] ({e.path.name}) is on rig {ex.rig!r}, "
                                f"the fit on {rig!r}; one fit is one rig")
            if ex.freq is None:
                raise SpecError(f"{src}: {table}[{i}] ({e.path.name}) has no "
                                "experiment.frequency")
            entries[i] = _resolve_drive(e, ex, f"{src}: {table}[{i}]")
    for e in spec.experiments:
        if e.drive_gain_sd:
            name = drive_gain_name(e.path)
            if name in spec.priors:
                raise SpecError(f"{src}: two experiments named {e.path.stem}; a drive gain "
                                "needs unique file names")
            sd = e.drive_gain_sd
            spec.free.append(FreeParameter(name, 1.0, max(0.5, 1 - 10 * sd), 1 + 10 * sd,
                                           "log"))
            spec.priors[name] = (1.0, sd)
    return spec


def _resolve_drive(e: ExperimentSpec, ex: Experiment, where: str) -> ExperimentSpec:
    """The drive an experiment spec means for the experiment as recorded (``"auto"`` made
    concrete, the current's square wave estimated, the gain's prior set)."""
    drive = e.drive
    if drive == "auto":
        drive = ("commanded" if ex.commanded is not None else "current-fit") \
            if "current" in ex.raw else "recorded"
    est = None
    if drive in ("current-fit", "commanded"):
        if "current" not in ex.raw:
            raise SpecError(f"{where}: drive = \"{drive}\" needs a current column "
                            f"({e.path.name} maps none); use drive = \"recorded\"")
        est = estimate_square_drive(ex.t - ex.t[0], ex.raw["current"], float(ex.freq))
    if drive == "commanded":
        c = ex.commanded
        if c is None:
            raise SpecError(f"{where}: drive = \"commanded\" needs a [drive] table in "
                            f"{e.path.name} (e.g. charge = \"6.5 mC\", tolerance = \"2 %\")")
        w_c, w_e = 1.0 / (c.tolerance * c.charge_pp) ** 2, 1.0 / est.charge_pp_se**2
        q = (w_c * c.charge_pp + w_e * est.charge_pp) / (w_c + w_e)
        est = replace(est, charge_pp=q, charge_pp_se=1.0 / math.sqrt(w_c + w_e))
    sd = e.drive_gain_sd
    if sd is None:
        sd = est.relative_se if est is not None else 0.0
    return replace(e, drive=drive, drive_gain_sd=sd, drive_estimate=est)


# --------------------------------------------------------------- one experiment's model


@dataclass
class PreparedExperiment:
    """An experiment cut to the samples the fit uses, with its noise estimate."""

    exp: Experiment
    spec: ExperimentSpec
    t: np.ndarray  # fit samples [s], from 0
    y: np.ndarray  # measured displacement [um] at t
    w: np.ndarray  # drive (charge [C]) on t
    sigma: float  # noise standard deviation [um]
    sel: np.ndarray  # samples inside the window


def prepare(exp: Experiment, spec: ExperimentSpec) -> PreparedExperiment:
    step = max(1, int(round(exp.rate / (exp.freq * spec.points_per_cycle))))
    idx = np.arange(0, exp.t.size, step)
    t = exp.t[idx] - exp.t[0]
    y = exp.xc_um[idx]
    w_full = exp.charge if exp.charge is not None else exp.voltage
    if spec.drive in ("current-fit", "commanded"):
        est = spec.drive_estimate or estimate_square_drive(exp.t - exp.t[0],
                                                           exp.raw["current"], exp.freq)
        w_full = est.charge(exp.t - exp.t[0])
        exp.report.append(f"drive ({spec.drive}): {est.describe()}")
    elif spec.drive == "square-current":
        if exp.charge is None or not exp.freq:
            raise SpecError(f"{spec.path}: drive = \"square-current\" needs a current or "
                            "charge column and the drive frequency")
        w_full, (A, t0, _, rms) = square_current_charge(exp.t - exp.t[0], exp.charge,
                                                          exp.freq)
        exp.report.append(f"drive: ideal square-current charge fitted ({A * 1e3:.4g} mC p-p, "
                          f"delay {t0 * 1e3:.3f} ms, rms misfit {rms / A * 100:.2f} % of p-p)")
    w = w_full[idx]
    sel = np.ones(t.size, dtype=bool)
    if spec.window:
        sel = (t >= spec.window[0]) & (t <= spec.window[1])
    sigma = max(noise_level(exp.xc_um), 1e-6)
    return PreparedExperiment(exp, spec, t, y, w, sigma, sel)


def _schedule(model: UnitModel, pe: PreparedExperiment, timing: dict[str, float]):
    times = with_timing(valve_times(model.rig), timing)
    return recorded_schedule(times, pe.exp.valve_windows, float(pe.exp.t[0]),
                             pe.exp.fixed_openings)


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
    gain = drive_gain_name(pe.spec.path)
    timing_names = [n for n in free if n in TIMING_PARAMS and sched.windows]
    active = [n for n in free if n in model.p_names or n == gain or n in timing_names]
    if uses_modal(solver, sched):
        return _zero_padded(modal_sensitivities(model, pe, active, values, solver, sched),
                            free, active)
    return _zero_padded(_idas_sensitivities(model, pe, active, values, solver, sched),
                        free, active)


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
    drive = Drive(t=pe.t, w=pe.w, kind="charge" if model.control != "voltage" else "voltage")
    t_grid, U, _ = input_grid(drive, sched)
    U = np.asarray(U, dtype=float)
    gain = drive_gain_name(pe.spec.path)
    rows = np.searchsorted(t_grid, pe.t - 1e-12)
    ix = model.index["x_c"]
    scale = model.x_scale[ix] * 1e6
    fallback = []

    def trace(v: dict[str, float], plan=None):
        g = v.get(gain, 1.0)
        Ug = U.copy()
        Ug[0] *= g
        x0, _ = model.rest_state(w0=g * float(pe.w[0]))
        p = model.params({k: x for k, x in v.items() if k in model.p_names})
        run = modal.integrate(model, t_grid, Ug, x0, p, tol=solver.atol, rtol=solver.rtol,
                              plan=plan)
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
                h = FD_STEP * (abs(v[n]) or 1.0)
                up, down = dict(v), dict(v)
                up[n] += h
                down[n] -= h
                J[:, j] = (trace(up, plan)[0] - trace(down, plan)[0]) / (2 * h)
        except modal.ModalError:
            fallback.append(_idas_sensitivities(model, pe, free, values, solver, sched))
            return fallback[0](theta)
        return y, J

    return evaluate


def _idas_sensitivities(model: UnitModel, pe: PreparedExperiment, free: list[str],
                        values: dict[str, float], solver: SolverOptions, sched):
    """``f(theta) -> (x_c [um], d x_c / d theta)`` at the fit samples, from
    :func:`pzh.sensitivity.forward_sensitivities` (the recorded drive scaled by its gain)."""
    drive = Drive(t=pe.t, w=pe.w, kind="charge" if model.control != "voltage" else "voltage")
    f = forward_sensitivities(model, drive, sched, free, values, solver,
                              gain=drive_gain_name(pe.spec.path))
    ix = model.index["x_c"]
    scale = model.x_scale[ix] * 1e6

    def evaluate(theta):
        tr = f(theta)
        rows = np.searchsorted(tr.t, pe.t - 1e-12)  # column of the trajectory at each sample
        return tr.x[ix, rows] * scale, tr.dx[ix][:, rows].T * scale

    return evaluate


# ------------------------------------------------------------------------------ fitting


def _models(spec: FitSpec, exps: list[PreparedExperiment]) -> dict[str, UnitModel]:
    """One model per kind of test (same air-law rule as pzh simulate and pzh synth:
    fluid.air_law = "auto" is linear for oscillation, polytropic for pumping)."""
    rig = load_rig(spec.rig)
    return {k: build_model(rig, ModelOptions(pumping=k == "pumping"))
            for k in {pe.exp.kind for pe in exps}}


def _prepared(spec: FitSpec) -> list[PreparedExperiment]:
    """Every experiment of ``spec``, loaded and prepared for the fit."""
    return [prepare(load_experiment(e.path), e) for e in spec.experiments]


def _load_experiments(spec: FitSpec) -> tuple[list[PreparedExperiment], dict[str, UnitModel]]:
    """The prepared experiments of ``spec`` and their models (:func:`_models`)."""
    exps = _prepared(spec)
    return exps, _models(spec, exps)


def _evaluate_experiment(exps, models, i: int, names: list[str], vals: dict[str, float],
                         solver: SolverOptions) -> tuple[np.ndarray, np.ndarray]:
    pe = exps[i]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = experiment_function(models[pe.exp.kind], pe, names, vals, solver)
        y, J = f(np.array([vals[n] for n in names]))
    return np.asarray(y).ravel(), np.asarray(J)


_WORKER: dict[str, Any] = {}
"""In a worker process of a parallel fit: its own prepared experiments and models."""


def _worker_init(spec: FitSpec) -> None:
    import signal

    import numba

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the coordinator's to handle
    numba.set_num_threads(1)  # the workers share the cores already
    _WORKER["exps"], _WORKER["models"] = _load_experiments(spec)


def _worker_evaluate(i: int, names: list[str], vals: dict[str, float],
                     solver: SolverOptions) -> tuple[tuple[np.ndarray, np.ndarray], float]:
    """``(y, J)`` of experiment ``i`` and the seconds it took."""
    t0 = time.perf_counter()
    out = _evaluate_experiment(_WORKER["exps"], _WORKER["models"], i, names, vals, solver)
    return out, time.perf_counter() - t0


class _Evaluator:
    """Simulates every experiment with sensitivities, in this process or in ``jobs`` worker
    processes (each builds its models once; experiments are independent, so they run in
    parallel and come back in order). The longest experiments of the last evaluation are
    submitted first, so that the short ones fill the gaps (longest-processing-time order)."""

    def __init__(self, spec: FitSpec, exps, jobs: int) -> None:
        self.exps, self.models = exps, {}
        self.seconds = [0.0] * len(exps)
        self.pool = None
        if not (jobs > 1 and len(exps) > 1):
            self.models = _models(spec, exps)  # workers build their own otherwise
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(max_workers=min(jobs, len(exps)),
                                            mp_context=mp.get_context("spawn"),
                                            initializer=_worker_init, initargs=(spec,))

    def __call__(self, names, vals, solver) -> list[tuple[np.ndarray, np.ndarray] | Exception]:
        """``(y, J)`` per experiment, or the exception its integration raised."""
        out: list = []
        if self.pool is None:
            for i in range(len(self.exps)):
                try:
                    out.append(_evaluate_experiment(self.exps, self.models, i, names, vals,
                                                    solver))
                except RuntimeError as exc:
                    out.append(exc)
            return out
        from concurrent.futures.process import BrokenProcessPool

        try:
            order = sorted(range(len(self.exps)), key=lambda i: -self.seconds[i])
            futs = {i: self.pool.submit(_worker_evaluate, i, names, vals, solver)
                    for i in order}
            for i in range(len(self.exps)):
                try:
                    result, self.seconds[i] = futs[i].result()
                    out.append(result)
                except BrokenProcessPool:
                    raise
                except RuntimeError as exc:
                    out.append(exc)
        except BrokenProcessPool:
            raise RuntimeError(
                "a worker process of the parallel fit died before answering (out of memory, "
                "or a script without an `if __name__ == \"__main__\":` guard, which spawned "
                "workers need); rerun with jobs=1 (--jobs 1) to see the cause") from None
        return out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)



@dataclass
class FitResult:
    spec: FitSpec
    names: list[str]
    estimate: dict[str, float]
    std_error: dict[str, float]
    interval95: dict[str, tuple[float, float]]
    correlation: np.ndarray
    singular_values: np.ndarray
    warnings: list[str]
    cost: float
    nfev: int
    wall_s: float
    status: str
    experiments: list[dict]
    traces: list[dict]
    profile: dict[str, dict] = field(default_factory=dict)
    validation: list[dict] = field(default_factory=list)

    def table(self) -> str:
        lines = [f"{'parameter':28s} {'estimate':>12s} {'std error':>11s} "
                 f"{'95 % interval':>27s}"]
        for n in self.names:
            lo, hi = self.interval95[n]
            lines.append(f"{n:28s} {self.estimate[n]:12.5g} {self.std_error[n]:11.3g} "
                         f"[{lo:11.5g}, {hi:11.5g}]")
        for n, pr in self.profile.items():
            lo, hi = pr["interval95"]
            lines.append(f"{n:28s} profile likelihood 95 %:  [{lo:11.5g}, {hi:11.5g}]")
        return "\n".join(lines)


class _BudgetError(Exception):
    pass


def fit(spec: FitSpec, solver: SolverOptions | None = None, progress: bool = True,
        jobs: int = 1) -> FitResult:
    """Run the fit of ``spec``; interruptible with Ctrl-C (keeps the best point so far)."""
    solver = solver or SolverOptions()
    t_start = time.perf_counter()
    exps = _prepared(spec)
    jobs = jobs if jobs > 0 else (os.cpu_count() or 1)
    simulate_all = _Evaluator(spec, exps, jobs)
    names = [p.name for p in spec.free]
    lo = np.array([p.to_phi(p.lower) for p in spec.free])
    hi = np.array([p.to_phi(p.upper) for p in spec.free])
    best = {"cost": np.inf, "phi": None}
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    nfev = [0]

    def values_of(phi):
        v = dict(spec.fixed)
        v.update({p.name: p.from_phi(x) for p, x in zip(spec.free, phi, strict=True)})
        return v

    def evaluate(phi):
        key = np.asarray(phi).tobytes()
        if key in cache:
            return cache[key]
        if time.perf_counter() - t_start > spec.time_budget:
            raise _BudgetError()
        vals = values_of(phi)
        theta = np.array([vals[n] for n in names])
        dtheta = np.array([p.from_phi(x) if p.transform == "log" else 1.0
                           for p, x in zip(spec.free, phi, strict=True)])
        res, jac, ys = [], [], []
        failed = None
        for pe, out in zip(exps, simulate_all(names, vals, solver), strict=True):
            if isinstance(out, Exception):
                failed = f"{pe.exp.name}: {str(out).splitlines()[-1][:200]}"
                break
            y, J = out
            ys.append(y)
            r = (y - pe.y)[pe.sel]
            Jr = (J * dtheta)[pe.sel]
            r = r - r.mean()  # displacement offset eliminated (variable projection)
            Jr = Jr - Jr.mean(axis=0)
            s = math.sqrt(pe.spec.weight / r.size) / pe.sigma
            res.append(r * s)
            jac.append(Jr * s)
        if failed is not None:  # reject the step, not the fit
            n = sum(int(pe.sel.sum()) for pe in exps)
            out = (np.full(n, 1e3), np.zeros((n, len(names))), None)
            if progress:
                print(f"  integrator failed at a trial point ({failed}); step rejected")
            cache[key] = out
            return out
        for i, p in enumerate(spec.free):  # Gaussian priors as extra residuals
            if p.name in spec.priors:
                m, sd = spec.priors[p.name]
                res.append(np.array([(theta[i] - m) / sd]))
                row = np.zeros((1, len(names)))
                row[0, i] = dtheta[i] / sd
                jac.append(row)
        r, J = np.concatenate(res), np.vstack(jac)
        cost = 0.5 * float(r @ r)
        nfev[0] += 1
        if cost < best["cost"]:
            best.update(cost=cost, phi=np.array(phi, dtype=float))
        if progress:
            print(f"  eval {nfev[0]:3d}  cost {cost:12.6g}  worst |r| {np.abs(r).max():9.3g}  "
                  + "  ".join(f"{n}={vals[n]:.4g}" for n in names), flush=True)
        cache[key] = (r, J, ys)
        return r, J, ys

    starts = [np.array([p.to_phi(p.guess) for p in spec.free])]
    if spec.multistart > 0:
        from scipy.stats import qmc

        lhs = qmc.LatinHypercube(d=len(names), seed=spec.seed).random(spec.multistart)
        starts += [lo + (hi - lo) * (0.05 + 0.9 * u) for u in lhs]
    # stopping tolerances match the integration error: the cost carries ~1e-3 relative noise
    # from IDAS's adaptive steps (rtol 1e-5), so with ftol/xtol 1e-6 the solver kept stepping
    # in place for 9 more evaluations; xtol 3e-4 in the log space is far below every relative
    # standard error of the default fit (1-8 %)
    status = "converged"
    for k, x0 in enumerate(starts):
        if progress and len(starts) > 1:
            print(f" start {k + 1}/{len(starts)}")
        try:
            sol = least_squares(lambda p: evaluate(p)[0], x0, jac=lambda p: evaluate(p)[1],
                                bounds=(lo, hi), method="trf", x_scale="jac",
                                max_nfev=spec.max_nfev, xtol=3e-4, ftol=1e-4, gtol=1e-8)
            if sol.status == 0:
                status = "stopped at max_nfev"
        except _BudgetError:
            status = "stopped at the time budget (best point kept)"
            break
        except KeyboardInterrupt:
            status = "interrupted (best point kept)"
            break
    try:
        phi = best["phi"]
        if phi is None:
            raise RuntimeError("no trial point could be simulated; see the messages above")
        r, J, ys = evaluate(phi)
        result = _summarise(spec, exps, names, phi, r, J, ys, best["cost"], nfev[0],
                            time.perf_counter() - t_start, status)
        if spec.validation:
            result.validation = validate(spec, result.estimate, solver)
            result.warnings += [v["warning"] for v in result.validation if v.get("warning")]
            result.wall_s = time.perf_counter() - t_start
        if spec.profile > 0 and not status.startswith(("interrupted", "stopped at the time")):
            saved = dict(best)
            try:
                result.profile = _profiles(spec, result, phi, r.size, evaluate, lo, hi,
                                           progress)
            except (_BudgetError, KeyboardInterrupt):
                result.warnings.append("profile likelihood stopped (time budget or Ctrl-C)")
            best.update(saved)
            result.wall_s = time.perf_counter() - t_start
    finally:
        simulate_all.close()
    return result


def validate(spec: FitSpec, estimate: dict[str, float],
             solver: SolverOptions | None = None) -> list[dict]:
    """Simulate the ``[[validation]]`` experiments with the fitted parameters (not fitted;
    a drive from a noisy current has its gain fitted, :func:`_validation_gain`): per
    experiment the residual rms over its noise (the displacement offset removed, as in
    the fit), NRMSE, and the measured and predicted displacement per cycle (pumping) or
    peak-to-peak (oscillation). A residual over twice the noise is a warning."""
    solver = solver or SolverOptions()
    vals = dict(spec.fixed)
    vals.update({k: v for k, v in estimate.items() if not k.startswith("drive.gain[")})
    vexps = [prepare(load_experiment(e.path), e) for e in spec.validation]
    models = _models(spec, vexps)
    out = []
    for i, pe in enumerate(vexps):
        try:
            gain, g, g_se, y = _validation_gain(vexps, models, i, vals, solver)
        except RuntimeError as exc:  # the fit stands; say what could not be predicted
            out.append({"name": pe.exp.name, "kind": pe.exp.kind, "freq_hz": pe.exp.freq,
                        "warning": f"validation {pe.exp.name} could not be simulated "
                                   f"({str(exc).splitlines()[-1][:200]})"})
            continue
        off = float(np.mean((pe.y - y)[pe.sel]))
        ysim = y + off
        resid = (ysim - pe.y)[pe.sel]
        rms = float(np.sqrt(np.mean(resid**2)))
        row = {"name": pe.exp.name, "file": str(pe.exp.csv), "sha256": pe.exp.sha256,
               "kind": pe.exp.kind, "freq_hz": pe.exp.freq, "samples": int(pe.sel.sum()),
               "noise_um": pe.sigma, "rms_um": rms, "rms_over_noise": rms / pe.sigma,
               "nrmse": rms / max(float(np.ptp(pe.y[pe.sel])), 1e-12),
               "drive": pe.spec.drive, "drive_gain": g, "drive_gain_se": g_se,
               "t": pe.t.tolist(), "measured": pe.y.tolist(), "predicted": ysim.tolist()}
        if pe.exp.kind == "pumping":
            row["dx_per_cycle_measured_um"] = float(np.mean(
                displacement_per_cycle(pe.t, pe.y, pe.exp.freq)[1:]))
            row["dx_per_cycle_predicted_um"] = float(np.mean(
                displacement_per_cycle(pe.t, ysim, pe.exp.freq)[1:]))
        else:
            tab = comparison_table([dict(freq=pe.exp.freq, t_meas=pe.t, x_meas=pe.y,
                                         t_sim=pe.t, x_sim=ysim)])
            row["table_5_1_5_2"] = {k: float(v) for k, v in tab.iloc[0].items()}
            row["pp_measured_um"] = row["table_5_1_5_2"]["pp_measured"]
            row["pp_predicted_um"] = row["table_5_1_5_2"]["pp_simulated"]
        if rms > 2 * pe.sigma:
            row["warning"] = (f"validation {pe.exp.name} is predicted {rms / pe.sigma:.1f}x "
                              "its noise: the identified model does not carry over to it")
        out.append(row)
    return out


def _validation_gain(vexps, models, i: int, vals: dict[str, float], solver: SolverOptions
                     ) -> tuple[str, float, float, np.ndarray]:
    """A validation test's drive is its input, not part of the identified model: where it
    comes from a noisy current, its gain is fitted to the test (the physical parameters held
    at the estimate; prior 1 +- the level's relative standard error; Gauss-Newton until the
    step is below a tenth of the gain's standard error, at most four simulations). Returns
    the gain's name, value and standard error (1, 0 where not fitted) and the trace there."""
    pe = vexps[i]
    gain = drive_gain_name(pe.spec.path)
    est = pe.spec.drive_estimate
    sd = est.relative_se if est is not None else 0.0
    g, se = 1.0, 0.0
    for k in range(4):
        y, J = _evaluate_experiment(vexps, models, i, [gain], {**vals, gain: g}, solver)
        if sd <= 0:
            break
        r = (y - pe.y)[pe.sel]
        r = r - r.mean()
        Jg = J[pe.sel, 0] - J[pe.sel, 0].mean()
        den = float(Jg @ Jg) / pe.sigma**2 + 1.0 / sd**2
        step = (float(Jg @ r) / pe.sigma**2 + (g - 1.0) / sd**2) / den
        se = 1.0 / math.sqrt(den)
        if abs(step) < 0.1 * se or k == 3:  # the trace at g is the prediction
            break
        g -= step
    return gain, g, se, y


def _profiles(spec, result, phi, n_res, evaluate, lo, hi, progress) -> dict[str, dict]:
    """Profile likelihood of the ``spec.profile`` worst-determined parameters.

    Each is fixed at 0.8 and 1.6 times its Gauss-Newton 95 % half-width either side of the
    estimate (in the fitted, transformed space) while the others are re-fitted from the
    neighbouring point; the interval is where the cost has risen by ``1.92 s^2`` (the 95 %
    point of chi-square with one degree of freedom, on the fit's scale ``s^2``), from a
    quadratic through the estimate and the two points on each side. Where the two intervals
    differ the problem is not linear over the Gauss-Newton interval and the profile is the
    one to trust.
    """
    p = len(phi)
    s2 = 2 * result.cost / max(n_res - p, 1)
    se_phi = np.array([result.std_error[f.name] / result.estimate[f.name]
                       if f.transform == "log" else result.std_error[f.name]
                       for f in spec.free])
    order = [int(i) for i in np.argsort(-se_phi)[:spec.profile]]
    out = {}
    for k in order:
        fp = spec.free[k]
        others = [j for j in range(p) if j != k]
        half = 1.96 * se_phi[k]
        rows = [(0.0, 0.0)]
        bounds_hit = False
        for sgn in (-1.0, 1.0):
            q = phi[others].copy()
            for m in (0.8, 1.6):
                x_k = float(np.clip(phi[k] + sgn * m * half, lo[k], hi[k]))
                bounds_hit |= x_k in (lo[k], hi[k])

                def full(qq, x_k=x_k, k=k, others=others):
                    v = np.empty(p)
                    v[k], v[others] = x_k, qq
                    return v

                if others:
                    sol = least_squares(lambda qq: evaluate(full(qq))[0], q,
                                        jac=lambda qq, o=others: evaluate(full(qq))[1][:, o],
                                        bounds=(lo[others], hi[others]), method="trf",
                                        x_scale="jac", max_nfev=6, xtol=3e-4, ftol=1e-4)
                    q = sol.x
                rr = evaluate(full(q))[0]
                rows.append((x_k - phi[k], 0.5 * float(rr @ rr) - result.cost))
                if progress:
                    print(f"  profile {fp.name}: {fp.from_phi(x_k):.5g} -> cost "
                          f"+{rows[-1][1]:.4g} (95 % at +{1.92 * s2:.4g})", flush=True)
        rows.sort()
        d = np.array([r_[0] for r_ in rows])
        c = np.array([r_[1] for r_ in rows])
        target = 1.92 * s2
        ends = []
        for side in (d < 0, d > 0):
            dd, cc = np.append(d[side], 0.0), np.append(c[side], 0.0)
            a, b, c0 = np.polyfit(dd, cc, 2)
            roots = np.roots([a, b, c0 - target])
            roots = roots[np.isreal(roots)].real
            roots = roots[np.sign(roots) == np.sign(dd[0])] if roots.size else roots
            ends.append(float(roots[np.argmin(np.abs(roots))]) if roots.size
                        else float(np.sign(dd[0]) * np.inf))
        lo_v, hi_v = (fp.from_phi(min(max(phi[k] + e, -700.0), 700.0)) if np.isfinite(e)
                      else (0.0 if e < 0 and fp.transform == "log" else
                            float(np.sign(e) * np.inf)) for e in ends)
        out[fp.name] = {"interval95": [lo_v, hi_v],
                        "gauss_newton95": list(result.interval95[fp.name]),
                        "values": [fp.from_phi(phi[k] + x) for x in d],
                        "delta_cost": c.tolist(), "threshold": target,
                        "at_bound": bool(bounds_hit)}
    return out


@dataclass(frozen=True)
class LackOfFit:
    """How far one experiment's residual is from the noise the fit assumes."""

    name: str
    samples: int
    ratio: float  # residual rms over the trace's noise level (1 where the model explains it)
    lag1: float  # lag-1 autocorrelation of the residual on the fit's grid
    variance: float  # mean squared weighted residual (the block's share of the covariance)
    inflation: float  # (1 + rho) / (1 - rho): samples per independent sample (AR(1))


COVARIANCE_METHOD = ("sandwich: each experiment's Jacobian block weighted by its own "
                     "residual variance and inflated by its AR(1) effective sample size "
                     "(1 + rho) / (1 - rho), rho the residual's lag-1 autocorrelation "
                     "(at most 0.95)")


def lack_of_fit(exps: list[PreparedExperiment], r: np.ndarray, J: np.ndarray
                ) -> list[LackOfFit]:
    """Per experiment (rows of ``r`` in order): residual rms over the noise level, the
    residual's lag-1 autocorrelation, and its share of the covariance.

    White residuals at the noise level give a ratio near 1 and ``rho`` near 0; a model or an
    input that does not explain the trace leaves a residual larger than the noise and
    correlated from sample to sample, and then each sample carries less than one sample's
    information: the covariance of :func:`fit` counts ``n (1 - rho)/(1 + rho)`` of them.
    """
    out, k = [], 0
    for pe in exps:
        m = int(pe.sel.sum())
        rb = r[k:k + m]
        k += m
        scale = math.sqrt(pe.spec.weight / m)  # r = scale (y - y_meas) / sigma
        ratio = float(np.sqrt(np.mean(rb**2)) / scale)
        rc = rb - rb.mean()
        rho = float(rc[1:] @ rc[:-1] / (rc @ rc)) if m > 2 and rc @ rc > 0 else 0.0
        rho_c = min(max(rho, 0.0), 0.95)
        out.append(LackOfFit(pe.exp.name, m, ratio, rho, float(np.mean(rb**2)),
                             (1 + rho_c) / (1 - rho_c)))
    return out


def _summarise(spec, exps, names, phi, r, J, ys, cost, nfev, wall, status):
    n, p = J.shape
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    warn = []
    tol = S[0] * 1e-8 if S.size else 0
    Sinv = np.where(S > tol, 1.0 / np.where(S > 0, S, 1), 0.0)
    bread = (Vt.T * Sinv**2) @ Vt  # (J^T J)^-1
    fit_rows = lack_of_fit(exps, r, J)
    dof = n / max(n - p, 1)
    meat = sum(dof * f.variance * f.inflation * (Jb.T @ Jb) for f, Jb in
               zip(fit_rows, np.split(J[:sum(f.samples for f in fit_rows)],
                                      np.cumsum([f.samples for f in fit_rows])[:-1]),
                   strict=True))
    J_prior = J[sum(f.samples for f in fit_rows):]
    meat = meat + J_prior.T @ J_prior  # a prior's residual has unit variance by design
    cov_phi = bread @ meat @ bread
    for f in fit_rows:
        if f.ratio > 1.5:
            warn.append(f"the model or its inputs do not explain {f.name}: residual "
                        f"{f.ratio:.1f}x the noise (lag-1 autocorrelation {f.lag1:.2f}); "
                        "the intervals assume they do")
    se_phi = np.sqrt(np.maximum(np.diag(cov_phi), 0))
    d = np.where(se_phi > 0, se_phi, 1)
    corr = cov_phi / np.outer(d, d)
    est, se, ci = {}, {}, {}
    for i, fp in enumerate(spec.free):
        v = fp.from_phi(phi[i])
        est[fp.name] = v
        if fp.transform == "log":
            se[fp.name] = v * se_phi[i]
            # an unidentified parameter has a huge log-space error: its interval is [0, inf)
            ci[fp.name] = (math.exp(max(phi[i] - 1.96 * se_phi[i], -700.0)),
                           math.exp(min(phi[i] + 1.96 * se_phi[i], 700.0)))
        else:
            se[fp.name] = se_phi[i]
            ci[fp.name] = (v - 1.96 * se_phi[i], v + 1.96 * se_phi[i])
    # what the data alone can separate: the data rows and the physical parameters (a drive
    # gain is held by its prior by design, and prior rows would set the scale)
    phys = [j for j, nm in enumerate(names) if not nm.startswith("drive.gain[")]
    n_data = sum(f.samples for f in fit_rows)
    _, S, Vt = np.linalg.svd(J[:n_data][:, phys], full_matrices=False)
    if S.size and S[-1] < 1e-3 * S[0]:
        for k in np.flatnonzero(S < 1e-3 * S[0]):
            v = np.zeros(len(names))
            v[phys] = Vt[k]
            top = np.argsort(-np.abs(v))[:3]
            combo = " ".join(f"{v[j]:+.2f}*{'log ' if spec.free[j].transform == 'log' else ''}"
                             f"{names[j]}" for j in top if abs(v[j]) > 0.1)
            warn.append(f"the data cannot separate the combination {combo} "
                        f"(singular value {S[k] / S[0]:.2g} of the largest): those "
                        "parameters are not identified one by one; their intervals are "
                        "not to be trusted")
    for i, nme in enumerate(names):
        if spec.free[i].transform == "log" and se_phi[i] > 0.5:
            warn.append(f"{nme} is poorly determined (relative standard error "
                        f"{se_phi[i] * 100:.0f} %)")
        if abs(phi[i] - spec.free[i].to_phi(spec.free[i].lower)) < 1e-6 or \
                abs(phi[i] - spec.free[i].to_phi(spec.free[i].upper)) < 1e-6:
            warn.append(f"{nme} is at a bound ({est[nme]:.4g}); its interval is not valid")
    # per-experiment metrics and traces at the estimate
    exp_rows, traces = [], []
    for pe, y in zip(exps, ys, strict=True):
        off = float(np.mean((pe.y - y)[pe.sel]))
        ysim = y + off
        resid = (ysim - pe.y)[pe.sel]
        lof = next(f for f in fit_rows if f.name == pe.exp.name)
        row = {"name": pe.exp.name, "file": str(pe.exp.csv), "sha256": pe.exp.sha256,
               "kind": pe.exp.kind, "freq_hz": pe.exp.freq, "samples": int(pe.sel.sum()),
               "noise_um": pe.sigma, "offset_um": off,
               "rms_um": float(np.sqrt(np.mean(resid**2))),
               "nrmse": float(np.sqrt(np.mean(resid**2)) / max(np.ptp(pe.y[pe.sel]), 1e-12)),
               "rms_over_noise": lof.ratio, "residual_lag1": lof.lag1,
               "variance_factor": lof.ratio**2 * lof.inflation,
               "drive": {"source": pe.spec.drive, "gain_sd": pe.spec.drive_gain_sd,
                         "estimate": asdict(pe.spec.drive_estimate)
                         if pe.spec.drive_estimate is not None else None}}
        if pe.exp.kind == "oscillation":
            tab = comparison_table([dict(freq=pe.exp.freq, t_meas=pe.t, x_meas=pe.y,
                                         t_sim=pe.t, x_sim=ysim)])
            row["table_5_1_5_2"] = {k: float(v) for k, v in tab.iloc[0].items()}
        exp_rows.append(row)
        traces.append({"name": pe.exp.name, "t": pe.t.tolist(), "measured": pe.y.tolist(),
                       "fitted": ysim.tolist()})
    return FitResult(spec=spec, names=names, estimate=est, std_error=se, interval95=ci,
                     correlation=corr, singular_values=S / S[0] if S.size else S,
                     warnings=warn, cost=cost, nfev=nfev, wall_s=wall, status=status,
                     experiments=exp_rows, traces=traces)


# ------------------------------------------------------------------------------ results


def write_result(result: FitResult, out_dir: str | Path) -> Path:
    """``result.json`` (atomically) with everything needed to reproduce and judge the fit."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    doc = {
        "pzh_version": __version__,
        "spec": spec.raw, "spec_file": str(spec.source) if spec.source else None,
        "spec_sha256": hashlib.sha256(spec.source.read_bytes()).hexdigest()
        if spec.source else None,
        "rig": spec.rig,
        "status": result.status, "cost": result.cost, "evaluations": result.nfev,
        "wall_s": result.wall_s,
        "parameters": {n: {"estimate": result.estimate[n], "std_error": result.std_error[n],
                           "interval95": list(result.interval95[n])} for n in result.names},
        "fixed": spec.fixed,
        "correlation": {"names": result.names, "matrix": result.correlation.tolist()},
        "singular_values_scaled": result.singular_values.tolist(),
        "profile": result.profile,
        "warnings": result.warnings,
        "covariance": COVARIANCE_METHOD,
        "experiments": result.experiments,
        "validation": [{k: v for k, v in row.items() if k not in ("t", "measured", "predicted")}
                       for row in result.validation],
        "traces": result.traces,
    }
    return write_text(out / "result.json", json.dumps(doc, indent=1))


def write_report(result_json: str | Path) -> Path:
    """Markdown report with figures (measured vs fitted, residuals, parameters)."""
    from pzh.plots import subplots

    path = Path(result_json)
    doc = json.loads(path.read_text())
    out = path.parent
    figs = []
    for k, tr in enumerate(doc["traces"]):
        t, m, f = (np.array(tr[x]) for x in ("t", "measured", "fitted"))
        fig, (a, b) = subplots(2, 1, sharex=True, figsize=(8, 5),
                                   gridspec_kw={"height_ratios": [3, 1]})
        a.plot(t, m, ".", ms=2, color="0.5", label="measured")
        a.plot(t, f, "-", color="C0", lw=1.2, label="fitted")
        a.set_ylabel("x_c [um]")
        a.legend(loc="best")
        a.set_title(tr["name"], fontsize=10)
        b.plot(t, m - f, ".", ms=2, color="C3")
        sigma = next((e["noise_um"] for e in doc["experiments"] if e["name"] == tr["name"]),
                     None)
        if sigma:
            b.axhspan(-2 * sigma, 2 * sigma, color="0.85", zorder=0,
                      label="+-2 x noise level")
            b.legend(loc="upper right", fontsize=8)
        b.set_ylabel("residual [um]")
        b.set_xlabel("time [s]")
        for ax in (a, b):
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        name = f"trace_{k}.png"
        save_figure(fig, out / name, dpi=110)
        figs.append((tr["name"], name))
    lines = [f"# Fit report: {doc['spec'].get('fit', {}).get('name', '')}", "",
             f"pzh {doc['pzh_version']}, rig `{doc['rig']}`, status: {doc['status']}, "
             f"{doc['evaluations']} evaluations, {doc['wall_s']:.1f} s, cost {doc['cost']:.6g}",
             "", "## Parameters", "",
             "| parameter | estimate | std error | 95 % interval |", "|---|---|---|---|"]
    for n, v in doc["parameters"].items():
        lo, hi = v["interval95"]
        lines.append(f"| `{n}` | {v['estimate']:.5g} | {v['std_error']:.3g} | "
                     f"[{lo:.5g}, {hi:.5g}] |")
    if doc["fixed"]:
        lines += ["", "Held fixed: " + ", ".join(f"`{k}` = {v:g}"
                                                  for k, v in doc["fixed"].items())]
    if doc.get("profile"):
        lines += ["", "Profile likelihood (the others re-fitted at each fixed value; trust it "
                  "over the Gauss-Newton interval where they differ):", "",
                  "| parameter | profile 95 % | Gauss-Newton 95 % |", "|---|---|---|"]
        for n, pr in doc["profile"].items():
            (a, b), (c, d) = pr["interval95"], pr["gauss_newton95"]
            lines.append(f"| `{n}` | [{a:.5g}, {b:.5g}] | [{c:.5g}, {d:.5g}] |")
    lines += ["", "## Identifiability", "",
              "Singular values of the scaled sensitivity matrix, data rows and physical "
              "parameters (relative to the largest): "
              + ", ".join(f"{s:.3g}" for s in doc["singular_values_scaled"])]
    names = doc["correlation"]["names"]
    C = np.array(doc["correlation"]["matrix"])
    lines += ["", "| correlation | " + " | ".join(f"`{n}`" for n in names) + " |",
              "|---" * (len(names) + 1) + "|"]
    for i, n in enumerate(names):
        lines.append(f"| `{n}` | " + " | ".join(f"{C[i, j]:+.2f}" for j in range(len(names)))
                     + " |")
    lines += ["", "## Warnings", ""] + ([f"- {w}" for w in doc["warnings"]] or ["- none"])
    lines += ["", "## Experiments", "",
              "| experiment | kind | f [Hz] | samples | noise [um] | rms [um] | rms / noise "
              "| lag-1 | NRMSE |",
              "|---|---|---|---|---|---|---|---|---|"]
    for e in doc["experiments"]:
        lines.append(f"| {e['name']} | {e['kind']} | {e['freq_hz']:g} | {e['samples']} | "
                     f"{e['noise_um']:.3g} | {e['rms_um']:.3g} | "
                     f"{e.get('rms_over_noise', float('nan')):.2f} | "
                     f"{e.get('residual_lag1', float('nan')):+.2f} | {e['nrmse']:.4f} |")
    lines += ["", f"Covariance: {doc.get('covariance', 'Gauss-Newton')}."]
    osc = [e for e in doc["experiments"] if "table_5_1_5_2" in e]
    if osc:
        lines += ["", "Oscillation tests in the layout of tables 5.1 and 5.2 "
                  "(fitted/measured - 1, %):", "",
                  "| experiment | f | 3f | 5f | 2f | p-p measured [um] | p-p fitted [um] | p-p % |",
                  "|---|---|---|---|---|---|---|---|"]
        for e in osc:
            t = e["table_5_1_5_2"]
            lines.append(f"| {e['name']} | {t['fund_pct']:+.2f} | {t['h3_pct']:+.2f} | "
                         f"{t['h5_pct']:+.2f} | {t['h2_pct']:+.2f} | {t['pp_measured']:.2f} | "
                         f"{t['pp_simulated']:.2f} | {t['pp_pct']:+.2f} |")
    if doc.get("validation"):
        lines += ["", "## Validation (simulated with the fitted parameters, not fitted)", "",
                  "| experiment | kind | f [Hz] | drive gain | noise [um] | rms [um] | "
                  "rms / noise | measured | predicted |", "|---|---|---|---|---|---|---|---|---|"]
        for v in doc["validation"]:
            if "rms_um" not in v:  # could not be simulated: in the warnings
                continue
            unit = "um/cycle" if v["kind"] == "pumping" else "um p-p"
            meas = v.get("dx_per_cycle_measured_um", v.get("pp_measured_um"))
            pred = v.get("dx_per_cycle_predicted_um", v.get("pp_predicted_um"))
            lines.append(f"| {v['name']} | {v['kind']} | {v['freq_hz']:g} | "
                         f"{v['drive_gain']:.4f} +- {v['drive_gain_se']:.2g} | "
                         f"{v['noise_um']:.3g} | {v['rms_um']:.3g} | {v['rms_over_noise']:.2f} "
                         f"| {meas:.2f} {unit} | {pred:.2f} {unit} |")
    lines += ["", "## Traces", ""] + [f"![{n}]({f})" for n, f in figs]
    rep = out / "report.md"
    write_text(rep, "\n".join(lines) + "\n")
    return rep
