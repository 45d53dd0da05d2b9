"""Modal integration of the unit at a fixed valve state (one-sided oscillation, both closed,
both open): the linear network exact, the few nonlinear terms iterated, the error estimated.

At a fixed valve state every fluid row of the DAE is linear in the states except the chambers
whose volume moves with a piston (``V0 + A x``) and the seal friction (and every pressure row
under the polytropic air law). Write the ODE form (valve flows eliminated) as

    x' = A (x - x_r) + a_w (w - w_r) + b_I I + c + r(x),

with ``A`` the exact Jacobian at a reference state ``x_r`` (CasADi AD; the mean state of the
linear response from the start), ``w`` the drive state (stack charge, or voltage under voltage
control), ``I = w'`` its rate and ``r`` the remainder, nonzero only in the nonlinear rows. The
drive is known exactly, piecewise linear on the grid, so ``w`` is an input here and not a
state; that also removes the zero eigenvalues that make ``A``'s eigenvectors degenerate (the
stack and rod can move together with the charge).

In the eigenbasis ``x - x_r = V z`` every mode is a scalar ODE ``z' = lam z + g(t)``, and over a
step ``h`` with ``g`` linear in time, exactly (the exponential integrator of a first-order hold)

    z(t+h) = e^(lam h) z(t) + h phi1(lam h) g(t) + h phi2(lam h) (g(t+h) - g(t)),
    phi1(s) = (e^s - 1)/s,  phi2(s) = (e^s - 1 - s)/s^2.

``I`` is constant and ``w`` linear on every step, so the linear part is exact at any step
size, however lightly damped the 3-250 kHz lump modes. The remainder is taken linear between
steps and iterated to a fixed point (``r`` from the last trajectory, solve, repeat). Its
interpolation is the one approximation: the defect at every step's middle, propagated through
the unit, estimates the error, and the steps are shortened until it is within bounds
(:func:`integrate`). A remainder that does not contract (the polytropic law near the pressure
floor) raises :class:`ModalError`, and :func:`pzh.simulate.simulate` hands the run to IDAS.
docs/numerics.md has the measurements behind every choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numba
import numpy as np

from pzh.compiled import evaluate
from pzh.fastcall import call
from pzh.model import UnitModel, remember


class ModalError(RuntimeError):
    """The nonlinear remainder did not converge; integrate with IDAS instead."""


@dataclass(frozen=True)
class ModalOptions:
    h_max: float = 1e-4
    """Longest step for the remainder's linear interpolation [s] (the grid is subdivided)."""
    max_passes: int = 30
    max_refinements: int = 4
    relinearise: bool = True
    """Linearise at the mean state of the linear response rather than at the start."""
    error_factor: float = 10.0
    """The interpolation's estimated global error is held to this times the tolerances, in
    IDAS's weighted RMS norm (IDAS's own global error at the same tolerances is 40-800 times
    them in that norm on the default rig's runs; docs/numerics.md)."""


@dataclass(frozen=True)
class ModalForm:
    """The eigenbasis of one linearisation, and the remainder at its parameters and valve
    openings: what every pass of :func:`integrate` reuses."""

    keep: np.ndarray  # indices of the modal states (all but w)
    iw: int  # index of the drive state
    lam: np.ndarray  # one eigenvalue per real mode and per complex pair
    V: np.ndarray  # keep x modes, complex pairs weighted by 2 (x = Re(V z))
    W: np.ndarray  # modes x keep, rows of V^-1
    beta: np.ndarray  # modes x 3: W a_w, W b_I, W c (drive state, drive rate, constant)
    x_ref: np.ndarray
    nl: np.ndarray  # the nonlinear rows (full-x indices)
    W_nl: np.ndarray  # modes x nonlinear rows
    need: np.ndarray  # states the remainder depends on (full-x indices)
    remainder: ca.Function | None  # (x_need, u, p) -> the nonlinear rows of the ODE
    p: np.ndarray
    u_ref: np.ndarray
    lin_nl: np.ndarray  # their linearisation: rows x (need, rate, 1), in x - x_ref
    condition: float  # of V (about 400 on the default rig)
    memo: dict  # accepted step splittings by grid (the last 16)


def _symbolic(model: UnitModel) -> dict:
    """The model-level pieces, built once: Jacobians and the nonlinear rows."""
    if "modal" in model._cache:
        return model._cache["modal"]
    dae = model.ode_dae()
    f, x, u, t, p = dae["ode"], model.x, model.u, model.t, model.p
    iw = model.index["w"]
    # At fixed valve openings only the states and the drive rate vary (time enters the model
    # only through the openings a + b t, and b = 0 here): a row is nonlinear if its
    # derivatives in them depend on them (an opening times a pressure drop is linear).
    moving = ca.vertcat(x, u[0])
    J = ca.jacobian(f, moving)
    nl = [i for i in range(f.numel()) if ca.depends_on(J[i, :], moving)]
    if iw in nl or ca.depends_on(J[iw, : x.numel()], x):
        raise ModalError("the drive state is not a pure integrator of the drive rate")
    out = {
        "jac": ca.Function("modal_jac", [t, x, u, p], [ca.densify(J), ca.densify(f)],
                           ["t", "x", "u", "p"], ["J", "f"]),
        "nl": np.array(nl, dtype=int),
        "iw": iw,
        "remainder": None,
        "need": np.zeros(0, dtype=int),
    }
    if nl:
        # the nonlinear rows as functions of the states they depend on (t = 0: time enters
        # only through the openings' slopes, zero here)
        f_nl = ca.substitute(f[nl], t, 0.0)
        need = sorted({int(j) for j in ca.jacobian(f_nl, x).sparsity().get_col()})
        out["need"] = np.array(need, dtype=int)
        out["remainder"] = ca.Function("modal_nonlinear_rows", [x[need], u, p],
                                       [ca.densify(f_nl)], ["x", "u", "p"], ["f"])
    model._cache["modal"] = out
    return out


def modal_form(model: UnitModel, x_ref: np.ndarray, u_ref: np.ndarray,
               p: np.ndarray) -> ModalForm:
    """Linearise at ``(x_ref, u_ref)`` (``u_ref[0]``, the rate, zero) and diagonalise; the
    last eight points and parameter sets are kept on the model."""
    sym = _symbolic(model)
    key = (x_ref.tobytes(), u_ref.tobytes(), p.tobytes())
    return remember(model._cache, "modal_form", key,
                    lambda: _diagonalise(model, sym, x_ref, u_ref, p), keep=8)


def _diagonalise(model: UnitModel, sym: dict, x_ref: np.ndarray, u_ref: np.ndarray,
                 p: np.ndarray) -> ModalForm:
    nx, iw, nl = model.nx, sym["iw"], sym["nl"]
    res = call(sym["jac"], {"t": 0.0, "x": x_ref, "u": u_ref, "p": p}, ["J", "f"])
    J, f0 = res["J"], res["f"].ravel()
    keep = np.array([i for i in range(nx) if i != iw])
    lam, V = np.linalg.eig(J[np.ix_(keep, keep)])
    condition = float(np.linalg.cond(V))
    if not np.isfinite(condition) or condition > 1e10:
        raise ModalError(f"the linearised unit is not diagonalisable (cond(V) = "
                         f"{condition:.2g})")
    W = np.linalg.inv(V)
    # one representative per complex pair: x = Re(sum over reals + 2 * sum over imag > 0)
    upper = lam.imag > 0
    pick = (lam.imag == 0) | upper
    V_p = V[:, pick] * np.where(upper, 2.0, 1.0)[pick]
    W_p, lam_p = W[pick], lam[pick]
    beta = W_p @ np.column_stack([J[keep, iw], J[keep, nx], f0[keep]])
    need, remainder = sym["need"], sym["remainder"]
    lin_nl = (np.hstack([J[np.ix_(nl, need)], J[nl, nx:nx + 1], f0[nl, None]]) if nl.size
              else np.zeros((0, 0)))
    keep_pos = {int(k): i for i, k in enumerate(keep)}
    return ModalForm(
        keep=keep, iw=iw, lam=lam_p, V=V_p, W=W_p, beta=beta, x_ref=x_ref.copy(),
        nl=nl, W_nl=W_p[:, [keep_pos[int(i)] for i in nl]], need=need, remainder=remainder,
        lin_nl=lin_nl, p=p.copy(), u_ref=u_ref.copy(), condition=condition, memo={},
    )


def _phis(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e^s, phi1(s) = (e^s - 1)/s and phi2(s) = (e^s - 1 - s)/s^2, with their series at 0."""
    e = np.exp(s)
    small = np.abs(s) < 1e-4
    safe = np.where(small, 1.0, s)
    phi1 = np.where(small, 1 + s / 2 + s * s / 6, (e - 1) / safe)
    phi2 = np.where(small, 0.5 + s / 6 + s * s / 24, (e - 1 - s) / (safe * safe))
    return e, phi1, phi2


@dataclass(frozen=True)
class _Steps:
    """The fine grid: its steps fall into a few classes of equal length, each with its
    exponentials (modes x classes)."""

    h: np.ndarray  # every step [s]
    cls: np.ndarray  # class of every step
    e: np.ndarray  # e^(lam h)
    p1: np.ndarray  # h phi1(lam h)
    p2: np.ndarray  # h phi2(lam h)
    members: list  # steps of every class

    @classmethod
    def of(cls, h: np.ndarray, lam: np.ndarray, half: bool = False) -> _Steps:
        # lengths equal to 1e-9 count as equal (float grids differ in the last bits)
        key = np.round(np.log(h) / 1e-9).astype(np.int64)
        uniq, which = np.unique(key, return_inverse=True)
        first = np.array([np.flatnonzero(which == c)[0] for c in range(uniq.size)])
        hc = h[first] / (2 if half else 1)
        e, p1, p2 = _phis(lam[:, None] * hc[None, :])
        return cls(h=h, cls=which.astype(np.int64), e=e, p1=p1 * hc, p2=p2 * hc,
                   members=[np.flatnonzero(which == c) for c in range(uniq.size)])


def _forcing(steps: _Steps, coef: np.ndarray, forcing: np.ndarray, a: int, b: int,
             half_slope: bool = False) -> np.ndarray:
    """``g`` of the steps ``a..b-1``: ``h phi1 (coef[:, :k] @ start) + h phi2 (coef[:, k:] @
    slope)`` (the slope halved for a half step)."""
    M, k = coef.shape[0], coef.shape[1] // 2
    g = np.empty((M, b - a), complex)
    if len(steps.members) == 1:
        c = np.hstack([steps.p1[:, :1] * coef[:, :k],
                       steps.p2[:, :1] * coef[:, k:] * (0.5 if half_slope else 1.0)])
        f = np.ascontiguousarray(forcing[:, a:b])
        g.real, g.imag = c.real @ f, c.imag @ f
        return g
    for i in range(len(steps.members)):
        idx = np.flatnonzero(steps.cls[a:b] == i)
        if idx.size:
            c = np.hstack([steps.p1[:, i:i + 1] * coef[:, :k],
                           steps.p2[:, i:i + 1] * coef[:, k:] * (0.5 if half_slope else 1.0)])
            f = forcing[:, a + idx]
            g[:, idx] = (c.real @ f) + 1j * (c.imag @ f)
    return g


def _solve(steps: _Steps, coef: np.ndarray, forcing: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """Modal coordinates on the fine grid, stacked real over imaginary (2M x steps+1), for a
    forcing linear on every step: ``coef[:, :k] @ forcing[:k]`` at its start, changing by
    ``coef[:, k:] @ forcing[k:]`` over it."""
    M, n = z0.size, steps.h.size
    S = np.empty((2 * M, n + 1))
    S[:M, 0], S[M:, 0] = z0.real, z0.imag
    for a in range(0, n, _CHUNK):  # in chunks that stay in the cache
        b = min(a + _CHUNK, n)
        _recurrence(steps.e, steps.cls[a:b], _forcing(steps, coef, forcing, a, b), S, a)
    return S


_CHUNK = 2048


def _recurrence_loop(e: np.ndarray, cls: np.ndarray, g: np.ndarray, S: np.ndarray,
                     a: int) -> None:
    """``z[k+1] = e z[k] + g[k]`` for every mode from ``z[a]``, into ``S`` (real over
    imaginary); ``e[:, cls[k]]`` is the exponential of step k."""
    M, n = g.shape
    for m in range(M):
        z = complex(S[m, a], S[M + m, a])
        for j in range(n):
            z = e[m, cls[j]] * z + g[m, j]
            S[m, a + j + 1] = z.real
            S[M + m, a + j + 1] = z.imag


_recurrence = numba.njit(cache=True, nogil=True)(_recurrence_loop)


@dataclass
class ModalRun:
    X: np.ndarray  # scaled states on the grid
    passes: int  # solves of the modal system (1 = linear, no remainder)
    change: float  # largest state change in the last pass (scaled units)
    condition: float
    error: float = 0.0  # estimated global error of the interpolation, weighted RMS
    steps: int = 0  # fine steps taken
    refinements: int = 0


def _stacked(V: np.ndarray) -> np.ndarray:
    """``V_s`` with ``Re(V z) = V_s @ S`` for ``S`` stacked real over imaginary."""
    return np.hstack([V.real, -V.imag])


def integrate(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray, p: np.ndarray,
              tol: float, rtol: float = 0.0, options: ModalOptions | None = None) -> ModalRun:
    """Scaled states on the grid ``t`` from ``x0`` for inputs ``U`` constant on each interval
    (drive rate, valve openings ``a + b t``); the openings must be fixed (``b = 0``).

    ``tol`` (scaled units, IDAS's ``atol``) bounds the estimated fixed-point error of the
    states the remainder depends on. The error of the remainder's interpolation is estimated
    over the whole run (the defect at every step's middle propagated through the unit) and
    held to ``options.error_factor`` in IDAS's norm (weighted RMS over all states of
    ``|error| / (rtol max|x| + tol)``): if it is larger, every step is shortened (error ~
    h^2) and the run repeated, up to ``options.max_refinements`` times; the accepted steps are
    reused for the next run on the same grid. Raises :class:`ModalError` if that is not
    enough or the iteration does not converge."""
    opts = options or ModalOptions()
    if U.shape[0] > 1 and (np.ptp(U[1:], axis=1).max() > 0 or np.abs(U[[2, 4]]).max() > 0):
        raise ValueError("modal integration needs fixed valve openings (no valve switching)")
    x0 = np.asarray(x0, float)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    form = modal_form(model, x0, u_ref, p)
    h = np.diff(t)
    key = (t.tobytes(), U[0].tobytes(), x0.tobytes(), tol, rtol, opts.h_max)
    sub = form.memo.get("sub", {}).get(key)
    if sub is None:
        sub = np.maximum(1, np.ceil(h / opts.h_max - 1e-9).astype(int))
    start = form
    if form.remainder is not None and opts.relinearise:
        # linearise at the run's mean state (from the linear response): the remainder, and
        # with it the interpolation error and the passes, is about halved on the default rig
        form = modal_form(model, _mean_state(model, form, t, U, x0), u_ref, p)
    for k in range(opts.max_refinements + 1):
        run = _integrate(model, form, t, U, x0, sub, tol, rtol, opts.max_passes)
        if run.error <= opts.error_factor:
            run.refinements = k
            remember(start.memo, "sub", key, lambda sub=sub: sub, keep=16)
            return run
        # shorter steps everywhere (error ~ h^2). Splitting only some intervals was tried: a
        # mixed grid aliased the lumps' ringing differently and made the error larger.
        sub = sub * max(2, int(np.ceil((run.error / (0.8 * opts.error_factor)) ** 0.5)))
    raise ModalError(f"the nonlinear terms change too fast for their interpolation "
                     f"(estimated error {run.error:.3g} x tolerance after "
                     f"{opts.max_refinements} refinements)")


def _drive(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
           x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drive state on the steps ``h`` (integrated from its rate, as the DAE does) and the
    linear forcing in :func:`_solve`'s form: ``beta @ (w - w_r, I, 1)`` at each step's start,
    changing by ``beta_w dw`` over it."""
    iw = form.iw
    w = np.concatenate([[x0[iw]], x0[iw] + np.cumsum(rate * h / model.x_scale[iw])])
    zero = np.zeros_like(rate)
    drive = np.vstack([w[:-1] - form.x_ref[iw], rate, np.ones_like(rate), np.diff(w), zero,
                       zero])
    coef = np.hstack([form.beta, form.beta[:, :1], np.zeros_like(form.beta[:, 1:])])
    return w, coef, drive


def _start(form: ModalForm, x0: np.ndarray) -> np.ndarray:
    """Modal coordinates of the start state."""
    return form.W @ (x0[form.keep] - form.x_ref[form.keep])


def _mean_state(model: UnitModel, form: ModalForm, t: np.ndarray, U: np.ndarray,
                x0: np.ndarray) -> np.ndarray:
    """Time average of the linear response on the grid (its exact modal solution), rounded
    to 1e-9 so that repeated runs share one linearisation."""
    iw = form.iw
    h = np.diff(t)
    w, coef, drive = _drive(model, form, h, U[0], x0)
    S = _solve(_Steps.of(h, form.lam), coef, drive, _start(form, x0))
    mid = 0.5 * (S[:, 1:] + S[:, :-1]) @ h / h.sum()
    x = np.empty(model.nx)
    x[form.keep] = form.x_ref[form.keep] + _stacked(form.V) @ mid
    x[iw] = float(0.5 * (w[1:] + w[:-1]) @ h / h.sum())
    return np.round(x, 9)


def _integrate(model: UnitModel, form: ModalForm, t: np.ndarray, U: np.ndarray,
               x0: np.ndarray, sub: np.ndarray, tol: float, rtol: float,
               max_passes: int) -> ModalRun:
    """One modal run with every grid interval split into ``sub`` equal steps."""
    iw, lam = form.iw, form.lam
    h = np.diff(t)
    steps_h = np.repeat(h / sub, sub)
    interval = np.repeat(np.arange(h.size), sub)
    ends = np.concatenate([[0], np.cumsum(sub)])  # fine index of every grid point
    rate = U[0, interval]
    w, coef, drive = _drive(model, form, steps_h, rate, x0)
    steps = _Steps.of(steps_h, lam)
    M = lam.size
    # the linear response once; every pass adds the response to the remainder
    S = _solve(steps, coef, drive, _start(form, x0))
    passes, change = 1, 0.0
    if form.remainder is not None:
        keep_pos = {int(k): i for i, k in enumerate(form.keep)}
        V_need = np.zeros((form.need.size, M), complex)
        rows = [j for j, i in enumerate(form.need) if int(i) != iw]
        V_need[rows] = form.V[[keep_pos[int(form.need[j])] for j in rows]]
        V_need = _stacked(V_need)
        X_lin = form.x_ref[form.need, None] + V_need @ S
        if iw in form.need:
            X_lin[list(form.need).index(iw)] = w
        X_need = X_lin
        rate_f = np.concatenate([rate, rate[-1:]])
        coef_nl = np.hstack([form.W_nl, form.W_nl])
        zero = np.zeros(M, complex)
        last = None
        while True:
            r = _remainder(form, X_need, rate_f, model._cache)
            forcing = np.vstack([r[:, :-1], np.diff(r, axis=1)])
            S_rem = _solve(steps, coef_nl, forcing, zero)
            passes += 1
            new = X_lin + V_need @ S_rem
            change = float(np.abs(new - X_need).max())
            X_need = new
            if not np.isfinite(change) or (last is not None and passes > 4 and change > last):
                raise ModalError(f"the nonlinear remainder does not converge (pass {passes}: "
                                 f"change {change:.3g})")
            # a contraction by q per pass leaves an error of about change * q / (1 - q)
            q = change / last if last else 1.0
            if change <= tol or (q < 0.5 and change * q / (1 - q) <= tol):
                break
            if passes >= max_passes:
                raise ModalError(f"no convergence in {passes} passes (change {change:.3g}, "
                                 f"tolerance {tol:.3g})")
            last = change
        S += S_rem
        # error of the interpolation: the defect at every step's middle (the remainder
        # there minus the mean of its ends; the parabola through the three differs from the
        # line by 2/3 of it on average), propagated through the unit like any forcing. A
        # local test is not enough: a lump mode near a multiple of the sampling rate aliases
        # to a slow forcing whose small local errors add up (30 Hz, 83 us steps, the 12 kHz
        # mode: 0.37 um in x_c with every local error below IDAS's test).
        parts = [(coef, drive), (coef_nl, forcing)]
        mid = _midpoints(form, steps, S, parts, V_need)
        defect = _remainder(form, mid, rate, model._cache) - 0.5 * (r[:, :-1] + r[:, 1:])
        S_err = _solve(steps, coef_nl, np.vstack([(2.0 / 3.0) * defect, 0 * defect]), zero)
    if not np.array_equal(ends, np.arange(t.size)):
        S, w = S[:, ends], w[ends]
    # column-major, as CasADi takes it (pzh.fastcall then passes it without a copy)
    X = np.empty((model.nx, t.size), order="F")
    Vs = _stacked(form.V)
    X_keep = (S.T @ Vs.T).T + form.x_ref[form.keep, None]
    X[:iw], X[iw + 1:] = X_keep[:iw], X_keep[iw:]
    X[iw] = w
    error = 0.0
    if form.remainder is not None:  # weighted RMS over all states, as IDAS's norm
        E = Vs @ S_err[:, ends]
        weights = rtol * np.abs(X_keep).max(axis=1) + tol
        error = float(np.sqrt(((E / weights[:, None]) ** 2).sum(axis=0) / model.nx).max())
    return ModalRun(X=X, passes=passes, change=change, condition=form.condition,
                    error=error, steps=int(steps.h.size))


def _remainder(form: ModalForm, X_need: np.ndarray, rate: np.ndarray,
               cache: dict) -> np.ndarray:
    """The nonlinear rows minus their linearisation, at every column of ``X_need``."""
    n = X_need.shape[1]
    u = np.empty((form.u_ref.size, n))
    u[0], u[1:] = rate, form.u_ref[1:, None]
    r = evaluate(form.remainder, {"x": X_need, "u": u, "p": form.p}, n, cache)["f"]
    return r - form.lin_nl @ np.vstack([X_need - form.x_ref[form.need, None], rate,
                                        np.ones(n)])


def _midpoints(form: ModalForm, steps: _Steps, S: np.ndarray, parts: list,
               V_need: np.ndarray) -> np.ndarray:
    """The states the remainder needs at the middle of every step: a half step of the same
    exponential integrator from the step's start (exact for the interpolated forcing)."""
    M, n = form.lam.size, steps.h.size
    half = _Steps.of(steps.h, form.lam, half=True)
    mid = np.empty((V_need.shape[0], n))
    for a in range(0, n, _CHUNK):
        b = min(a + _CHUNK, n)
        z = (S[:M, a:b] + 1j * S[M:, a:b]) * half.e[:, half.cls[a:b]]
        for coef, forcing in parts:
            z += _forcing(half, coef, forcing, a, b, half_slope=True)
        mid[:, a:b] = V_need @ np.vstack([z.real, z.imag])
    return mid + form.x_ref[form.need, None]
