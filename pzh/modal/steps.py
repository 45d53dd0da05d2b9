"""The modal integrator's steps: the plan that splits or groups the grid's intervals, the
fine steps it makes, the drive's forcing of every mode on them, and the sweeps of the modes
over the steps and to points inside them."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from pzh.files import numba_cache
from pzh.modal.form import ModalForm, phi_functions
from pzh.modal.kernels import amplitude_kernel, inner_kernel, mean_kernel, sweep_kernel
from pzh.modal.store import Lease
from pzh.model import UnitModel

numba_cache()  # before the first njit: its caches go to the user's cache folder


@dataclass(frozen=True)
class StepPlan:
    """The steps of a run on its grid: every grid interval split into ``sub`` equal steps, or
    with the next ``span - 1`` intervals a single step (``span`` at a group's first interval,
    0 inside it; :func:`groups`)."""

    sub: np.ndarray
    span: np.ndarray

    @classmethod
    def on(cls, h: np.ndarray, rate: np.ndarray, h_max: float,
           sub: np.ndarray | None = None) -> StepPlan:
        """Steps of at most ``h_max`` on the grid intervals ``h`` with drive rates ``rate``:
        longer intervals split (or by ``sub``), equal ones grouped."""
        if sub is None:
            sub = np.maximum(1, np.ceil(h / h_max - 1e-9).astype(int))
        return cls(sub=sub, span=groups(h, rate, sub, h_max))


@dataclass(frozen=True)
class FineSteps:
    """The steps of a plan: their lengths and drive rates, and per group its first grid
    interval, its intervals and its steps (one where it groups several intervals)."""

    h: np.ndarray
    rate: np.ndarray
    first: np.ndarray
    intervals: np.ndarray
    counts: np.ndarray

    @classmethod
    def of(cls, h: np.ndarray, rate: np.ndarray, plan: StepPlan) -> FineSteps:
        first = np.flatnonzero(plan.span)  # the first interval of every group
        k, counts = plan.span[first], plan.sub[first]
        return cls(h=np.repeat(np.add.reduceat(h, first) / counts, counts),
                   rate=np.repeat(rate[first], counts), first=first, intervals=k,
                   counts=counts)


@dataclass(frozen=True)
class Steps:
    """The fine grid for the sweeps: its steps fall into a few classes of equal length, each
    with its phi functions (``phi[k, mode, class]``, k = 0..5)."""

    h: np.ndarray  # every step [s]
    cls: np.ndarray  # class of every step
    lam: np.ndarray
    phi: np.ndarray

    @classmethod
    def of(cls, h: np.ndarray, lam: np.ndarray) -> Steps:
        # lengths equal to 1e-9 count as equal (float grids differ in the last bits)
        key = np.round(np.log(h) / 1e-9).astype(np.int64)
        uniq, first, which = np.unique(key, return_index=True, return_inverse=True)
        s = lam[:, None] * h[first][None, :]
        return cls(h=h, cls=which.astype(np.int64), lam=lam, phi=phi_functions(s, 5))


@dataclass(frozen=True)
class Shift:
    """Every mode's own share of the remainder moved into its exponent: ``eps[m, j]`` on step
    ``j`` for the modes ``shifted`` (never read for the others)."""

    eps: np.ndarray
    shifted: np.ndarray

    @classmethod
    def none(cls, modes: int) -> Shift:
        return cls(eps=np.zeros((1, 1), complex), shifted=np.zeros(modes, dtype=np.bool_))


@dataclass(frozen=True)
class Forcing:
    """Every mode's forcing on the steps as a line per step (``g0`` at its start, ``dg`` its
    change over it; modes x steps), with the exponent shift of the pass that used it: what
    points inside the steps need to be computed from a pass (:func:`inner`)."""

    g0: np.ndarray
    dg: np.ndarray
    shift: Shift


@numba.njit(cache=True)
def groups(h, U0, sub, h_max):
    """How many grid intervals every step takes, at the interval it starts (0 inside a
    group): consecutive intervals of equal length and one drive rate (to 1e-9: a float grid
    differs in the last bits), none subdivided, together within ``h_max``; greedily from the
    start. The grid points inside a group are points of its step (:func:`inner`)."""
    n = h.size
    span = np.zeros(n, dtype=np.int64)
    same = 1e-9 * max(np.abs(U0).max(), 1e-300)
    i = 0
    while i < n:
        k = 1
        if sub[i] == 1:
            total = h[i]
            while (i + k < n and sub[i + k] == 1 and abs(U0[i] - U0[i + k]) <= same
                   and abs(h[i] - h[i + k]) <= 1e-9 * h[i]
                   and total + h[i + k] <= h_max * (1 + 1e-9)):
                total += h[i + k]
                k += 1
        span[i] = k
        i += k
    return span


def drive_state(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
                x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The drive state ``w`` on the steps ``h``, integrated from its rate as the DAE does,
    and per step ``(w - w_r at its start, I, dw)`` (3 x steps)."""
    iw = form.iw
    w = np.concatenate([[x0[iw]], x0[iw] + np.cumsum(rate * h / model.x_scale[iw])])
    return w, np.vstack([w[:-1] - form.x_ref[iw], rate, np.diff(w)])


def drive_forcing(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
                  x0: np.ndarray, lease: Lease) -> tuple[np.ndarray, Forcing]:
    """The drive state on the steps ``h`` (:func:`drive_state`) and the linear forcing of
    every mode, ``beta @ (w - w_r, I, 1)``, unshifted."""
    w, drive = drive_state(model, form, h, rate, x0)
    shape = (form.lam.size, h.size)
    g0 = np.matmul(form.beta, np.vstack([drive[:2], np.ones_like(rate)]),
                   out=lease(shape, complex))
    dg = np.multiply.outer(form.beta[:, 0], drive[2], out=lease(shape, complex))
    return w, Forcing(g0=g0, dg=dg, shift=Shift.none(form.lam.size))


def stacked(V: np.ndarray) -> np.ndarray:
    """``V_s`` with ``Re(V z) = V_s @ S`` for ``S`` stacked real over imaginary."""
    return np.hstack([V.real, -V.imag])


def start(form: ModalForm, x0: np.ndarray) -> np.ndarray:
    """Modal coordinates of the start state."""
    return form.W @ (x0[form.keep] - form.x_ref[form.keep])


def sweep(steps: Steps, forcing: Forcing, z0: np.ndarray, moments: bool = False,
          out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The modes on the fine grid (stacked real over imaginary) and, if asked, their step
    moments (:func:`pzh.modal.kernels.sweep_loop`). ``out`` are ``(S, moments)`` arrays to
    fill (reused from pass to pass: fresh pages of tens of MB cost more than the loop)."""
    M, n = z0.size, steps.h.size
    if out is None:
        out = np.empty((2 * M, n + 1)), np.empty((3, 2 * M, n) if moments else (3, 1, 1))
    S, mom = out
    sweep_kernel(steps.phi, steps.lam, steps.cls, steps.h, forcing.shift.eps,
                 forcing.shift.shifted, forcing.g0, forcing.dg, z0.astype(complex), S, mom,
                 moments)
    return S, mom


def inner(steps: Steps, forcing: Forcing, S: np.ndarray, step: np.ndarray, frac: np.ndarray,
          out: np.ndarray, modes: np.ndarray | None = None) -> np.ndarray:
    """The ``modes`` (default all) at points of the steps (step ``step[i]`` at the fraction
    ``frac[i]``, :func:`pzh.modal.kernels.inner_loop`) into ``out``, from a pass's
    ``forcing``: their phi functions per distinct (step class, fraction)."""
    M = forcing.g0.shape[0]
    modes = np.arange(M) if modes is None else modes
    inside = np.minimum(step, steps.h.size - 1)  # (the last point: fraction 0)
    _, first, key = np.unique(np.round(frac * 1e9).astype(np.int64) * (steps.cls.max() + 1)
                              + steps.cls[inside], return_index=True, return_inverse=True)
    s = steps.lam[:, None] * (frac * steps.h[inside])[first][None, :]
    table, key = phi_functions(s, 2), key.astype(np.int64)
    inner_kernel(table, steps.lam, key, step, frac, steps.h, forcing.shift.eps,
                 forcing.shift.shifted, forcing.g0, forcing.dg, S, modes, out)
    return out


SHIFT_PHASE = 1e-2


def shifted_modes(steps: Steps, eps_max: np.ndarray) -> np.ndarray:
    """The modes whose exponent takes their own share of the remainder: the fast ones
    (``|lam h| > 0.3``; a slower mode takes it as forcing, which the line resolves) whose
    phase it moves by more than 0.01 rad over the time the mode takes to decay (``eps_max`` the
    largest ``|eps|`` of every mode)."""
    hmax = steps.h.max()
    decay = np.maximum(1.0, 1.0 / np.maximum(-steps.lam.real * hmax, 1e-3))
    return (np.abs(steps.lam) * hmax > 0.3) & (eps_max * hmax * decay > SHIFT_PHASE)


def mean_state(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
               x0: np.ndarray) -> np.ndarray:
    """Time average of the linear response on the steps ``h`` (its exact modal solution, by
    every step's mean), rounded to 1e-9 so that repeated runs share one linearisation."""
    iw = form.iw
    w, drive = drive_state(model, form, h, rate, x0)
    steps = Steps.of(h, form.lam)
    mean = np.empty(form.lam.size, complex)
    mean_kernel(steps.phi, steps.cls, h, form.beta, drive, start(form, x0).astype(complex),
                mean)
    x = np.empty(model.nx)
    x[form.keep] = form.x_ref[form.keep] + (form.V @ mean).real / h.sum()
    x[iw] = float(0.5 * (w[1:] + w[:-1]) @ h / h.sum())
    return np.round(x, 9)


def output_modes(steps: Steps, forcing: Forcing, S: np.ndarray, Vabs: np.ndarray,
                 budget: float) -> np.ndarray:
    """The modes the states on the grid are built from: all but the weakest, left out while
    every state's sum of their bounds ``|V_im| max_t |z_m(t)|`` (``Vabs = |V|``;
    :func:`pzh.modal.kernels.amplitude_loop`) stays within ``budget``, weakest first (by
    their largest bound), so that leaving them out moves no state by more than it."""
    amp = np.empty(forcing.g0.shape[0])
    amplitude_kernel(steps.lam, steps.h, forcing.shift.eps, forcing.shift.shifted, forcing.g0,
                     forcing.dg, S, amp)
    bound = Vabs * amp  # states x modes
    order = np.argsort(bound.max(axis=0))
    worst = np.cumsum(bound[:, order], axis=1).max(axis=0)  # nondecreasing
    drop = int(np.searchsorted(worst, budget, side="right"))
    return np.sort(order[drop:])
