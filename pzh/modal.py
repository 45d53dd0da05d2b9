"""Modal integration of the unit at a fixed valve state (one-sided oscillation, both closed,
both open): the linear network exact, the few nonlinear terms by their step moments, the
error estimated.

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
    phi_k(s) = sum_j s^j / (j + k)!.

``I`` is constant and ``w`` linear on every step, so the linear part is exact at any step
size, however lightly damped the 3-250 kHz lump modes. The remainder is iterated to a fixed
point (``r`` from the last trajectory, solve, repeat). How it enters each step decides the
accuracy, because its fast part (a lump's ringing times a slowly moving chamber volume) is
not resolved by the step:

- every nonlinear row is affine in some of the states it reads (a chamber's pressure rate in
  its flow and piston velocity; the piston's acceleration in the pressures), with
  coefficients that depend on the others (the piston position: slow). The exact mean and
  first moment of those states over every step follow from the modal solution (phi3..phi5),
  so the remainder's mean and first moment over the step are exact up to the coefficients'
  variation, and the step's forcing is the line with those two moments. Sampling the product
  at the step ends instead aliases a lump mode near a multiple of the sampling rate to a slow
  forcing (30 Hz on 83 us steps: 0.37 um in x_c).
- the part of every mode's remainder proportional to the mode itself (the mode's frequency
  and damping shifted by the moving volume, ``eps = W dr/dx V``, from the step's mean
  state) is moved into the mode's exponent, ``e^((lam + eps) h)``, where it is exact: as a
  forcing it would resonate with the mode it comes from (the 13 kHz mode, damping ratio
  0.004, rings for 150 cycles after every drive corner).

The error left is the remainder's curvature over a step: the defect at every step's middle
(the remainder there minus the line), as a quadratic with zero mean and first moment,
propagated through the unit, estimates it; the steps are shortened until it is within bounds
(:func:`integrate`). Steps take up to 800 us of equal grid intervals; the grid points inside
a step are part steps of the same integrator (dense output), and the states on the grid are
built from the modes whose bounded contributions matter. A remainder that does not contract
(the polytropic law near the pressure floor) raises :class:`ModalError`, and
:func:`pzh.simulate.simulate` hands the run to IDAS. docs/numerics.md has the measurements
behind every choice.

One module, longer than 600 lines: the numba loops (sweep, moments, dense output, error)
and the passes that call them share the step classes, the buffers and the layout of the
moments, and are read together.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numba
import numpy as np
from threadpoolctl import ThreadpoolController

from pzh.compiled import evaluate
from pzh.fastcall import call
from pzh.model import U_ROW, UnitModel, remember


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
    memo: dict  # accepted step plans (splittings and groups) by grid (the last 16)


def _symbolic(model: UnitModel) -> dict:
    """The model-level pieces, built once: Jacobians, the nonlinear rows and their split into
    a part affine in some states with coefficients of the others."""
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
        xn = x[need]
        B = ca.SX.zeros(len(nl), len(need))
        entries = []
        for r in range(len(nl)):
            for j in _affine_in(f_nl[r], [x[k] for k in need]):
                B[r, j] = ca.jacobian(f_nl[r], xn[j])
                entries.append((r, j))
        out["need"] = np.array(need, dtype=int)
        out["remainder"] = ca.Function("modal_nonlinear_rows", [xn, u, p], [ca.densify(f_nl)],
                                       ["x", "u", "p"], ["f"])
        # f = a(s) + B(s) y with y the states a row is affine in (B zero elsewhere); the
        # Jacobian for the modes' own share of the remainder
        out["split"] = ca.Function("modal_affine_split", [xn, u, p],
                                   [ca.densify(f_nl - ca.mtimes(B, xn)),
                                    ca.densify(ca.vertcat(*[B[r, j] for r, j in entries]))],
                                   ["x", "u", "p"], ["a", "B"])
        out["split_entries"] = entries
        # only the entries of dr/dx that vary (row by row, as vec(J^T) orders them)
        JT = ca.vec(ca.densify(ca.jacobian(f_nl, xn)).T)
        vary = [k for k in range(JT.numel()) if ca.depends_on(JT[k], ca.vertcat(xn, u[0]))]
        out["jac_entries"] = np.array(vary, dtype=int)
        out["jac_nl"] = ca.Function("modal_nonlinear_jacobian", [xn, u, p],
                                    [ca.densify(JT[vary])], ["x", "u", "p"], ["J"])
    model._cache["modal"] = out
    return out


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
    sym = _symbolic(model)
    key = (x_ref.tobytes(), u_ref.tobytes(), p.tobytes())
    return remember(model._cache, "modal_form", key,
                    lambda: _diagonalise(model, sym, x_ref, u_ref, p), keep=8)


def _diagonalise(model: UnitModel, sym: dict, x_ref: np.ndarray, u_ref: np.ndarray,
                 p: np.ndarray) -> ModalForm:
    nx, iw, nl, need = model.nx, sym["iw"], sym["nl"], sym["need"]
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
            lam_p.size, -1)[:, sym["jac_entries"]]
    else:
        lin_nl, coupling = np.zeros((0, 0)), np.zeros((lam_p.size, 0), complex)
    return ModalForm(
        keep=keep, iw=iw, lam=lam_p, V=V_p, W=W_p, beta=beta, x_ref=x_ref.copy(),
        nl=nl, W_nl=W_nl, need=need, V_need=V_need, coupling=coupling,
        remainder=sym["remainder"], p=p.copy(),
        u_ref=u_ref.copy(), lin_nl=lin_nl, condition=condition, memo={},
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


@dataclass(frozen=True)
class _Steps:
    """The fine grid: its steps fall into a few classes of equal length, each with its
    phi functions (``phi[k, mode, class]``, k = 0..5)."""

    h: np.ndarray  # every step [s]
    cls: np.ndarray  # class of every step
    lam: np.ndarray
    phi: np.ndarray

    @classmethod
    def of(cls, h: np.ndarray, lam: np.ndarray) -> _Steps:
        # lengths equal to 1e-9 count as equal (float grids differ in the last bits)
        key = np.round(np.log(h) / 1e-9).astype(np.int64)
        uniq, first, which = np.unique(key, return_index=True, return_inverse=True)
        s = lam[:, None] * h[first][None, :]
        return cls(h=h, cls=which.astype(np.int64), lam=lam, phi=phi_functions(s, 5))


# --- compiled loops over modes and steps (numba). ``eps[m, j]`` shifts mode m's exponent on
# step j (for the modes ``shifted``; their phi functions are computed on every step, the
# others' are their step class's). States and
# moments are stacked real over imaginary (2M rows), as the projections onto states take them.

_SERIES5 = tuple(1.0 / math.factorial(j + 5) for j in range(14))


@numba.njit(cache=True, inline="always")
def _phi_at(s):
    """phi_0 .. phi_5 at one point s (as :func:`phi_functions`)."""
    if s.real * s.real + s.imag * s.imag < 1.0:
        p5 = 0j
        for j in range(13, -1, -1):  # Horner on sum_j s^j / (j + 5)!
            p5 = p5 * s + _SERIES5[j]
        p4 = s * p5 + 1.0 / 24.0
        p3 = s * p4 + 1.0 / 6.0
        p2 = s * p3 + 0.5
        p1 = s * p2 + 1.0
        return s * p1 + 1.0, p1, p2, p3, p4, p5
    p0 = np.exp(s)
    inv = 1.0 / s
    p1 = (p0 - 1.0) * inv
    p2 = (p1 - 1.0) * inv
    p3 = (p2 - 0.5) * inv
    p4 = (p3 - 1.0 / 6.0) * inv
    return p0, p1, p2, p3, p4, (p4 - 1.0 / 24.0) * inv


@numba.njit(cache=True, inline="always")
def _phis(ph, lam, eps, shifted, m, j, c, hj):
    """phi_0 .. phi_5 of mode m on step j (length ``hj``): its own where its exponent is
    shifted, else its step class's (``ph = phi[:, m, :]``)."""
    if shifted[m]:
        return _phi_at((lam[m] + eps[m, j]) * hj)
    return ph[0, c], ph[1, c], ph[2, c], ph[3, c], ph[4, c], ph[5, c]


def _sweep_loop(phi, lam, cls, h, eps, shifted, g0, dg, z0, S, mom, moments):
    """``z[j+1] = e^((lam + eps) h) z[j] + h (phi1 g0 + phi2 dg)`` for every mode from
    ``z0``, into ``S`` (2M x steps+1) (``eps`` only where ``shifted``); with ``moments`` also
    the means of ``u^q z`` over every step (``u`` the step's fraction, q = 0, 1, 2) into
    ``mom`` (3 x 2M x steps), from the q-fold integrals over the step ``E_q = h^q (phi_q z +
    h phi_(q+1) g0 + h phi_(q+2) dg)``: ``mean z = E_1/h``, ``mean u z = (E_1 - E_2/h)/h``,
    ``mean u^2 z = (E_1 - 2 E_2/h + 2 E_3/h^2)/h``."""
    M, n = g0.shape
    for m in numba.prange(M):
        ph = phi[:, m, :]
        z = z0[m]
        S[m, 0], S[M + m, 0] = z.real, z.imag
        for j in range(n):
            c, hj = cls[j], h[j]
            p0, p1, p2, p3, p4, p5 = _phis(ph, lam, eps, shifted, m, j, c, hj)
            a, b = hj * g0[m, j], hj * dg[m, j]
            if moments:
                e1 = p1 * z + p2 * a + p3 * b
                e2 = p2 * z + p3 * a + p4 * b
                e3 = p3 * z + p4 * a + p5 * b
                v1, v2 = e1 - e2, e1 - 2.0 * e2 + 2.0 * e3
                mom[0, m, j], mom[0, M + m, j] = e1.real, e1.imag
                mom[1, m, j], mom[1, M + m, j] = v1.real, v1.imag
                mom[2, m, j], mom[2, M + m, j] = v2.real, v2.imag
            z = p0 * z + p1 * a + p2 * b
            S[m, j + 1], S[M + m, j + 1] = z.real, z.imag


def _coupling_loop(C, dJ, candidates, eps, eps_max):
    """Every mode's own share of the remainder on every step, ``eps = C @ dJ`` (``dJ`` steps x
    the varying entries of dr/dx), and its largest magnitude per mode; only for the
    ``candidates`` (zero for the others)."""
    M, n = eps.shape
    Q = C.shape[1]
    for m in numba.prange(M):
        top = 0.0
        if not candidates[m]:
            eps_max[m] = 0.0
            continue
        for j in range(n):
            e = 0j
            for q in range(Q):
                e += C[m, q] * dJ[j, q]
            eps[m, j] = e
            top = max(top, abs(e))
        eps_max[m] = top


def _lines_loop(W, D0, D1, eps, shifted, mom, g0_d, dg_d, g0, dg):
    """Every mode's forcing on every step, the drive's plus the remainder's line: from the
    rows' mean and first moment ``D0, D1`` less the mode's own share ``eps z`` (where it is
    ``shifted`` into the exponent), the line ``c0 + c1 u`` with the same two moments (``c1 =
    12 (R1 - R0/2)``, ``c0 = R0 - c1/2``)."""
    M, n = g0.shape
    R = W.shape[1]
    for m in numba.prange(M):
        for j in range(n):
            r0, r1 = 0j, 0j
            if shifted[m]:
                r0 = -eps[m, j] * (mom[0, m, j] + 1j * mom[0, M + m, j])
                r1 = -eps[m, j] * (mom[1, m, j] + 1j * mom[1, M + m, j])
            for r in range(R):
                r0 += W[m, r] * D0[j, r]
                r1 += W[m, r] * D1[j, r]
            c1 = 12.0 * (r1 - 0.5 * r0)
            g0[m, j] = g0_d[m, j] + r0 - 0.5 * c1
            dg[m, j] = dg_d[m, j] + c1


def _inner_loop(table, lam, key, step, frac, h, eps, shifted, g0, dg, S, modes, out):
    """The ``modes`` at points of the steps, point i on step ``step[i]`` at the fraction
    ``frac[i]`` (a part step of the same integrator, from the step's start in ``S``; phi
    functions from ``table[:, mode, key[i]]``; at the fraction 0 the step's start itself)
    into ``out`` (2 modes x points, stacked). A shifted mode's ``e^(s u)`` goes along a step
    by one factor ``e^(s du)`` per equal increment of the fraction (one exponential per step
    instead of one per point), its ``phi_1, phi_2`` from it by the recurrence where ``|s u| >=
    1`` (below, the series)."""
    M, K = g0.shape[0], modes.size
    for q in numba.prange(K):
        m = modes[q]
        ph = table[:, m, :]
        pj, pf, du, E, unit = -1, 0.0, -1.0, 1.0 + 0j, 1.0 + 0j
        for i in range(step.size):
            j, f = step[i], frac[i]
            if f == 0.0:
                out[q, i], out[K + q, i] = S[m, j], S[M + m, j]
                continue
            ht = f * h[j]
            if shifted[m]:
                s = (lam[m] + eps[m, j]) * h[j]
                if j != pj:  # a new step (its own s): from its start
                    pj, pf, du, E = j, 0.0, -1.0, 1.0 + 0j
                if f - pf != du:
                    du = f - pf
                    unit = np.exp(s * du)
                E *= unit
                pf = f
                su = s * f
                if su.real * su.real + su.imag * su.imag >= 1.0:
                    p0 = E
                    p1 = (E - 1.0) / su
                    p2 = (p1 - 1.0) / su
                else:
                    p0, p1, p2, _, _, _ = _phi_at(su)
            else:
                p0, p1, p2 = ph[0, key[i]], ph[1, key[i]], ph[2, key[i]]
            z = S[m, j] + 1j * S[M + m, j]
            v = p0 * z + ht * (p1 * g0[m, j] + f * p2 * dg[m, j])
            out[q, i], out[K + q, i] = v.real, v.imag


def _amplitude_loop(lam, h, eps, shifted, g0, dg, S, out):
    """A bound of every mode's magnitude anywhere in the steps: at the fraction u of step j,
    ``z = phi_0(us) z_j + u h (phi_1(us) g0 + u phi_2(us) dg)`` (``s = lam h``). With
    ``|phi_k| <= g / k!`` for ``g`` the largest ``|e^(su)|``, ``|z| <= g (|z_j| + h |g0| + h
    |dg| / 2)``; for a decaying mode also ``u h |phi_1(us)| = |e^(us) - 1| / |lam| <= 2 /
    |lam|`` and ``u^2 h |phi_2(us)| = u |phi_1(us) - 1| / |lam| <= 2 / |lam|`` (the fast
    modes follow their forcing: ``|z| ~ |g0 / lam|``)."""
    M, n = g0.shape
    for m in numba.prange(M):
        top = 0.0
        for j in range(n):
            s = lam[m] + (eps[m, j] if shifted[m] else 0.0)
            a, b = h[j], 0.5 * h[j]
            if s.real <= 0.0:
                grow = 1.0
                a, b = min(a, 2.0 / abs(s)), min(b, 2.0 / abs(s))
            else:
                grow = math.exp(s.real * h[j])
            z = math.hypot(S[m, j], S[M + m, j])
            top = max(top, grow * (z + a * abs(g0[m, j]) + b * abs(dg[m, j])))
        out[m] = max(top, math.hypot(S[m, n], S[M + m, n]))


def _error_loop(phi, lam, cls, h, eps, shifted, W, r, mid, g0, dg, g0_d, dg_d, S):
    """The estimated error of the lines: the remainder ``r`` (steps x rows) at every step's
    middle less the mode's own share and less the line there is the defect; a quadratic
    ``c2 (1 - 6u + 6u^2)`` with zero mean and first moment is ``-c2/2`` there. Its response,
    from zero, into ``S`` (2M x steps+1)."""
    M, n = g0.shape
    R = W.shape[1]
    for m in numba.prange(M):
        ph = phi[:, m, :]
        z = 0j
        S[m, 0], S[M + m, 0] = 0.0, 0.0
        for j in range(n):
            c, hj = cls[j], h[j]
            p0, p1, p2, p3, _, _ = _phis(ph, lam, eps, shifted, m, j, c, hj)
            defect = 0j
            if shifted[m]:
                defect = -eps[m, j] * (mid[m, j] + 1j * mid[M + m, j])
            for q in range(R):
                defect += W[m, q] * r[j, q]
            # the line at the middle: c0 + c1/2 = (g0 - g0_d) + (dg - dg_d)/2
            defect -= (g0[m, j] - g0_d[m, j]) + 0.5 * (dg[m, j] - dg_d[m, j])
            z = p0 * z - 2.0 * hj * (p1 - 6.0 * p2 + 12.0 * p3) * defect
            S[m, j + 1], S[M + m, j + 1] = z.real, z.imag


def _mean_loop(phi, cls, h, beta, drive, z0, out):
    """Every mode of the linear response (no remainder) integrated over the steps (the
    step's mean ``phi_1 z + h phi_2 g0 + h phi_3 dg`` times its length, as in
    :func:`_sweep_loop`), into ``out``; the forcing ``beta @ (w - w_r, I, 1)`` formed step
    by step from ``drive`` (3 x steps: w - w_r at the step's start, I, dw) rather than stored
    (it and the modes on every point cost more to write than to form)."""
    M, n = z0.size, h.size
    for m in numba.prange(M):
        z = z0[m]
        acc = 0j
        for j in range(n):
            c, hj = cls[j], h[j]
            a = hj * (beta[m, 0] * drive[0, j] + beta[m, 1] * drive[1, j] + beta[m, 2])
            b = hj * beta[m, 0] * drive[2, j]
            acc += hj * (phi[1, m, c] * z + phi[2, m, c] * a + phi[3, m, c] * b)
            z = phi[0, m, c] * z + phi[1, m, c] * a + phi[2, m, c] * b
        out[m] = acc


_jit = numba.njit(cache=True, nogil=True, parallel=True)
_sweep_kernel = _jit(_sweep_loop)
_coupling_kernel = _jit(_coupling_loop)
_lines_kernel = _jit(_lines_loop)
_inner_kernel = _jit(_inner_loop)
_amplitude_kernel = _jit(_amplitude_loop)
_error_kernel = _jit(_error_loop)
_mean_kernel = _jit(_mean_loop)


@dataclass
class ModalRun:
    X: np.ndarray  # scaled states on the grid
    passes: int  # solves of the modal system (1 = linear, no remainder)
    change: float  # largest state change in the last pass (scaled units)
    condition: float
    error: float = 0.0  # estimated global error of the interpolation, weighted RMS
    steps: int = 0  # fine steps taken
    refinements: int = 0
    need: np.ndarray | None = None  # the states the remainder reads (full-x indices)
    trace: np.ndarray | None = None  # those states at the run's end after every pass
    plan: tuple[np.ndarray, np.ndarray] | None = None  # the accepted steps (integrate's plan)


class _Scratch:
    """Scratch arrays kept on a model between modal runs, by shape and type (those of its
    last run): a fresh page costs about 2 us on the machines measured, so the 5 800 page
    faults of a 1 s run at 50 Hz cost 12 ms, more than some of the loops that fill them.
    Concurrent runs lease different arrays."""

    def __init__(self) -> None:
        self.free: dict[tuple, list[np.ndarray]] = {}
        self.lock = threading.Lock()


class _Lease:
    """The scratch arrays of one run: ``lease(shape, dtype)`` is ``np.empty`` from the pool;
    :meth:`release` gives them back when the run is done with them."""

    def __init__(self, pool: _Scratch) -> None:
        self.pool, self.taken = pool, []

    def __call__(self, shape: tuple, dtype: type = float) -> np.ndarray:
        key = (tuple(shape), np.dtype(dtype).str)
        with self.pool.lock:
            stack = self.pool.free.get(key)
            a = stack.pop() if stack else None
        if a is None:
            a = np.empty(shape, dtype)
        self.taken.append(a)
        return a

    def release(self) -> None:
        keys = {(a.shape, a.dtype.str) for a in self.taken}
        with self.pool.lock:
            for key in [k for k in self.pool.free if k not in keys]:
                del self.pool.free[key]  # another grid's: the next run is likely this one's
            for a in self.taken:
                stack = self.pool.free.setdefault((a.shape, a.dtype.str), [])
                if len(stack) < 2:
                    stack.append(a)
        self.taken = []


def _lease(model: UnitModel) -> _Lease:
    return _Lease(model._cache.setdefault("modal_scratch", _Scratch()))


def _stacked(V: np.ndarray) -> np.ndarray:
    """``V_s`` with ``Re(V z) = V_s @ S`` for ``S`` stacked real over imaginary."""
    return np.hstack([V.real, -V.imag])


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
              plan: tuple[np.ndarray, np.ndarray] | None = None) -> ModalRun:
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
    start = modal_form(model, x0, u_ref, p)
    sub = np.ones(h.size, dtype=int)
    hs, rate = _fine_steps(h, U[0], (sub, _groups(h, U[0], sub, 8e-4)))[:2]
    form = modal_form(model, _mean_state(model, start, hs, rate, x0), u_ref, p)
    with _ONE_THREAD_BLAS, np.errstate(over="ignore", invalid="ignore"):
        return [_integrate(model, form, t, U, x0, (sub, _groups(h, U[0], sub, h_max)), tol,
                           rtol, 30, limit=0.0) for h_max in h_maxes]


def _integrate_run(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
                   p: np.ndarray, tol: float, rtol: float, opts: ModalOptions,
                   given: tuple[np.ndarray, np.ndarray] | None = None) -> ModalRun:
    slopes = U[[U_ROW["b_A"], U_ROW["b_B"]]]
    if U.shape[0] > 1 and (np.ptp(U[1:], axis=1).max() > 0 or np.abs(slopes).max() > 0):
        raise ValueError("modal integration needs fixed valve openings (no valve switching)")
    x0 = np.asarray(x0, float)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    form = modal_form(model, x0, u_ref, p)
    h = np.diff(t)
    key = (t.tobytes(), U[0].tobytes(), x0.tobytes(), tol, rtol, opts.h_max)
    plan = given or form.memo.get("plan", {}).get(key)
    if plan is None:
        sub = np.maximum(1, np.ceil(h / opts.h_max - 1e-9).astype(int))
        plan = sub, _groups(h, U[0], sub, opts.h_max)
    start = form
    if form.remainder is not None and opts.relinearise:
        # linearise at the run's mean state (from the linear response): the remainder, and
        # with it the interpolation error and the passes, is about halved on the default rig
        hs, rate = _fine_steps(h, U[0], plan)[:2]
        form = modal_form(model, _mean_state(model, form, hs, rate, x0), u_ref, p)
    for k in range(opts.max_refinements + 1):
        run = _integrate(model, form, t, U, x0, plan, tol, rtol, opts.max_passes,
                         opts.error_factor, opts.output_share)
        run.plan = plan
        if given is not None:
            return run
        if run.error <= opts.error_factor:
            run.refinements = k
            remember(start.memo, "plan", key, lambda plan=plan: plan, keep=16)
            return run
        # shorter steps everywhere (the error goes as h^2 or faster): first smaller groups
        sub, span = plan
        factor = max(2, int(np.ceil((run.error / (0.8 * opts.error_factor)) ** 0.5)))
        if span.max() > 1:
            longest = np.add.reduceat(h, np.flatnonzero(span)).max()
            plan = sub, _groups(h, U[0], sub, longest / factor)
        else:
            plan = sub * factor, span
    raise ModalError(f"the nonlinear terms change too fast for their interpolation "
                     f"(estimated error {run.error:.3g} x tolerance after "
                     f"{opts.max_refinements} refinements)")


@numba.njit(cache=True)
def _groups(h, U0, sub, h_max):
    """How many grid intervals every step takes, at the interval it starts (0 inside a
    group): consecutive intervals of equal length and one drive rate (to 1e-9: a float grid
    differs in the last bits), none subdivided, together within ``h_max``; greedily from the
    start. The grid points inside a group are points of its step (:func:`_inner_loop`)."""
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


def _drive(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
           x0: np.ndarray, lease: _Lease) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drive state on the steps ``h`` (integrated from its rate, as the DAE does) and the
    linear forcing of every mode: at each step's start (``g0``) and its change over the step
    (``dg``), from ``beta @ (w - w_r, I, 1)``."""
    w, drive = _drive_state(model, form, h, rate, x0)
    shape = (form.lam.size, h.size)
    g0 = np.matmul(form.beta, np.vstack([drive[:2], np.ones_like(rate)]),
                   out=lease(shape, complex))
    return w, g0, np.multiply.outer(form.beta[:, 0], drive[2], out=lease(shape, complex))


def _drive_state(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
                 x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The drive state ``w`` on the steps ``h``, integrated from its rate as the DAE does,
    and per step ``(w - w_r at its start, I, dw)`` (3 x steps)."""
    iw = form.iw
    w = np.concatenate([[x0[iw]], x0[iw] + np.cumsum(rate * h / model.x_scale[iw])])
    return w, np.vstack([w[:-1] - form.x_ref[iw], rate, np.diff(w)])


def _start(form: ModalForm, x0: np.ndarray) -> np.ndarray:
    """Modal coordinates of the start state."""
    return form.W @ (x0[form.keep] - form.x_ref[form.keep])


def _no_shift(M: int) -> tuple[np.ndarray, np.ndarray]:
    """``(eps, shifted)`` for no mode shifted (``eps`` is then never read)."""
    return np.zeros((1, 1), complex), np.zeros(M, dtype=np.bool_)


def _sweep(steps: _Steps, shift: tuple[np.ndarray, np.ndarray] | None, g0: np.ndarray,
           dg: np.ndarray, z0: np.ndarray, moments: bool = False,
           out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The modes on the fine grid (stacked real over imaginary) and, if asked, their step
    moments (:func:`_sweep_loop`); ``shift`` is ``(eps, shifted)``, None for none. ``out``
    are arrays to fill (reused from pass to pass: fresh pages of tens of MB cost more than
    the loop)."""
    M, n = z0.size, steps.h.size
    if out is None:
        out = np.empty((2 * M, n + 1)), np.empty((3, 2 * M, n) if moments else (3, 1, 1))
    S, mom = out
    eps, shifted = shift or _no_shift(M)
    _sweep_kernel(steps.phi, steps.lam, steps.cls, steps.h, eps, shifted, g0, dg,
                  z0.astype(complex), S, mom, moments)
    return S, mom


def _inner(steps: _Steps, last: tuple, S: np.ndarray, step: np.ndarray, frac: np.ndarray,
           out: np.ndarray, modes: np.ndarray | None = None) -> np.ndarray:
    """The ``modes`` (default all) at points of the steps (step ``step[i]`` at the fraction
    ``frac[i]``, :func:`_inner_loop`) into ``out``, from a pass's ``last = (shift, g0,
    dg)``: their phi functions per distinct (step class, fraction)."""
    shift, g0, dg = last
    M = g0.shape[0]
    modes = np.arange(M) if modes is None else modes
    eps, shifted = shift or _no_shift(M)
    inside = np.minimum(step, steps.h.size - 1)  # (the last point: fraction 0)
    _, first, key = np.unique(np.round(frac * 1e9).astype(np.int64) * (steps.cls.max() + 1)
                              + steps.cls[inside], return_index=True, return_inverse=True)
    s = steps.lam[:, None] * (frac * steps.h[inside])[first][None, :]
    table, key = phi_functions(s, 2), key.astype(np.int64)
    _inner_kernel(table, steps.lam, key, step, frac, steps.h, eps, shifted, g0, dg, S, modes,
                  out)
    return out


_SHIFT_PHASE = 1e-2


def _shifted_modes(steps: _Steps, eps_max: np.ndarray) -> np.ndarray:
    """The modes whose exponent takes their own share of the remainder: the fast ones
    (``|lam h| > 0.3``; a slower mode takes it as forcing, which the line resolves) whose
    phase it moves by more than 0.01 rad over the time the mode takes to decay (``eps_max`` the
    largest ``|eps|`` of every mode)."""
    hmax = steps.h.max()
    decay = np.maximum(1.0, 1.0 / np.maximum(-steps.lam.real * hmax, 1e-3))
    return (np.abs(steps.lam) * hmax > 0.3) & (eps_max * hmax * decay > _SHIFT_PHASE)


def _mean_state(model: UnitModel, form: ModalForm, h: np.ndarray, rate: np.ndarray,
                x0: np.ndarray) -> np.ndarray:
    """Time average of the linear response on the steps ``h`` (its exact modal solution, by
    every step's mean), rounded to 1e-9 so that repeated runs share one linearisation."""
    iw = form.iw
    w, drive = _drive_state(model, form, h, rate, x0)
    steps = _Steps.of(h, form.lam)
    mean = np.empty(form.lam.size, complex)
    _mean_kernel(steps.phi, steps.cls, h, form.beta, drive, _start(form, x0).astype(complex),
                 mean)
    x = np.empty(model.nx)
    x[form.keep] = form.x_ref[form.keep] + (form.V @ mean).real / h.sum()
    x[iw] = float(0.5 * (w[1:] + w[:-1]) @ h / h.sum())
    return np.round(x, 9)


def _fine_steps(h: np.ndarray, U0: np.ndarray, plan: tuple[np.ndarray, np.ndarray]) -> tuple:
    """The steps of ``plan = (sub, span)`` on the grid intervals ``h``: their lengths, drive
    rates, and per group its first interval, intervals and steps."""
    sub, span = plan
    first = np.flatnonzero(span)  # the first interval of every group
    k, counts = span[first], sub[first]  # its intervals and its steps (one if k > 1)
    hs = np.repeat(np.add.reduceat(h, first) / counts, counts)
    return hs, np.repeat(U0[first], counts), first, k, counts


def _integrate(model: UnitModel, form: ModalForm, t: np.ndarray, U: np.ndarray,
               x0: np.ndarray, plan: tuple[np.ndarray, np.ndarray], tol: float, rtol: float,
               max_passes: int, limit: float = np.inf, output_share: float = 0.1) -> ModalRun:
    """One modal run on the steps of ``plan = (sub, span)``: every grid interval split into
    ``sub`` equal steps, or with the next ``span - 1`` a single step (:func:`_groups`). The
    error estimate is exact where it may exceed ``limit``."""
    iw, lam = form.iw, form.lam
    h = np.diff(t)
    sub = plan[0]
    hs, rate, first, k, counts = _fine_steps(h, U[0], plan)
    fine = np.concatenate([[0], np.cumsum(counts)])  # fine index of every group's start
    # every grid point: a fine point, or inside its group's step at the fraction o/k
    gid = np.repeat(np.arange(first.size), k)  # group of every interval
    o = np.arange(h.size) - first[gid] + 1  # intervals of its group up to the point
    inside = o < k[gid]
    ends = np.concatenate([[0], np.where(inside, fine[gid], fine[gid + 1])])
    frac = np.concatenate([[0.0], np.where(inside, o / k[gid], 0.0)])  # in step ends[i]
    lease = _lease(model)
    w, g0_d, dg_d = _drive(model, form, hs, rate, x0, lease)
    steps = _Steps.of(hs, lam)
    M, n = lam.size, hs.size
    z0 = _start(form, x0)
    buffers = (lease((2 * M, n + 1)),
               lease((3, 2 * M, n) if form.remainder is not None else (3, 1, 1)))
    S, S_err, last, passes, change, trace = _iterate(model, form, steps, rate, w, g0_d,
                                                     dg_d, z0, tol, max_passes, buffers,
                                                     lease)
    Vs = _stacked(form.V)
    # the modes that together move no state by more than output_share x tol are left out
    # of the states on the grid (a bound from every step's start and forcing)
    use = _output_modes(steps, last, S, np.abs(form.V), output_share * tol)
    rows = np.concatenate([use, M + use])
    if frac.any() or sub.max() > 1:  # the grid points among the fine ones
        S_grid = _inner(steps, last, S, ends, frac, lease((rows.size, ends.size)), use)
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
    if S_err is not None:  # at the steps' ends
        weights = (rtol * top + tol)[form.keep]
        error = _error_norm(Vs / weights[:, None], S_err, model.nx, limit)
    lease.release()
    return ModalRun(X=X, passes=passes, change=change, condition=form.condition,
                    error=error, steps=n, need=form.need, trace=trace)


def _output_modes(steps: _Steps, last: tuple, S: np.ndarray, Vabs: np.ndarray,
                  budget: float) -> np.ndarray:
    """The modes the states on the grid are built from: all but the weakest, left out while
    every state's sum of their bounds ``|V_im| max_t |z_m(t)|`` (``Vabs = |V|``;
    :func:`_amplitude_loop`) stays within ``budget``, weakest first (by their largest
    bound), so that leaving them out moves no state by more than it."""
    shift, g0, dg = last
    eps, shifted = shift or _no_shift(g0.shape[0])
    amp = np.empty(g0.shape[0])
    _amplitude_kernel(steps.lam, steps.h, eps, shifted, g0, dg, S, amp)
    bound = Vabs * amp  # states x modes
    order = np.argsort(bound.max(axis=0))
    worst = np.cumsum(bound[:, order], axis=1).max(axis=0)  # nondecreasing
    drop = int(np.searchsorted(worst, budget, side="right"))
    return np.sort(order[drop:])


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


def _iterate(model: UnitModel, form: ModalForm, steps: _Steps, rate: np.ndarray,
             w: np.ndarray, g0_d: np.ndarray, dg_d: np.ndarray, z0: np.ndarray,
             tol: float, max_passes: int, buffers: tuple, lease: _Lease) -> tuple:
    """The fixed point of the remainder on the fine grid: the modes (stacked), their error
    estimate (None without a remainder), the last pass's ``(shift, g0, dg)`` (what points
    inside the steps take: :func:`_inner`), the passes, the last change and the states the
    remainder reads at the run's end after every pass (passes x those states).

    Every pass solves the modes with the remainder from the step moments of the states it
    reads; from the fourth pass on, the moments a pass starts from are Anderson-mixed
    (:func:`_anderson`) from the last two passes'. The iteration stops when a pass changes
    those states by at most ``tol`` at every grid point, or when the last two changes shrink
    by ``q < 0.5`` each and the error left, about ``change q / (1 - q)``, is within ``tol``;
    it gives up when two passes in a row stay above the smallest change so far (the first
    mixed pass may overshoot: at 8x the lumps, 1 s at 50 Hz, the changes run 0.38, 0.11,
    0.020, 0.038, then 0.00078).
    One ratio is not enough: the first pass's change (linear to nonlinear) says little about
    the contraction of the next (with it alone, the 4x-lump rig stopped at 3 passes and 3
    tolerances of x_c error; docs/numerics.md)."""
    passes, change, S_err, last_pass = 1, 0.0, None, (None, g0_d, dg_d)
    S, mom = _sweep(steps, None, g0_d, dg_d, z0, form.remainder is not None, buffers)
    if form.remainder is not None:
        rem = _Remainder(model, form, steps, rate, w, lease)
        X_need = rem.states(S)
        trace = [X_need[:, -1].copy()]
        N = rem.moments(mom)
        rem.own_shares(N)
        history: list[tuple[np.ndarray, np.ndarray]] = []  # (moments in, moments out)
        ratios: list[float] = []
        last = None
        best, since_best = np.inf, 0
        while True:
            g0, dg, shift = rem.forcing(N, mom, g0_d, dg_d)
            S, mom = _sweep(steps, shift, g0, dg, z0, True, buffers)
            passes += 1
            new = rem.states(S)
            trace.append(new[:, -1].copy())
            change = float(np.abs(new - X_need).max())
            X_need = new
            if not np.isfinite(change):
                raise ModalError(f"the nonlinear remainder diverges (pass {passes}): a term "
                                 "too strong for its linearisation, such as seal friction "
                                 "near zero velocity")
            best = min(best, change)
            since_best = 0 if change <= best else since_best + 1
            if passes > 4 and since_best >= 2:
                raise ModalError(f"the nonlinear remainder does not converge (pass {passes}: "
                                 f"change {change:.3g}, two passes above its best "
                                 f"{best:.3g})")
            if last:
                ratios.append(change / last)
            q = max(ratios[-2:]) if len(ratios) >= 2 else 1.0
            if change <= tol or (q < 0.5 and change * q / (1 - q) <= tol):
                break
            if passes >= max_passes:
                raise ModalError(f"no convergence in {passes} passes (change {change:.3g}, "
                                 f"tolerance {tol:.3g})")
            last = change
            N_out = rem.moments(mom)
            history = [*history[-_ANDERSON:], (N, N_out)]
            N = _anderson(history) if len(history) > 1 else N_out
        S_err = rem.error(S, mom, g0_d, dg_d)
        last_pass = (shift, g0, dg)
        return S, S_err, last_pass, passes, change, np.array(trace)
    return S, S_err, last_pass, passes, change, np.zeros((1, 0))


_ANDERSON = 1


def _anderson(history: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Anderson mixing (type II) of a fixed-point iteration ``x -> G(x)`` from its last
    passes ``(x_i, G(x_i))``: ``G(x_k) - sum_i gamma_i (G(x_(i+1)) - G(x_i))`` with ``gamma``
    the least-squares fit of the residual ``f_k = G(x_k) - x_k`` by its differences, the
    secant step in the directions the passes explored. On the 8x-lump rig x_c changes by
    0.0004 um in the fifth pass with it and 0.0022 without (5 passes against 6)."""
    f = [(g - x).ravel() for x, g in history]
    dF = np.array([b - a for a, b in zip(f[:-1], f[1:], strict=False)])
    # the normal equations (a few columns; lstsq's SVD of the tall matrix costs more)
    G, rhs = dF @ dF.T, dF @ f[-1]
    if not (np.isfinite(G).all() and np.isfinite(rhs).all()):
        return history[-1][1]  # a diverging iteration: the next pass's test says so
    gamma = np.linalg.lstsq(G, rhs, rcond=None)[0]
    out = history[-1][1].copy()
    for i, c in enumerate(gamma):
        out -= c * (history[i + 1][1] - history[i][1])
    return out


def _error_norm(Vw: np.ndarray, E: np.ndarray, nx: int, limit: float) -> float:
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


class _Remainder:
    """The nonlinear rows on one fine grid: their forcing of every mode from a trajectory,
    and the error estimate."""

    def __init__(self, model: UnitModel, form: ModalForm, steps: _Steps, rate: np.ndarray,
                 w: np.ndarray, lease: _Lease):
        sym = _symbolic(model)
        self.model, self.form, self.steps, self.w = model, form, steps, w
        self.split, self.jac = sym["split"], sym["jac_nl"]
        n = rate.size
        self.u = np.empty((form.u_ref.size, n))
        self.u[0], self.u[1:] = rate, form.u_ref[1:, None]
        self.Vs = _stacked(form.V_need)
        self.ref = form.x_ref[form.need]
        nn = form.need.size
        self.L, L_rate, L_1 = (form.lin_nl[:, :nn], form.lin_nl[:, nn:nn + 1],
                               form.lin_nl[:, nn + 1:])
        self.lin_const = L_rate * rate + L_1  # rows x steps
        self.u2 = np.hstack([self.u, self.u])
        self.J_ref = form.lin_nl[:, :nn].ravel()[sym["jac_entries"], None]
        self.entries = sym["split_entries"]
        M = form.lam.size
        # reused from pass to pass (fresh pages of tens of MB cost more than the loops)
        self.lease = lease
        self.g0, self.dg = lease((M, n), complex), lease((M, n), complex)
        self.eps, self.eps_max = lease((M, n), complex), np.empty(M)
        self.shifted = np.zeros(M, dtype=np.bool_)
        self.iw_row = (int(np.flatnonzero(form.need == form.iw)[0])
                       if form.iw in form.need else None)

    def states(self, S: np.ndarray) -> np.ndarray:
        """The states the remainder reads, at every fine grid point."""
        X = self.Vs @ S
        X += self.ref[:, None]
        if self.iw_row is not None:
            X[self.iw_row] = self.w
        return X

    def moments(self, mom: np.ndarray) -> np.ndarray:
        """The mean and the first two moments over every step of the states the remainder
        reads (3 x those states x steps), from the modes' (``mom``)."""
        N = np.matmul(self.Vs, mom)  # one batched product: half the time of three and a stack
        N += self.ref[None, :, None] / np.arange(1.0, 4.0)[:, None, None]
        if self.iw_row is not None:  # the drive state, linear on the step
            w0, dw = self.w[:-1], np.diff(self.w)
            for q in range(3):
                N[q][self.iw_row] = w0 / (q + 1) + dw / (q + 2)
        return N

    def forcing(self, N: np.ndarray, mom: np.ndarray, g0_d: np.ndarray,
                dg_d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """From the step moments ``N`` of the states the remainder reads (:meth:`moments`)
        and the modes' own ``mom`` of the last pass: every mode's forcing for the next, the
        drive's ``g0_d, dg_d`` plus the remainder on every step as the line with the
        remainder's exact mean and first moment, less the mode's own share, which goes into
        its exponent (``eps``, from the first pass: :meth:`own_shares`)."""
        form, n = self.form, self.steps.h.size
        # the coefficients along the line with the states' mean and first moment (a moving
        # volume sampled at the step's ends would carry the lumps' ringing into them)
        slope = 12.0 * (N[1] - N[0] / 2)
        ends = np.hstack([N[0] - slope / 2, N[0] + slope / 2])
        split = evaluate(self.split, {"x": ends, "u": self.u2, "p": form.p}, 2 * n,
                         self.model._cache)
        a, B = split["a"], split["B"]
        D0 = (a[:, :n] + a[:, n:]) / 2 - self.L @ (N[0] - self.ref[:, None]) - self.lin_const
        D1 = (a[:, :n] / 6 + a[:, n:] / 3 - self.L @ (N[1] - self.ref[:, None] / 2)
              - self.lin_const / 2)
        for e, (r, j) in enumerate(self.entries):  # + B y, B linear along the step
            B0, dB = B[e, :n], B[e, n:] - B[e, :n]
            D0[r] += B0 * N[0][j] + dB * N[1][j]
            D1[r] += B0 * N[1][j] + dB * N[2][j]
        _lines_kernel(form.W_nl, np.ascontiguousarray(D0.T), np.ascontiguousarray(D1.T),
                      self.eps, self.shifted, mom, g0_d, dg_d, self.g0, self.dg)
        return self.g0, self.dg, (self.eps, self.shifted)

    def own_shares(self, N: np.ndarray) -> None:
        """Every mode's own share of the remainder, ``eps = W (dr/dx) V`` at the step's mean
        state, and the modes whose exponent takes it (:func:`_shifted_modes`), from the
        linear pass's states ``N``, once before the iteration, then kept: the fixed point
        does not depend on ``eps`` (the share is taken out of the forcing by the last pass's
        moments and put into the exponent), only which part of the remainder the lines carry
        does. Recomputed every pass it would move that split, and the passes chase it: on
        the default rig at 50 Hz the third pass's change is 2.0e-3 kept and 3.3e-3
        recomputed, at the same error."""
        form, n = self.form, self.steps.h.size
        dJ = evaluate(self.jac, {"x": N[0], "u": self.u, "p": form.p}, n,
                      self.model._cache)["J"] - self.J_ref
        # only where the bound sum_q |C_kq| max|dJ_q| could shift the mode (zero for the
        # modes the remainder does not reach)
        bound = np.abs(form.coupling) @ np.abs(dJ).max(axis=1)
        maybe = _shifted_modes(self.steps, bound)
        _coupling_kernel(form.coupling, np.ascontiguousarray(dJ.T), maybe, self.eps,
                         self.eps_max)
        self.shifted = _shifted_modes(self.steps, self.eps_max)

    def error(self, S: np.ndarray, work: np.ndarray, g0_d: np.ndarray,
              dg_d: np.ndarray) -> np.ndarray:
        """Modal response to the curvature the lines miss (:func:`_error_loop`), from the
        remainder at every step's middle (the modes there computed into ``work``, scratch of
        2M x steps or more)."""
        form, steps = self.form, self.steps
        M, n = form.lam.size, steps.h.size
        eps, shifted, g0, dg = self.eps, self.shifted, self.g0, self.dg
        mid = _inner(steps, ((eps, shifted), g0, dg), S, np.arange(n), np.full(n, 0.5),
                     work.reshape(-1)[:2 * M * n].reshape(2 * M, n))
        X = self.ref[:, None] + self.Vs @ mid
        if self.iw_row is not None:
            X[self.iw_row] = 0.5 * (self.w[:-1] + self.w[1:])
        r = (evaluate(form.remainder, {"x": X, "u": self.u, "p": form.p}, n,
                      self.model._cache)["f"]
             - self.L @ (X - self.ref[:, None]) - self.lin_const)
        S_err = self.lease((2 * M, n + 1))
        _error_kernel(steps.phi, steps.lam, steps.cls, steps.h, eps, shifted, form.W_nl,
                      np.ascontiguousarray(r.T), mid, g0, dg, g0_d, dg_d, S_err)
        return S_err
