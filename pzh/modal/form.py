"""The modal form of the unit at one valve state: the eigenbasis of a linearisation and the
nonlinear remainder's pieces (Jacobians, the rows affine in some states), and the phi
functions of the exponential integrator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from pzh.fastcall import call
from pzh.modal.store import modal_store
from pzh.model import UnitModel


class ModalError(RuntimeError):
    """The nonlinear remainder did not converge; integrate with IDAS instead."""


@dataclass(frozen=True)
class ModalOptions:
    h_max: float = 8e-4
    """Longest step [s]: the grid is subdivided where its intervals are longer, and equal
    intervals at one drive rate are one step where they fit (the grid points inside it are
    part steps of the same integrator). On the default rig at 10-90 Hz the true error at 800 us
    is that at 200 us within 40 % (the fixed point's tolerance dominates it; at 1.6 ms it is
    up to 2x), and the estimate that shortens the steps is at least 0.6 of the truth up to
    800 us (at 1.6 ms it falls to 0.24 of it at 30 Hz; docs/numerics.md)."""
    max_passes: int = 30
    max_refinements: int = 4
    relinearise: bool = True
    """Linearise at the mean state of the linear response rather than at the start."""
    error_factor: float = 10.0
    """The estimated global error of the remainder's interpolation is held to this times the
    tolerances, in IDAS's weighted RMS norm (IDAS's own global error at the same tolerances
    is 40-800 times them in that norm on the default rig's runs; docs/numerics.md)."""
    output_share: float = 0.1
    """Modes whose bounded contributions together move no state by more than this times the
    absolute tolerance are left out of the states on the output grid (O(states x modes) per
    point, the one cost that grows faster than the lumps); the iteration keeps them all. At
    0.1 (the run's own error is 2-8 atol in IDAS's norm, IDAS's about 300) 13 of 38 modes
    at x1 and 134 of 276 at x8 (the lines' fast modes, barely excited); 0.01: 10 and 103."""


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
    V_need: np.ndarray  # need x modes (complex, weighted as V; zero in the drive state's row)
    coupling: np.ndarray  # modes x varying entries of dr/dx: eps = coupling @ them
    remainder: ca.Function | None  # (x_need, u, p) -> the nonlinear rows of the ODE
    p: np.ndarray
    u_ref: np.ndarray
    lin_nl: np.ndarray  # the rows' linearisation: rows x (need, rate, 1), in x - x_ref
    condition: float  # of V (about 400 on the default rig)


@dataclass(frozen=True)
class Symbolic:
    """The model-level pieces, built once per model (:func:`symbolic`)."""

    jac: ca.Function  # (t, x, u, p) -> J = d(dx/dt)/d(x, rate), f = dx/dt
    nl: np.ndarray  # the nonlinear rows (full-x indices)
    iw: int  # the drive state
    need: np.ndarray  # the states the nonlinear rows read (full-x indices)
    remainder: ca.Function | None = None  # (x_need, u, p) -> f: the nonlinear rows
    split: ca.Function | None = None  # (x_need, u, p) -> a, B: f = a(s) + B(s) y
    split_entries: tuple[tuple[int, int], ...] = ()  # (row, need index) of every B entry
    jac_entries: np.ndarray | None = None  # the entries of vec(dr/dx^T) that vary
    jac_nl: ca.Function | None = None  # (x_need, u, p) -> J: those entries


def symbolic(model: UnitModel) -> Symbolic:
    """Jacobians, the nonlinear rows and their split into a part affine in some states with
    coefficients of the others, built once and kept in the model's :class:`ModalStore`."""
    store = modal_store(model)
    if store.symbolic is None:
        store.symbolic = _build_symbolic(model)
    return store.symbolic


def _build_symbolic(model: UnitModel) -> Symbolic:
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
    jac = ca.Function("modal_jac", [t, x, u, p], [ca.densify(J), ca.densify(f)],
                      ["t", "x", "u", "p"], ["J", "f"])
    if not nl:
        return Symbolic(jac=jac, nl=np.zeros(0, dtype=int), iw=iw, need=np.zeros(0, dtype=int))
    # the nonlinear rows as functions of the states they depend on (t = 0: time enters
    # only through the openings' slopes, zero here)
    f_nl = ca.substitute(f[nl], t, 0.0)
    need = sorted({int(j) for j in ca.jacobian(f_nl, x).sparsity().get_col()})
    xn = x[need]
    B = ca.SX.zeros(len(nl), len(need))
    entries = []
    for r in range(len(nl)):
        for j in _affine_in(f_nl[r], [x[k] for k in need]):
            B[r, j] = ca.jacobian(f_nl[r], xn[j])
            entries.append((r, j))
    remainder = ca.Function("modal_nonlinear_rows", [xn, u, p], [ca.densify(f_nl)],
                            ["x", "u", "p"], ["f"])
    # f = a(s) + B(s) y with y the states a row is affine in (B zero elsewhere); the
    # Jacobian for the modes' own share of the remainder
    split = ca.Function("modal_affine_split", [xn, u, p],
                        [ca.densify(f_nl - ca.mtimes(B, xn)),
                         ca.densify(ca.vertcat(*[B[r, j] for r, j in entries]))],
                        ["x", "u", "p"], ["a", "B"])
    # only the entries of dr/dx that vary (row by row, as vec(J^T) orders them)
    JT = ca.vec(ca.densify(ca.jacobian(f_nl, xn)).T)
    vary = [k for k in range(JT.numel()) if ca.depends_on(JT[k], ca.vertcat(xn, u[0]))]
    jac_nl = ca.Function("modal_nonlinear_jacobian", [xn, u, p], [ca.densify(JT[vary])],
                         ["x", "u", "p"], ["J"])
    return Symbolic(jac=jac, nl=np.array(nl, dtype=int), iw=iw, need=np.array(need, dtype=int),
                    remainder=remainder, split=split, split_entries=tuple(entries),
                    jac_entries=np.array(vary, dtype=int), jac_nl=jac_nl)


def _affine_in(f: ca.SX, xs: list) -> list[int]:
    """Indices of the ``xs`` in which ``f`` is affine jointly (no square, no cross term)."""
    y = [j for j, v in enumerate(xs) if ca.depends_on(f, v)
         and not ca.depends_on(ca.jacobian(f, v), v)]
    while y:
        Jy = ca.jacobian(f, ca.vertcat(*[xs[j] for j in y]))
        bad = [j for j in y if ca.depends_on(Jy, xs[j])]
        if not bad:
            break
        y.remove(bad[0])
    return y


def modal_form(model: UnitModel, x_ref: np.ndarray, u_ref: np.ndarray,
               p: np.ndarray) -> ModalForm:
    """Linearise at ``(x_ref, u_ref)`` (``u_ref[0]``, the rate, zero) and diagonalise; the
    last eight points and parameter sets are kept on the model."""
    sym = symbolic(model)
    key = (x_ref.tobytes(), u_ref.tobytes(), p.tobytes())
    return modal_store(model).forms.get(key, lambda: _diagonalise(model, sym, x_ref, u_ref, p))


def _diagonalise(model: UnitModel, sym: Symbolic, x_ref: np.ndarray, u_ref: np.ndarray,
                 p: np.ndarray) -> ModalForm:
    nx, iw, nl, need = model.nx, sym.iw, sym.nl, sym.need
    res = call(sym.jac, {"t": 0.0, "x": x_ref, "u": u_ref, "p": p}, ["J", "f"])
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
    weight = np.where(upper, 2.0, 1.0)[pick]
    V_p = V[:, pick] * weight
    W_p, lam_p = W[pick], lam[pick]
    beta = W_p @ np.column_stack([J[keep, iw], J[keep, nx], f0[keep]])
    keep_pos = {int(k): i for i, k in enumerate(keep)}
    V_need = np.zeros((need.size, lam_p.size), complex)
    for j, i in enumerate(need):
        if int(i) != iw:
            V_need[j] = V_p[keep_pos[int(i)]]
    W_nl = W_p[:, [keep_pos[int(i)] for i in nl]]
    if nl.size:
        lin_nl = np.hstack([J[np.ix_(nl, need)], J[nl, nx:nx + 1], f0[nl, None]])
        # eps_k = W_k (dr/dx) V_k, with V_k the unweighted eigenvector
        coupling = (W_nl[:, :, None] * (V_need / weight).T[:, None, :]).reshape(
            lam_p.size, -1)[:, sym.jac_entries]
    else:
        lin_nl, coupling = np.zeros((0, 0)), np.zeros((lam_p.size, 0), complex)
    return ModalForm(
        keep=keep, iw=iw, lam=lam_p, V=V_p, W=W_p, beta=beta, x_ref=x_ref.copy(),
        nl=nl, W_nl=W_nl, need=need, V_need=V_need, coupling=coupling,
        remainder=sym.remainder, p=p.copy(),
        u_ref=u_ref.copy(), lin_nl=lin_nl, condition=condition,
    )


def phi_functions(s: np.ndarray, kmax: int) -> np.ndarray:
    """``phi_0 .. phi_kmax`` at ``s`` (stacked on a new first axis): ``phi_0 = e^s``,
    ``phi_k(s) = sum_j s^j / (j + k)!``; the series below ``|s| = 1`` (then down by
    ``phi_k = s phi_(k+1) + 1/k!``), else up by ``phi_(k+1) = (phi_k - 1/k!)/s``."""
    s = np.asarray(s, complex)
    out = np.empty((kmax + 1,) + s.shape, complex)
    small = np.abs(s) < 1.0
    safe = np.where(small, 1.0, s)
    out[0] = np.exp(s)
    for k in range(1, kmax + 1):
        out[k] = (out[k - 1] - 1.0 / math.factorial(k - 1)) / safe
    top = sum(s ** j / math.factorial(j + kmax) for j in range(18))
    series = [top]
    for k in range(kmax - 1, -1, -1):
        series.append(s * series[-1] + 1.0 / math.factorial(k))
    series = series[::-1]
    for k in range(kmax + 1):
        out[k] = np.where(small, series[k], out[k])
    return out

