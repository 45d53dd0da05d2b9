"""Modal integration of the unit at a fixed valve state (one-sided oscillation, both closed,
both open): the linear network exact, the few nonlinear terms iterated.

At a fixed valve state every fluid row of the DAE is linear in the states except the chambers
whose volume moves with a piston (``V0 + A x``) and the seal friction (and every pressure row
under the polytropic air law). Write the ODE form (valve flows eliminated) as

    x' = A (x - x_r) + a_w (w - w_r) + b_I I + c + r(t, x),

with ``A`` the exact Jacobian at the start state ``x_r`` (CasADi AD), ``w`` the drive state
(stack charge, or voltage under voltage control), ``I = w'`` its rate and ``r`` the remainder,
nonzero only in the nonlinear rows. The drive is known exactly, piecewise linear on the grid,
so ``w`` is an input here and not a state; that also removes the zero eigenvalues that make
``A``'s eigenvectors degenerate (the stack and rod can move together with the charge).

In the eigenbasis ``x - x_r = V z`` every mode is a scalar ODE ``z' = lam z + g(t)``, and over a
step ``h`` with ``g`` linear in time, exactly (the exponential integrator of a first-order hold)

    z(t+h) = e^(lam h) z(t) + h phi1(lam h) g(t) + h phi2(lam h) (g(t+h) - g(t)),
    phi1(s) = (e^s - 1)/s,  phi2(s) = (e^s - 1 - s)/s^2.

``I`` is constant and ``w`` linear on every step, so the linear part is exact at any step
size, however lightly damped the 3-250 kHz lump modes: this is what makes it fast where IDAS
must resolve every ring. The remainder is taken linear between grid points (steps of at most
``h_max``) and iterated to a fixed point: ``r`` from the last trajectory, solve, repeat until
no state moves by more than the tolerance (the fixed-point error then shrinks by the
contraction factor per pass, about 1/25 on the default rig). A remainder that does not
contract (strong nonlinearity, e.g. the polytropic law near the pressure floor) raises
:class:`ModalError`, and :func:`pzh.simulate.simulate` hands the run to IDAS.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.signal import lfilter

from pzh.fastcall import call
from pzh.model import UnitModel

_ONE = np.ones(1)


class ModalError(RuntimeError):
    """The nonlinear remainder did not converge; integrate with IDAS instead."""


@dataclass(frozen=True)
class ModalOptions:
    h_max: float = 1e-4
    """Longest step for the remainder's linear interpolation [s] (the grid is subdivided)."""
    max_passes: int = 30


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
    W_nl: np.ndarray  # modes x nonlinear rows
    need: np.ndarray  # states the remainder depends on (full-x indices)
    remainder: ca.Function | None  # (x_need, rate) -> the nonlinear rows of the ODE
    lin_nl: np.ndarray  # their linearisation: rows x (need, rate, 1), in x - x_ref
    condition: float  # of V (about 400 on the default rig)
    mapped: dict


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
        "f_nl": f[nl] if nl else None,
        "nl": np.array(nl, dtype=int),
        "iw": iw,
    }
    model._cache["modal"] = out
    return out


def modal_form(model: UnitModel, x_ref: np.ndarray, u_ref: np.ndarray,
               p: np.ndarray) -> ModalForm:
    """Linearise at ``(x_ref, u_ref)`` (``u_ref[0]``, the rate, zero) and diagonalise; cached
    per point and parameters (the last eight)."""
    sym = _symbolic(model)
    key = ("modal_form", x_ref.tobytes(), u_ref.tobytes(), p.tobytes())
    cache = model._cache
    if key in cache:
        return cache[key]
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
    remainder, need = None, np.zeros(0, dtype=int)
    if nl.size:
        # the nonlinear rows at these parameters and openings, minus their linearisation
        # the nonlinear rows at these parameters and openings (their linearisation is
        # subtracted in integrate)
        x, u = model.x, model.u
        f_nl = ca.substitute(sym["f_nl"], ca.vertcat(model.p, u[1:], model.t),
                             ca.vertcat(ca.DM(p), ca.DM(u_ref[1:]), 0.0))
        need = np.array(sorted({int(j) for j in ca.jacobian(f_nl, x).sparsity().get_col()}),
                        dtype=int)
        remainder = ca.Function("modal_nonlinear_rows", [x[need.tolist()], u[0]],
                                [ca.densify(f_nl)], ["x", "rate"], ["f"])
    lin_nl = (np.hstack([J[np.ix_(nl, need)], J[nl, nx:nx + 1], f0[nl, None]]) if nl.size
              else np.zeros((0, 0)))
    keep_pos = {int(k): i for i, k in enumerate(keep)}
    form = ModalForm(
        keep=keep, iw=iw, lam=lam_p, V=V_p, W=W_p, beta=beta, x_ref=x_ref.copy(),
        W_nl=W_p[:, [keep_pos[int(i)] for i in nl]], need=need, remainder=remainder, lin_nl=lin_nl,
        condition=condition, mapped={},
    )
    old = [k for k in cache if isinstance(k, tuple) and k[0] == "modal_form"]
    for k in old[: max(0, len(old) - 7)]:
        del cache[k]
    cache[key] = form
    return form


def _phis(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """e^s, phi1(s) = (e^s - 1)/s and phi2(s) = (e^s - 1 - s)/s^2, with their series at 0."""
    e = np.exp(s)
    small = np.abs(s) < 1e-4
    safe = np.where(small, 1.0, s)
    phi1 = np.where(small, 1 + s / 2 + s * s / 6, (e - 1) / safe)
    phi2 = np.where(small, 0.5 + s / 6 + s * s / 24, (e - 1 - s) / (safe * safe))
    return e, phi1, phi2


def _solve(runs: list, n_steps: int, coef: np.ndarray, forcing: np.ndarray,
           z0: np.ndarray) -> np.ndarray:
    """Modal coordinates on the fine grid, stacked real over imaginary (2M x steps+1), for a
    forcing linear on every step: ``coef[:, :k] @ forcing[:k]`` at its start, changing by
    ``coef[:, k:] @ forcing[k:]`` over it. ``runs`` are ``(a, b, e, h phi1, h phi2)`` of the
    steps ``a..b-1`` of equal length."""
    M = z0.size
    k = coef.shape[1] // 2
    S = np.empty((2 * M, n_steps + 1))
    S[:M, 0], S[M:, 0] = z0.real, z0.imag
    for a0, b0, e, ph1h, ph2h in runs:
        c = np.hstack([ph1h[:, None] * coef[:, :k], ph2h[:, None] * coef[:, k:]])
        for a in range(a0, b0, _CHUNK):  # in chunks that stay in the cache
            b = min(a + _CHUNK, b0)
            g = np.empty((M, b - a), complex)
            f = np.ascontiguousarray(forcing[:, a:b])
            g.real, g.imag = c.real @ f, c.imag @ f
            _recurrence(e, g, S, a)
    return S


_CHUNK = 2048


def _recurrence_lfilter(e: np.ndarray, g: np.ndarray, S: np.ndarray, a: int) -> None:
    """``z[k+1] = e z[k] + g[k]`` for every mode from ``z[a]``, into ``S`` (real over
    imaginary); scipy's IIR filter, one call per mode."""
    M, n = g.shape
    for m in range(M):
        y = lfilter(_ONE, [1.0, -e[m]], g[m], zi=[e[m] * (S[m, a] + 1j * S[M + m, a])])[0]
        S[m, a + 1:a + n + 1] = y.real
        S[M + m, a + 1:a + n + 1] = y.imag


def _recurrence_loop(e: np.ndarray, g: np.ndarray, S: np.ndarray, a: int) -> None:
    """The same recurrence as one compiled loop (numba): 10-30x faster than the filter."""
    M, n = g.shape
    for m in range(M):
        z = complex(S[m, a], S[M + m, a])
        em = e[m]
        for j in range(n):
            z = em * z + g[m, j]
            S[m, a + j + 1] = z.real
            S[M + m, a + j + 1] = z.imag


try:
    import numba

    _recurrence = numba.njit(cache=True, nogil=True)(_recurrence_loop)
except ImportError:  # pragma: no cover - numba is a declared dependency
    _recurrence = _recurrence_lfilter


@dataclass
class ModalRun:
    X: np.ndarray  # scaled states on the grid
    passes: int  # solves of the modal system (1 = linear, no remainder)
    change: float  # largest state change in the last pass (scaled units)
    condition: float


def integrate(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray, p: np.ndarray,
              tol: float, options: ModalOptions | None = None) -> ModalRun:
    """Scaled states on the grid ``t`` from ``x0`` for inputs ``U`` constant on each interval
    (drive rate, valve openings ``a + b t``); the openings must be fixed (``b = 0``).

    ``tol`` bounds the estimated fixed-point error of the states the remainder depends on
    (scaled units, as IDAS's ``atol``)."""
    opts = options or ModalOptions()
    if U.shape[0] > 1 and (np.ptp(U[1:], axis=1).max() > 0 or np.abs(U[[2, 4]]).max() > 0):
        raise ValueError("modal integration needs fixed valve openings (no valve switching)")
    x0 = np.asarray(x0, float)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    form = modal_form(model, x0, u_ref, p)
    iw, lam = form.iw, form.lam
    # fine grid: every interval split into equal steps of at most h_max
    h = np.diff(t)
    sub = np.maximum(1, np.ceil(h / opts.h_max - 1e-9).astype(int))
    steps = np.repeat(h / sub, sub)
    interval = np.repeat(np.arange(h.size), sub)
    ends = np.concatenate([[0], np.cumsum(sub)])  # fine index of every grid point
    rate = U[0, interval]
    w = np.concatenate([[x0[iw]], x0[iw] + np.cumsum(rate * steps / model.x_scale[iw])])
    # runs of equal steps share their exponentials (equal to 1e-9: float grids differ in
    # the last bits)
    brk = np.flatnonzero(np.abs(np.diff(steps)) > 1e-9 * steps[1:]) + 1
    bounds = np.concatenate([[0], brk, [steps.size]])
    runs = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        e, ph1, ph2 = _phis(lam * steps[a])
        runs.append((a, b, e, ph1 * steps[a], ph2 * steps[a]))

    M = lam.size

    def stacked(V: np.ndarray) -> np.ndarray:
        """``V_s`` with ``Re(V z) = V_s @ S``."""
        return np.hstack([V.real, -V.imag])

    # the linear response once; every pass adds the response to the remainder
    z0 = form.W @ (x0[form.keep] - form.x_ref[form.keep])
    drive = np.vstack([w[:-1] - form.x_ref[iw], rate, np.ones_like(rate), np.diff(w),
                       np.zeros_like(rate), np.zeros_like(rate)])
    coef = np.hstack([form.beta, form.beta[:, :1], 0 * form.beta[:, 1:]])
    S = _solve(runs, steps.size, coef, drive, z0)
    passes, change = 1, 0.0
    if form.remainder is not None:
        keep_pos = {int(k): i for i, k in enumerate(form.keep)}
        V_need = np.zeros((form.need.size, M), complex)
        rows = [j for j, i in enumerate(form.need) if int(i) != iw]
        V_need[rows] = form.V[[keep_pos[int(form.need[j])] for j in rows]]
        V_need = stacked(V_need)
        X_lin = form.x_ref[form.need, None] + V_need @ S
        if iw in form.need:
            X_lin[list(form.need).index(iw)] = w
        X_need = X_lin
        rate_f = np.concatenate([rate, rate[-1:]])
        n_f = steps.size + 1
        if n_f not in form.mapped:
            form.mapped.clear()
            form.mapped[n_f] = form.remainder.map(n_f)
        coef_nl = np.hstack([form.W_nl, form.W_nl])
        zero = np.zeros(M, complex)
        last = None
        while True:
            r = call(form.mapped[n_f], {"x": X_need, "rate": rate_f}, ["f"])["f"]
            r -= form.lin_nl @ np.vstack([X_need - form.x_ref[form.need, None], rate_f,
                                          np.ones_like(rate_f)])
            forcing = np.vstack([r[:, :-1], np.diff(r, axis=1)])
            S_rem = _solve(runs, steps.size, coef_nl, forcing, zero)
            passes += 1
            new = X_lin + V_need @ S_rem
            change = float(np.abs(new - X_need).max())
            X_need = new
            if not np.isfinite(change) or (last is not None and passes > 4 and change > last):
                raise ModalError(f"the nonlinear remainder does not converge (pass "
                                      f"{passes}: change {change:.3g})")
            # a contraction by q per pass leaves an error of about change * q / (1 - q)
            q = change / last if last else 1.0
            if change <= tol or (q < 0.5 and change * q / (1 - q) <= tol):
                break
            if passes >= opts.max_passes:
                raise ModalError(f"no convergence in {passes} passes (change "
                                      f"{change:.3g}, tolerance {tol:.3g})")
            last = change
        S += S_rem
    if not np.array_equal(ends, np.arange(t.size)):
        S, w = S[:, ends], w[ends]
    # column-major, as CasADi takes it (pzh.fastcall then passes it without a copy)
    X = np.empty((model.nx, t.size), order="F")
    X_keep = (S.T @ stacked(form.V).T).T + form.x_ref[form.keep, None]
    X[:iw], X[iw + 1:] = X_keep[:iw], X_keep[iw:]
    X[iw] = w
    return ModalRun(X=X, passes=passes, change=change, condition=form.condition)
