"""A modal run: the step plan chosen and refined against the error estimate, the fixed
point on its steps, and the states rebuilt on the output grid."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from threadpoolctl import ThreadpoolController

from pzh.errors import InputError
from pzh.modal.form import ModalError, ModalForm, ModalOptions, modal_form
from pzh.modal.remainder import iterate
from pzh.modal.steps import (
    FineSteps,
    StepPlan,
    Steps,
    drive_forcing,
    inner,
    mean_state,
    output_modes,
    stacked,
    start,
)
from pzh.modal.store import lease, modal_store
from pzh.model import U_ROW, UnitModel


@dataclass
class ModalRun:
    """One modal run: the states on the grid and how they were reached."""

    X: np.ndarray  # scaled states on the grid
    passes: int  # solves of the modal system (1 = linear, no remainder)
    change: float  # largest state change in the last pass (scaled units)
    condition: float
    error: float = 0.0  # estimated global error of the interpolation, weighted RMS
    steps: int = 0  # fine steps taken
    refinements: int = 0
    need: np.ndarray | None = None  # the states the remainder reads (full-x indices)
    trace: np.ndarray | None = None  # those states at the run's end after every pass
    plan: StepPlan | None = None  # the accepted steps (integrate's plan)

    def stats(self) -> dict[str, float]:
        """The run's figures as :attr:`pzh.results.SimResult.solver_stats` holds them."""
        return {"passes": self.passes, "steps": self.steps, "refinements": self.refinements,
                "error_estimate": self.error}


@lru_cache(maxsize=1)
def _blas() -> ThreadpoolController:
    return ThreadpoolController()


class _OneThreadBLAS:
    """BLAS held to one thread while any modal run is under way. threadpoolctl's limit is
    process-wide, so a run that ends must not restore the thread count under another run
    that is still going (its products would then split over threads and round differently:
    1e-14 between the same run alone and beside another)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._runs = 0
        self._limit = None

    def __enter__(self) -> None:
        with self._lock:
            if self._runs == 0:
                self._limit = _blas().limit(limits=1, user_api="blas")
            self._runs += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._runs -= 1
            if self._runs == 0:
                self._limit.restore_original_limits()
                self._limit = None


_ONE_THREAD_BLAS = _OneThreadBLAS()


def integrate(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray, p: np.ndarray,
              tol: float, rtol: float = 0.0, options: ModalOptions | None = None,
              plan: StepPlan | None = None) -> ModalRun:
    """Scaled states on the grid ``t`` from ``x0`` for inputs ``U`` constant on each interval
    (drive rate, valve openings ``a + b t``); the openings must be fixed (``b = 0``).

    ``tol`` (scaled units, IDAS's ``atol``) bounds the estimated fixed-point error of the
    states the remainder depends on. The error of the remainder's representation on each step
    is estimated over the whole run (the curvature at every step's middle propagated through
    the unit) and held to ``options.error_factor`` in IDAS's norm (weighted RMS over all
    states of ``|error| / (rtol max|x| + tol)``): if it is larger, every step is shortened and
    the run repeated, up to ``options.max_refinements`` times; the accepted steps are reused
    for the next run on the same grid. Raises :class:`ModalError` if that is not enough or
    the iteration does not converge.

    ``plan`` (a run's ``plan``) takes exactly those steps, unrefined: runs at nearby
    parameters on one plan are a smooth function of the parameters, which is what a
    difference quotient needs (the step choice would otherwise jump between them).

    The loops over modes run on all cores (numba); BLAS is held to one thread meanwhile, as
    its idle threads spin on the cores the loops need (measured: 25 % slower on two
    cores)."""
    # a diverging iteration is detected and raised; numpy need not warn on its way there
    with _ONE_THREAD_BLAS, np.errstate(over="ignore", invalid="ignore"):
        return _integrate_run(model, t, U, x0, p, tol, rtol, options or ModalOptions(), plan)


def unrefined_runs(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
                   p: np.ndarray, h_maxes: tuple[float, ...], tol: float, rtol: float
                   ) -> list[ModalRun]:
    """One run per longest step in ``h_maxes``, linearised as :func:`integrate` does (at the
    mean state of the linear response on 800 us steps) and never refined: what the error
    table of docs/numerics.md and the estimate's test compare with a reference."""
    h = np.diff(t)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    linear = modal_form(model, x0, u_ref, p)
    sub = np.ones(h.size, dtype=int)
    fine = FineSteps.of(h, U[0], StepPlan.on(h, U[0], 8e-4, sub))
    form = modal_form(model, mean_state(model, linear, fine.h, fine.rate, x0), u_ref, p)
    with _ONE_THREAD_BLAS, np.errstate(over="ignore", invalid="ignore"):
        return [run_on(model, form, t, U, x0, StepPlan.on(h, U[0], h_max, sub), tol, rtol, 30,
                       limit=0.0) for h_max in h_maxes]


def _integrate_run(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
                   p: np.ndarray, tol: float, rtol: float, opts: ModalOptions,
                   given: StepPlan | None = None) -> ModalRun:
    slopes = U[[U_ROW["b_A"], U_ROW["b_B"]]]
    if U.shape[0] > 1 and (np.ptp(U[1:], axis=1).max() > 0 or np.abs(slopes).max() > 0):
        raise InputError("modal integration needs fixed valve openings (no valve switching)")
    x0 = np.asarray(x0, float)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    form = modal_form(model, x0, u_ref, p)
    h = np.diff(t)
    # the accepted plan of an earlier run on this grid, start, tolerances and parameters
    key = (t.tobytes(), U[0].tobytes(), U[:, 0].tobytes(), x0.tobytes(), p.tobytes(), tol,
           rtol, opts.h_max)
    plans = modal_store(model).plans
    plan = given or plans.find(key)
    if plan is None:
        plan = StepPlan.on(h, U[0], opts.h_max)
    if form.remainder is not None and opts.relinearise:
        # linearise at the run's mean state (from the linear response): the remainder, and
        # with it the interpolation error and the passes, is about halved on the default rig
        fine = FineSteps.of(h, U[0], plan)
        form = modal_form(model, mean_state(model, form, fine.h, fine.rate, x0), u_ref, p)
    for k in range(opts.max_refinements + 1):
        run = run_on(model, form, t, U, x0, plan, tol, rtol, opts.max_passes,
                     opts.error_factor, opts.output_share)
        run.plan = plan
        if given is not None:
            return run
        if run.error <= opts.error_factor:
            run.refinements = k
            plans.put(key, plan)
            return run
        # shorter steps everywhere (the error goes as h^2 or faster): first smaller groups
        factor = max(2, int(np.ceil((run.error / (0.8 * opts.error_factor)) ** 0.5)))
        if plan.span.max() > 1:
            longest = np.add.reduceat(h, np.flatnonzero(plan.span)).max()
            plan = StepPlan.on(h, U[0], longest / factor, plan.sub)
        else:
            plan = StepPlan(sub=plan.sub * factor, span=plan.span)
    raise ModalError(f"the nonlinear terms change too fast for their interpolation "
                     f"(estimated error {run.error:.3g} x tolerance after "
                     f"{opts.max_refinements} refinements)")



def run_on(model: UnitModel, form: ModalForm, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
           plan: StepPlan, tol: float, rtol: float, max_passes: int, limit: float = np.inf,
           output_share: float = 0.1) -> ModalRun:
    """One modal run on the steps of ``plan`` with the linearisation ``form``, unrefined. The
    error estimate is exact where it may exceed ``limit``."""
    iw, lam = form.iw, form.lam
    h = np.diff(t)
    sub = plan.sub
    fine_steps = FineSteps.of(h, U[0], plan)
    hs, rate, first, k, counts = (fine_steps.h, fine_steps.rate, fine_steps.first,
                                  fine_steps.intervals, fine_steps.counts)
    fine = np.concatenate([[0], np.cumsum(counts)])  # fine index of every group's start
    # every grid point: a fine point, or inside its group's step at the fraction o/k
    gid = np.repeat(np.arange(first.size), k)  # group of every interval
    o = np.arange(h.size) - first[gid] + 1  # intervals of its group up to the point
    inside = o < k[gid]
    ends = np.concatenate([[0], np.where(inside, fine[gid], fine[gid + 1])])
    frac = np.concatenate([[0.0], np.where(inside, o / k[gid], 0.0)])  # in step ends[i]
    scratch = lease(model)
    w, drive = drive_forcing(model, form, hs, rate, x0, scratch)
    steps = Steps.of(hs, lam)
    M, n = lam.size, hs.size
    buffers = (scratch((2 * M, n + 1)),
               scratch((3, 2 * M, n) if form.remainder is not None else (3, 1, 1)))
    fp = iterate(model, form, steps, rate, w, drive, start(form, x0), tol, max_passes,
                 buffers, scratch)
    S = fp.S
    Vs = stacked(form.V)
    # the modes that together move no state by more than output_share x tol are left out
    # of the states on the grid (a bound from every step's start and forcing)
    use = output_modes(steps, fp.forcing, S, np.abs(form.V), output_share * tol)
    rows = np.concatenate([use, M + use])
    if frac.any() or sub.max() > 1:  # the grid points among the fine ones
        S_grid = inner(steps, fp.forcing, S, ends, frac, scratch((rows.size, ends.size)), use)
        w_grid = w[ends]
        w_grid += frac * (w[np.minimum(ends + 1, n)] - w_grid)
    else:
        S_grid, w_grid = S[rows], w
    Vx = np.zeros((model.nx, rows.size))
    Vx[form.keep] = Vs[:, rows]
    X, top = _rebuild(S_grid, Vx, form.x_ref)
    X[iw] = w_grid
    top[iw] = np.abs(w_grid).max()
    error = 0.0
    if fp.S_err is not None:  # at the steps' ends
        weights = (rtol * top + tol)[form.keep]
        error = error_norm(Vs / weights[:, None], fp.S_err, model.nx, limit)
    scratch.release()
    return ModalRun(X=X, passes=fp.passes, change=fp.change, condition=form.condition,
                    error=error, steps=n, need=form.need, trace=fp.trace)


_SPLIT = 2_000_000  # states x points from which the second thread pays (A/B, 1 s at 50 Hz:
# x1, 0.74e6, 17.4 ms alone against 18.4 split; x8, 5.5e6, 213.6 against 193.0)


def _rebuild(S: np.ndarray, Vx: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states ``x_ref + Vx S`` at every point (column-major, as CasADi takes it:
    :mod:`pzh.fastcall` then passes it without a copy) and their largest magnitudes, the
    points split between this thread and one more for large runs (``_SPLIT``): each half a
    one-thread BLAS product (BLAS's own threads would spin on the cores after it;
    docs/numerics.md). O(states x modes) per point."""
    nx, n = Vx.shape[0], S.shape[1]
    X = np.empty((nx, n), order="F")
    tops = np.zeros((2, nx))

    def part(i: int, a: int, b: int) -> None:
        Xt = X[:, a:b].T  # C-ordered: the product writes into X
        np.matmul(S[:, a:b].T, Vx.T, out=Xt)
        Xt += x_ref
        if b > a:
            np.maximum(Xt.max(axis=0), -Xt.min(axis=0), out=tops[i])

    half = n // 2
    if n * nx < _SPLIT:  # small: a thread costs more than it saves
        part(0, 0, n)
    else:
        other = threading.Thread(target=part, args=(1, half, n))
        other.start()
        part(0, 0, half)
        other.join()
    return X, tops.max(axis=0)


def error_norm(Vw: np.ndarray, E: np.ndarray, nx: int, limit: float) -> float:
    """The largest weighted RMS over all states (IDAS's norm) of the modal errors ``E``
    (stacked) through ``Vw`` (the modal matrix over the weights), exact where it may exceed
    ``limit``. Elsewhere the bound of the triangle inequality (every mode's share by the norm
    of its two columns) is below it and is returned where it is larger than the exact
    values: the product at every point costs as much as the solution itself."""
    M = E.shape[0] // 2
    a, b = Vw[:, :M], Vw[:, M:]  # the two columns of every mode: the largest singular value
    aa, bb, ab = (a * a).sum(axis=0), (b * b).sum(axis=0), (a * b).sum(axis=0)
    share = np.sqrt(0.5 * (aa + bb + np.sqrt((aa - bb) ** 2 + 4 * ab * ab)))
    bound = share @ np.hypot(E[:M], E[M:]) / np.sqrt(nx)
    over = np.flatnonzero(bound > limit)
    exact = (np.sqrt(((Vw @ E[:, over]) ** 2).sum(axis=0) / nx).max() if over.size
             else 0.0)
    rest = np.delete(bound, over)
    return float(max(exact, rest.max() if rest.size else 0.0))
