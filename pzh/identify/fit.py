"""The fit: weighted least squares over every experiment at once, its statistics (sandwich
covariance, lack of fit, identifiability, profiles) and the validation experiments.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from pzh.identify import summaries
from pzh.identify.experiments import (
    PreparedExperiment,
    _evaluate_experiment,
    _load_experiments,
    _models,
    _prepared,
    compare,
    drive_names,
    prepare,
)
from pzh.identify.plausibility import plausibility
from pzh.identify.records import (
    DriveRecord,
    ExperimentRecord,
    FitSummary,
    ProfileRecord,
    SummaryRecord,
    TargetRecord,
    TraceRecord,
    ValidationFailure,
    ValidationRecord,
)
from pzh.identify.spec import LAG_NAME, FitSpec, FreeParameter, drive_gain_name
from pzh.io import load_experiment
from pzh.metrics import displacement_per_cycle
from pzh.parameters import DriveParameter, is_drive_parameter
from pzh.simulate import SolverOptions
from pzh.valves import TIMING_PARAMS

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


_DASK_WORKER: dict[str, tuple] = {}
"""In a dask worker: the prepared experiments and models of each fit it has served, by the
fit's key (a worker process may serve more than one fit in its life)."""


def _dask_evaluate(key: str, spec: FitSpec, i: int, names: list[str], vals: dict[str, float],
                   solver: SolverOptions) -> tuple[tuple[np.ndarray, np.ndarray], float]:
    """:func:`_worker_evaluate` on a dask worker, its experiments and models built at the
    first task of fit ``key`` and kept for the rest (``spec`` arrives once per worker: it is
    scattered, and dask resolves it to the worker's copy)."""
    t0 = time.perf_counter()
    if key not in _DASK_WORKER:
        import warnings

        with warnings.catch_warnings():  # (the coordinator has shown the load's warnings)
            warnings.simplefilter("ignore")
            _DASK_WORKER[key] = _load_experiments(spec)
    exps, models = _DASK_WORKER[key]
    out = _evaluate_experiment(exps, models, i, names, vals, solver)
    return out, time.perf_counter() - t0


class _Evaluator:
    """Simulates every experiment with sensitivities, in this process, in ``jobs`` worker
    processes, or on the workers of a dask scheduler at ``scheduler`` (each builds its
    models once; experiments are independent, so they run in parallel and come back in
    order). The longest experiments of the last evaluation are submitted first, so that the
    short ones fill the gaps (longest-processing-time order)."""

    def __init__(self, spec: FitSpec, exps, jobs: int, scheduler: str | None = None) -> None:
        self.exps, self.models = exps, {}
        self.seconds = [0.0] * len(exps)
        self.pool = None
        self.client = None
        if scheduler is not None:
            import uuid

            from dask.distributed import Client

            self.client = Client(scheduler, timeout="10s")
            self.key = f"pzh-fit-{uuid.uuid4().hex[:12]}"
            self.spec_future = self.client.scatter(spec, broadcast=True, hash=False)
        elif not (jobs > 1 and len(exps) > 1):
            self.models = _models(spec, exps)  # workers build their own otherwise
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(max_workers=min(jobs, len(exps)),
                                            mp_context=mp.get_context("spawn"),
                                            initializer=_worker_init, initargs=(spec,))

    def __call__(self, names, vals, solver, only: list[int] | None = None
                 ) -> list[tuple[np.ndarray, np.ndarray] | Exception]:
        """``(y, J)`` per experiment (those of ``only``, default all, in that order), or the
        exception its integration raised."""
        out: list = []
        which = list(range(len(self.exps))) if only is None else list(only)
        if self.client is not None:
            return self._on_dask(names, vals, solver, which)
        if self.pool is None:
            for i in which:
                try:
                    out.append(_evaluate_experiment(self.exps, self.models, i, names, vals,
                                                    solver))
                except RuntimeError as exc:
                    out.append(exc)
            return out
        from concurrent.futures.process import BrokenProcessPool

        try:
            order = sorted(which, key=lambda i: -self.seconds[i])
            futs = {i: self.pool.submit(_worker_evaluate, i, names, vals, solver)
                    for i in order}
            for i in which:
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

    def _on_dask(self, names, vals, solver, which: list[int]) -> list:
        order = sorted(which, key=lambda i: -self.seconds[i])
        futs = {i: self.client.submit(_dask_evaluate, self.key, self.spec_future, i, names,
                                      vals, solver, pure=False) for i in order}
        out: list = []
        for i in which:
            try:
                result, self.seconds[i] = futs[i].result()
                out.append(result)
            except RuntimeError as exc:
                out.append(exc)
        return out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)
        if self.client is not None:
            self.client.close()



@dataclass
class FitResult:
    spec: FitSpec
    names: list[str]
    estimate: dict[str, float]
    std_error: dict[str, float]
    interval95: dict[str, tuple[float, float]]
    """Gauss-Newton 95 % intervals, cut at the parameters' bounds."""
    correlation: np.ndarray
    singular_values: np.ndarray
    warnings: list[str]
    cost: float
    nfev: int
    wall_s: float
    status: str
    experiments: list[ExperimentRecord]
    """Per fitted experiment at the estimate: the comparison with its record, the residual
    against the noise, and where its drive came from."""
    traces: list[TraceRecord]
    """Per fitted experiment: measured and fitted x_c on the fit's grid."""
    profile: list[ProfileRecord] = field(default_factory=list)
    """The profile likelihood of the ``solver.profile`` worst-determined parameters."""
    validation: list[ValidationRecord | ValidationFailure] = field(default_factory=list)
    """Per ``[[validation]]`` experiment: its prediction with the fitted parameters."""
    summaries: list[SummaryRecord] = field(default_factory=list)
    """Per tabulated test: every target with its value, sd, the fitted metric and z."""
    plausibility: list[str] = field(default_factory=list)
    """What is unphysical or suspect at the estimate (:mod:`pzh.identify.plausibility`)."""
    interval_method: dict[str, str] = field(default_factory=dict)
    """How each interval was found and whether it can be trusted: ``"gauss-newton"``,
    ``"gauss-newton, cut at a bound"``, ``"gauss-newton, poorly determined"`` (a relative
    standard error above 50 %), ``"at a bound: not determined"``, ``"not determined: no test
    depends on it"`` or, for the amplifier's lag, ``"at zero: no lag found"``."""

    def summary_record(self) -> FitSummary:
        """The summary as a record (what :meth:`summary` prints)."""
        return FitSummary(
            self.status, self.cost, self.nfev, self.wall_s, tuple(self.names),
            tuple(self.estimate[n] for n in self.names),
            tuple(self.std_error[n] for n in self.names),
            tuple(tuple(self.interval95[n]) for n in self.names), tuple(self.profile),
            tuple(self.interval_method.get(n, "gauss-newton") for n in self.names),
            tuple(self.warnings), tuple(self.plausibility), tuple(self.experiments),
            tuple(self.summaries), tuple(self.validation))

    def summary(self) -> str:
        """What ``pzh fit`` prints at its end and the report opens with
        (:class:`~pzh.identify.records.FitSummary`)."""
        return self.summary_record().text()

    def table(self) -> str:
        """The parameter table alone: estimate, standard error, 95 % interval."""
        return self.summary_record().table()


AT_BOUND = 1e-4
"""An estimate within this share of its parameter's range (in the fitted space: log for a
log transform) of a bound is at that bound: the optimiser stopped there, so the Gauss-Newton
interval around it means nothing."""


def at_bound(fp: FreeParameter, phi: float) -> bool:
    """Whether the fitted value ``phi`` (in the fitted space) sits at one of ``fp``'s bounds
    (:data:`AT_BOUND`)."""
    lo, hi = fp.to_phi(fp.lower), fp.to_phi(fp.upper)
    near = max(AT_BOUND * (hi - lo), 1e-6)
    return abs(phi - lo) < near or abs(phi - hi) < near


class _BudgetError(Exception):
    pass


class _ConvergedError(Exception):
    """The Gauss-Newton step left at the best point is below :data:`STEP_SE` of every
    standard error: the fit stops there."""


STEP_SE = 0.1
"""A fit stops where the Gauss-Newton step from its best point moves no free parameter, nor
any combination of them, by more than this share of its standard error (components that a
bound stops left aside; :func:`gauss_newton_step_over_se`): further evaluations would chase
the integration's noise in the cost (about 1e-3 relative, IDAS's adaptive steps), not the
estimate. The validation gain stops by the same rule."""


def gauss_newton_step_over_se(r: np.ndarray, J: np.ndarray, phi: np.ndarray,
                              lo: np.ndarray, hi: np.ndarray,
                              row_variance: np.ndarray) -> float:
    """The length of the Gauss-Newton step ``-(J'J)^+ J'r`` at ``phi`` in standard errors:
    ``sqrt(step' C^+ step)`` with ``C = (J'J)^+ J' V J (J'J)^+`` the covariance with white
    residuals at the noise (``V`` the rows' variances), the largest ``|a' step| / se(a'
    theta)`` over every combination ``a`` of the parameters, so also along a valley of
    correlated ones; components that a bound stops are left out. Columns are scaled to unit
    norm first (the length does not depend on the scaling; the pseudo-inverse's cut then
    does not either)."""
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    Js = J / norms
    bread = np.linalg.pinv(Js.T @ Js)
    step = -bread @ (Js.T @ r)
    step[((phi - lo < 1e-9) & (step * norms < 0)) | ((hi - phi < 1e-9) & (step * norms > 0))] = 0
    cov = bread @ ((Js * row_variance[:, None]).T @ Js) @ bread
    return float(np.sqrt(max(float(step @ np.linalg.pinv(cov) @ step), 0.0)))


@dataclass
class _Point:
    """The weighted residuals of every experiment (priors appended), their Jacobian in the
    transformed parameters, and the simulated traces (None where a simulation failed)."""

    r: np.ndarray
    J: np.ndarray
    ys: list[np.ndarray] | None
    row_variance: np.ndarray | None = None
    """The variance of each row of ``r`` under the noise the fit assumes: a trace's rows are
    scaled to carry their experiment's weight over its samples, ``weight / samples``; a
    tabulated target's and a prior's row 1."""


class _Objective:
    """The fit's residual function of the transformed parameters ``phi``: simulates every
    experiment once per point (residual and Jacobian together, kept for the solver's
    Jacobian call), keeps the best point, counts evaluations and holds the time budget."""

    def __init__(self, spec: FitSpec, exps: list[PreparedExperiment], simulate_all: _Evaluator,
                 solver: SolverOptions, progress: bool, t_start: float,
                 only: list[int] | None = None,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.only = only  # the experiments it fits (default all)
        self.bounds = bounds  # with them, a point whose step is below STEP_SE stops the fit
        exps = exps if only is None else [exps[i] for i in only]
        self.spec, self.exps, self.simulate_all = spec, exps, simulate_all
        self.solver, self.progress, self.t_start = solver, progress, t_start
        self.names = [p.name for p in spec.free]
        self.points: dict[bytes, _Point] = {}
        self.nfev = 0
        self.best_cost, self.best_phi = np.inf, None

    def values(self, phi: np.ndarray) -> dict[str, float]:
        """Every parameter in SI: the held ones and the free ones at ``phi``."""
        v = dict(self.spec.fixed)
        v.update({p.name: p.from_phi(x) for p, x in zip(self.spec.free, phi, strict=True)})
        return v

    def __call__(self, phi: np.ndarray) -> _Point:
        key = np.asarray(phi).tobytes()
        if key in self.points:
            return self.points[key]
        if time.perf_counter() - self.t_start > self.spec.time_budget:
            raise _BudgetError()
        spec, names = self.spec, self.names
        vals = self.values(phi)
        theta = np.array([vals[n] for n in names])
        dtheta = np.array([p.from_phi(x) if p.transform == "log" else 1.0
                           for p, x in zip(spec.free, phi, strict=True)])
        res, jac, ys, tab_r, tab_J, var = [], [], [], [], [], []
        outs = self.simulate_all(names, vals, self.solver, self.only)
        for pe, out in zip(self.exps, outs, strict=True):
            if isinstance(out, Exception):  # reject the step, not the fit
                n = sum(_rows(q) for q in self.exps)
                if self.progress:
                    print(f"  integrator failed at a trial point ({pe.exp.name}: "
                          f"{str(out).splitlines()[-1][:200]}); step rejected")
                self.points[key] = _Point(np.full(n, 1e3), np.zeros((n, len(names))), None)
                return self.points[key]
            y, J = out
            ys.append(y)
            if pe.summary is not None:  # a tabulated test: rows scaled by the stated sd
                m, dm = summaries.metrics(pe.summary, y, J * dtheta)
                value = np.array([tg.value for tg in pe.summary.targets])
                sd = np.array([tg.sd for tg in pe.summary.targets])
                tab_r.append((m - value) / sd)
                tab_J.append(dm / sd[:, None])
                continue
            r = (y - pe.y)[pe.sel]
            Jr = (J * dtheta)[pe.sel]
            r = r - r.mean()  # displacement offset eliminated (variable projection)
            Jr = Jr - Jr.mean(axis=0)
            s = math.sqrt(pe.spec.weight / r.size) / pe.sigma
            res.append(r * s)
            jac.append(Jr * s)
            var.append(np.full(r.size, pe.spec.weight / r.size))
        res += tab_r  # after every trace row, before the priors (_summarise relies on it)
        jac += tab_J
        for i, p in enumerate(spec.free):  # Gaussian priors as extra residuals
            if p.name in spec.priors:
                m, sd = spec.priors[p.name]
                res.append(np.array([(theta[i] - m) / sd]))
                row = np.zeros((1, len(names)))
                row[0, i] = dtheta[i] / sd
                jac.append(row)
        r_all = np.concatenate(res)
        var.append(np.ones(r_all.size - sum(v.size for v in var)))
        point = _Point(r_all, np.vstack(jac), ys, np.concatenate(var))
        cost = 0.5 * float(point.r @ point.r)
        self.nfev += 1
        best = cost < self.best_cost
        if best:
            self.best_cost, self.best_phi = cost, np.array(phi, dtype=float)
        step = gauss_newton_step_over_se(point.r, point.J, np.asarray(phi, float),
                                         *self.bounds, point.row_variance) \
            if self.bounds is not None else math.nan
        if self.progress:
            print(f"  eval {self.nfev:3d}  cost {cost:12.6g}  step {step:8.3g} SE  worst |r| "
                  f"{np.abs(point.r).max():9.3g}  "
                  + "  ".join(f"{n}={vals[n]:.4g}" for n in names), flush=True)
        self.points[key] = point
        if best and step < STEP_SE:
            raise _ConvergedError()
        return point


def fit(spec: FitSpec, solver: SolverOptions | None = None, progress: bool = True,
        jobs: int = 1, scheduler: str | None = None) -> FitResult:
    """Run the fit of ``spec``; interruptible with Ctrl-C (keeps the best point so far).

    The experiments of each evaluation run in this process (``jobs = 1``), in ``jobs``
    worker processes (0: one per core), or with ``scheduler`` (the address of a running
    dask scheduler, e.g. ``tcp://10.0.0.5:8786``) on its workers, each of which loads the
    experiments and builds the models once per fit. The result does not depend on where
    the experiments ran."""
    solver = solver or SolverOptions()
    t_start = time.perf_counter()
    exps = _prepared(spec)
    jobs = jobs if jobs > 0 else (os.cpu_count() or 1)
    simulate_all = _Evaluator(spec, exps, jobs, scheduler)
    lo = np.array([p.to_phi(p.lower) for p in spec.free])
    hi = np.array([p.to_phi(p.upper) for p in spec.free])
    objective = _Objective(spec, exps, simulate_all, solver, progress, t_start,
                           bounds=(lo, hi))
    names = objective.names
    starts = [np.array([p.to_phi(p.guess) for p in spec.free])]
    if spec.multistart > 0:
        from scipy.stats import qmc

        lhs = qmc.LatinHypercube(d=len(names), seed=spec.seed).random(spec.multistart)
        starts += [lo + (hi - lo) * (0.05 + 0.9 * u) for u in lhs]
    # stopping tolerances match the integration error: the cost carries ~1e-3 relative noise
    # from IDAS's adaptive steps (rtol 1e-5); xtol 3e-4 in the log space is far below every
    # relative standard error of the default fit (1-8 %)
    status = "converged"
    staged = _staged_start(spec, exps, simulate_all, solver, progress, t_start, starts[0])
    if staged is not None:
        starts[0], stage_nfev, stage_note = staged
    for k, x0 in enumerate(starts):
        if progress and len(starts) > 1:
            print(f" start {k + 1}/{len(starts)}")
        try:
            sol = _solve(objective, x0, lo, hi, spec.max_nfev)
            if sol.status == 0:
                status = "stopped at max_nfev"
        except _ConvergedError:
            pass  # the best point is the estimate
        except _BudgetError:
            status = "stopped at the time budget (best point kept)"
            break
        except KeyboardInterrupt:
            status = "interrupted (best point kept)"
            break
    try:
        phi = objective.best_phi
        if phi is None:
            if status.startswith("interrupted"):
                raise KeyboardInterrupt  # nothing to keep: the CLI says so in one line
            raise RuntimeError("no trial point could be simulated; see the messages above")
        point = objective(phi)
        result = _summarise(spec, exps, names, phi, point, objective.best_cost,
                            objective.nfev + (staged[1] if staged else 0),
                            time.perf_counter() - t_start, status)
        if staged is not None:
            spec.notes.append(staged[2])
        physical = {k: v for k, v in result.estimate.items() if not is_drive_parameter(k)}
        result.plausibility = plausibility(exps, _models(spec, exps),
                                           {**spec.fixed, **physical}, solver)
        if spec.validation:
            result.validation = validate(spec, result.estimate, solver)
            result.warnings += [v.warning for v in result.validation if v.warning]
            result.wall_s = time.perf_counter() - t_start
        if spec.profile > 0 and not status.startswith(("interrupted", "stopped at the time")):
            objective.bounds = None  # the profiles' re-fits run to their own tolerances
            saved = (objective.best_cost, objective.best_phi)
            try:
                result.profile = _profiles(spec, result, phi, point.r.size, objective, lo, hi,
                                           progress)
            except (_BudgetError, KeyboardInterrupt):
                result.warnings.append("profile likelihood stopped (time budget or Ctrl-C)")
            objective.best_cost, objective.best_phi = saved
            result.wall_s = time.perf_counter() - t_start
    finally:
        simulate_all.close()
    return result


def _solve(objective: _Objective, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           max_nfev: int):
    """The fit's least squares on ``objective`` from ``x0`` (its stopping tolerances:
    :func:`fit`)."""
    return least_squares(lambda p: objective(p).r, x0, jac=lambda p: objective(p).J,
                         bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev,
                         xtol=3e-4, ftol=1e-4, gtol=1e-8)


def _staged_start(spec: FitSpec, exps: list[PreparedExperiment], simulate_all: _Evaluator,
                  solver: SolverOptions, progress: bool, t_start: float, phi0: np.ndarray
                  ) -> tuple[np.ndarray, int, str] | None:
    """``[solver] start = "staged"``: the fixed-valve (one-sided) tests fitted alone from
    ``phi0`` in the parameters they depend on (the model's and their own drives', not the
    valve timing nor the other tests' drives), by the fit's own least squares; the whole
    fit's start, the evaluations it took and a line for the report. None where it does not
    apply (no such test, none with moving valves, or nothing of theirs free).

    Their evaluations cost the modal integrator's, a fraction of a pumping test's, and the
    whole fit then starts near the valley of the air fractions instead of crossing it with
    every test: on the default fit ``identification/lab.toml`` the path from the guess
    spent 17 of its 28 evaluations of all six tests there (docs/identification.md,
    "Speed")."""
    fixed = [i for i, pe in enumerate(exps) if pe.summary is None and
             pe.exp.kind == "oscillation"]
    if spec.start != "staged" or not fixed or len(fixed) == len(exps):
        return None
    own = {n for i in fixed for n in drive_names(exps[i]).values()}
    keep = [k for k, p in enumerate(spec.free) if p.name not in TIMING_PARAMS and
            (not is_drive_parameter(p.name) or p.name in own)]
    if not any(not is_drive_parameter(spec.free[k].name) for k in keep):
        return None
    sub = replace(spec, free=[spec.free[k] for k in keep],
                  fixed={**spec.fixed, **{p.name: p.from_phi(x) for p, x
                                          in zip(spec.free, phi0, strict=True)}})
    lo = np.array([p.to_phi(p.lower) for p in sub.free])
    hi = np.array([p.to_phi(p.upper) for p in sub.free])
    objective = _Objective(sub, exps, simulate_all, solver, progress, t_start, only=fixed,
                           bounds=(lo, hi))
    if progress:
        print(f" staged start: the {len(fixed)} fixed-valve tests in "
              f"{len(keep)} parameters")
    with contextlib.suppress(_BudgetError, _ConvergedError):  # the best point is the start
        _solve(objective, phi0[keep], lo, hi, spec.max_nfev)
    if objective.best_phi is None:
        return None
    phi = np.array(phi0, dtype=float)
    phi[keep] = objective.best_phi
    names = ", ".join(sub.free[k].name for k in range(len(keep))
                      if not is_drive_parameter(sub.free[k].name))
    return phi, objective.nfev, (
        f"staged start: the {len(fixed)} fixed-valve tests fitted first ({names} and their "
        f"drives, {objective.nfev} evaluations of those tests), the whole fit started there")


def validate(spec: FitSpec, estimate: dict[str, float],
             solver: SolverOptions | None = None) -> list[ValidationRecord | ValidationFailure]:
    """Simulate the ``[[validation]]`` experiments with the fitted parameters (not fitted;
    a drive from a noisy current has its gain fitted, :func:`_validation_gain`): per
    experiment the residual rms over its noise (the displacement offset removed, as in
    the fit), NRMSE, and the measured and predicted displacement per cycle (pumping) or
    peak-to-peak (oscillation). A residual over twice the noise is a warning."""
    solver = solver or SolverOptions()
    vals = dict(spec.fixed)
    vals.update({k: v for k, v in estimate.items()
                 if getattr(DriveParameter.parse(k), "kind", None) != "gain"})
    vexps = [prepare(load_experiment(e.path), e) for e in spec.validation]
    models = _models(spec, vexps)
    out: list[ValidationRecord | ValidationFailure] = []
    for i, pe in enumerate(vexps):
        try:
            gain, g, g_se, y = _validation_gain(vexps, models, i, vals, solver)
        except RuntimeError as exc:  # the fit stands; say what could not be predicted
            out.append(ValidationFailure(pe.exp.name, pe.exp.kind, pe.exp.freq,
                                         f"validation {pe.exp.name} could not be simulated "
                                         f"({str(exc).splitlines()[-1][:200]})"))
            continue
        cmp, ysim = compare(pe, y)
        rms = cmp.rms_um
        if pe.exp.kind == "pumping":
            meas, pred = (float(np.mean(displacement_per_cycle(pe.t, v, pe.exp.freq)[1:]))
                          for v in (pe.y, ysim))
        else:
            meas, pred = cmp.table_5_1_5_2.pp_measured, cmp.table_5_1_5_2.pp_simulated
        warning = (f"validation {pe.exp.name} is predicted {rms / pe.sigma:.1f}x its noise: "
                   "the identified model does not carry over to it"
                   if rms > 2 * pe.sigma else None)
        out.append(ValidationRecord(
            **_fields_of(cmp), rms_over_noise=rms / pe.sigma, drive=pe.spec.drive,
            drive_gain=g, drive_gain_se=g_se, measured_um=meas, predicted_um=pred,
            warning=warning, t=pe.t, measured=pe.y, predicted=ysim))
    return out


def _fields_of(record: Any) -> dict[str, Any]:
    """A record's fields by name, nested records kept (unlike ``asdict``)."""
    return {f.name: getattr(record, f.name) for f in fields(record)}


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


def _profiles(spec: FitSpec, result: FitResult, phi: np.ndarray, n_res: int,
              evaluate: _Objective, lo: np.ndarray, hi: np.ndarray, progress: bool
              ) -> list[ProfileRecord]:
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
    out: list[ProfileRecord] = []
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
                    sol = least_squares(lambda qq: evaluate(full(qq)).r, q,
                                        jac=lambda qq, o=others: evaluate(full(qq)).J[:, o],
                                        bounds=(lo[others], hi[others]), method="trf",
                                        x_scale="jac", max_nfev=6, xtol=3e-4, ftol=1e-4)
                    q = sol.x
                rr = evaluate(full(q)).r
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
        out.append(ProfileRecord(fp.name, (lo_v, hi_v), tuple(result.interval95[fp.name]),
                                 tuple(fp.from_phi(phi[k] + x) for x in d),
                                 tuple(c.tolist()), target, bool(bounds_hit)))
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


def _rows(pe: PreparedExperiment) -> int:
    """The residual rows of one test: its fit samples, or its tabulated targets."""
    return len(pe.summary.targets) if pe.summary is not None else int(pe.sel.sum())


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


SHAPE_ALPHA = 0.01
"""The probability that white residuals and a right drive raise a shape warning anywhere in
a fit (over all its tests together: each test is judged at ``SHAPE_ALPHA / tests``)."""


def shape_warnings(rows: list[LackOfFit], estimates: list) -> list[str]:
    """A model that misses a test's shape leaves residuals larger than the noise, or
    correlated from sample to sample at the noise's size; a drive that is not the
    amplifier's leaves a periodic residual in the current (its ``misfit``). A residual over
    1.5x the noise warns; so does a lag-1 autocorrelation above the one-sided bound of
    white noise ``z(1 - a/(2m)) / sqrt(n)`` and a drive misfit above
    :func:`pzh.amplifier.misfit_threshold` at ``a/2``, with ``a`` = :data:`SHAPE_ALPHA`
    over the ``m`` tests of the fit: white residuals and right drives raise neither in any
    test with probability ``1 - a`` (0.163 on 358 samples over five tests)."""
    from scipy.stats import norm

    from pzh.amplifier import misfit_threshold

    out = []
    m = max(len(rows), 1)
    z = float(norm.ppf(1 - SHAPE_ALPHA / (2 * m)))  # half the rate to each of the two checks
    for f in rows:
        bound = z / math.sqrt(max(f.samples, 1))
        if f.ratio > 1.5:
            out.append(f"the model or its inputs do not explain {f.name}: residual "
                       f"{f.ratio:.1f}x the noise (lag-1 autocorrelation {f.lag1:.2f}); "
                       "the intervals assume they do")
        elif f.lag1 > bound:
            out.append(f"{f.name}: the residual is correlated from sample to sample (lag-1 "
                       f"{f.lag1:.2f}, above {bound:.3f}, what white noise passes with "
                       f"{100 * (1 - SHAPE_ALPHA):g} % over the {m} tests): the model or its "
                       "drive misses the trace's shape; the intervals are widened for it, "
                       "the estimates may be biased")
    shown = [e for e in estimates if e is not None and e.misfit_bins > 0]
    for f, e in zip(rows, estimates, strict=True):
        if e is None or not e.misfit_bins or not math.isfinite(e.misfit):
            continue
        thr = misfit_threshold(e.misfit_bins, len(shown), SHAPE_ALPHA / 2)
        if e.misfit > thr:
            out.append(f"{f.name}: the drive estimated from the current leaves a periodic "
                       f"residual (misfit {e.misfit:.2f}, above {thr:.2f}): the amplifier is "
                       "not a square-current source through a first-order lag here; give "
                       "the stack voltage or the charge (drive = \"voltage\" or "
                       "\"recorded\")")
    return out


def _summarise(spec: FitSpec, exps: list[PreparedExperiment], names: list[str],
               phi: np.ndarray, point: _Point, cost: float, nfev: int, wall: float,
               status: str) -> FitResult:
    """The fit's result at ``phi``: estimates, the sandwich covariance and intervals, lack of
    fit and identifiability warnings, and the traces."""
    r, J, ys = point.r, point.J, point.ys
    n, p = J.shape
    # (J^T J)^-1 with the columns scaled to unit norm first, so that the pseudo-inverse's
    # cut does not depend on the parameters' units (a drive delay in seconds has a column
    # 1e5 times a log air fraction's and would cut the physical directions away)
    norm = np.linalg.norm(J, axis=0)
    norm = np.where(norm > 0, norm, 1.0)
    U, S, Vt = np.linalg.svd(J / norm, full_matrices=False)
    warn = []
    tol = S[0] * 1e-8 if S.size else 0
    Sinv = np.where(S > tol, 1.0 / np.where(S > 0, S, 1), 0.0)
    bread = ((Vt.T * Sinv**2) @ Vt) / np.outer(norm, norm)
    fit_rows = lack_of_fit([pe for pe in exps if pe.summary is None], r, J)
    dof = n / max(n - p, 1)
    meat = sum((dof * f.variance * f.inflation * (Jb.T @ Jb) for f, Jb in
                zip(fit_rows, np.split(J[:sum(f.samples for f in fit_rows)],
                                       np.cumsum([f.samples for f in fit_rows])[:-1]),
                    strict=True)), np.zeros((p, p))) if fit_rows else np.zeros((p, p))
    # a tabulated target's and a prior's residual have unit variance by design
    J_prior = J[sum(f.samples for f in fit_rows):]
    meat = meat + J_prior.T @ J_prior
    cov_phi = bread @ meat @ bread
    warn += shape_warnings(fit_rows, [pe.spec.drive_estimate for pe in exps
                                      if pe.summary is None])
    se_phi = np.sqrt(np.maximum(np.diag(cov_phi), 0))
    # a parameter no fitted row depends on: the pseudo-inverse gives it a zero variance, but
    # the data say nothing of it (its prior, if any, alone holds it)
    n_fit = sum(f.samples for f in fit_rows)
    blind = [j for j in range(len(names)) if not np.any(J[:n_fit, j])
             and names[j] not in spec.priors]
    se_phi[blind] = np.inf
    d = np.where((se_phi > 0) & np.isfinite(se_phi), se_phi, 1)
    corr = cov_phi / np.outer(d, d)
    corr[blind, :] = corr[:, blind] = 0.0  # correlated with nothing: the data hold no trace
    corr[blind, blind] = 1.0
    est, se, ci = {}, {}, {}
    for i, fp in enumerate(spec.free):
        v = fp.from_phi(phi[i])
        est[fp.name] = v
        if fp.transform == "log":
            se[fp.name] = v * se_phi[i]
            # cut at the bounds: an unidentified parameter's log-space error is huge
            ci[fp.name] = (max(math.exp(max(phi[i] - 1.96 * se_phi[i], -700.0)), fp.lower),
                           min(math.exp(min(phi[i] + 1.96 * se_phi[i], 700.0)), fp.upper))
        else:
            se[fp.name] = se_phi[i]
            # cut at the parameter's bounds: an air fraction's interval never goes below 0
            ci[fp.name] = (max(v - 1.96 * se_phi[i], fp.lower),
                           min(v + 1.96 * se_phi[i], fp.upper))
    # what the data alone can separate: the data rows and the physical parameters (a drive
    # gain is held by its prior by design, and prior rows would set the scale)
    phys = [j for j, nm in enumerate(names) if not is_drive_parameter(nm)]
    n_data = sum(_rows(pe) for pe in exps)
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
    how: dict[str, str] = {}
    for i, nme in enumerate(names):
        fp = spec.free[i]
        how[nme] = "gauss-newton"
        if i in blind:
            warn.append(f"{nme}: no fitted test depends on it (its column of the Jacobian is "
                        "zero), so the data do not determine it; its interval is its bounds: "
                        "fix it, or add a test where it acts")
            how[nme] = "not determined: no test depends on it"
            continue
        if fp.transform == "log" and se_phi[i] > 0.5:
            warn.append(f"{nme} is poorly determined (relative standard error "
                        f"{se_phi[i] * 100:.0f} %)")
            how[nme] = "gauss-newton, poorly determined"
        if nme == LAG_NAME and (est[nme] < 1e-6 * max(spec.priors[nme][1], 1e-12) or (
                at_bound(fp, float(phi[i])) and est[nme] - fp.lower < fp.upper - est[nme])):
            how[nme] = "at zero: no lag found"  # an amplifier without lag sits there by nature
            continue
        if at_bound(fp, float(phi[i])):
            warn.append(f"{nme} is at a bound ({est[nme]:.4g}); its interval is not valid")
            how[nme] = "at a bound: not determined"
        elif not is_drive_parameter(nme) and (ci[nme][0] == fp.lower or ci[nme][1] == fp.upper):
            warn.append(f"{nme}: its 95 % interval is cut at a bound ({ci[nme][0]:.4g} to "
                        f"{ci[nme][1]:.4g}); the Gauss-Newton interval reaches past it "
                        "(--profile gives a profile-likelihood one)")
            how[nme] = "gauss-newton, cut at a bound"
    # per-experiment metrics and traces at the estimate
    exp_rows: list[ExperimentRecord] = []
    traces: list[TraceRecord] = []
    tab_rows: list[SummaryRecord] = []
    for pe, y in zip(exps, ys, strict=True):
        if pe.summary is not None:
            m, _ = summaries.metrics(pe.summary, y, np.zeros((y.size, 1)))
            tab_rows.append(SummaryRecord(pe.exp.name, pe.exp.pattern, pe.exp.freq, tuple(
                TargetRecord(tg.metric, tg.value, tg.sd, float(v), float((v - tg.value) / tg.sd))
                for tg, v in zip(pe.summary.targets, m, strict=True))))
            continue
        cmp, ysim = compare(pe, y)
        lof = next(f for f in fit_rows if f.name == pe.exp.name)
        exp_rows.append(ExperimentRecord(
            **_fields_of(cmp), rms_over_noise=lof.ratio, residual_lag1=lof.lag1,
            variance_factor=lof.ratio**2 * lof.inflation,
            drive=DriveRecord(pe.spec.drive, pe.spec.drive_gain_sd, pe.spec.drive_estimate)))
        traces.append(TraceRecord(pe.exp.name, pe.t, pe.y, ysim))
    return FitResult(spec=spec, names=names, estimate=est, std_error=se, interval95=ci,
                     interval_method=how,
                     correlation=corr,
                     singular_values=S / S[0] if S.size and S[0] > 0 else np.zeros_like(S),
                     warnings=warn, cost=cost, nfev=nfev, wall_s=wall, status=status,
                     experiments=exp_rows, traces=traces, summaries=tab_rows)


# ------------------------------------------------------------------------------ results
