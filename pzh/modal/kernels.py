"""The compiled loops over modes and steps (numba) that every modal pass runs.

``eps[m, j]`` shifts mode m's exponent on step j (for the modes ``shifted``; their phi
functions are computed on every step, the others' are their step class's). States and
moments are stacked real over imaginary (2M rows), as the projections onto states take them.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from pzh.files import numba_cache

numba_cache()  # before the first njit: its caches go to the user's cache folder

_SERIES5 = tuple(1.0 / math.factorial(j + 5) for j in range(14))


@numba.njit(cache=True, inline="always")
def phi_at(s):
    """phi_0 .. phi_5 at one point s (as :func:`pzh.modal.form.phi_functions`)."""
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
        return phi_at((lam[m] + eps[m, j]) * hj)
    return ph[0, c], ph[1, c], ph[2, c], ph[3, c], ph[4, c], ph[5, c]


def sweep_loop(phi, lam, cls, h, eps, shifted, g0, dg, z0, S, mom, moments):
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


def coupling_loop(C, dJ, candidates, eps, eps_max):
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


def lines_loop(W, D0, D1, eps, shifted, mom, g0_d, dg_d, g0, dg):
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


def inner_loop(table, lam, key, step, frac, h, eps, shifted, g0, dg, S, modes, out):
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
                    p0, p1, p2, _, _, _ = phi_at(su)
            else:
                p0, p1, p2 = ph[0, key[i]], ph[1, key[i]], ph[2, key[i]]
            z = S[m, j] + 1j * S[M + m, j]
            v = p0 * z + ht * (p1 * g0[m, j] + f * p2 * dg[m, j])
            out[q, i], out[K + q, i] = v.real, v.imag


def amplitude_loop(lam, h, eps, shifted, g0, dg, S, out):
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


def error_loop(phi, lam, cls, h, eps, shifted, W, r, mid, g0, dg, g0_d, dg_d, S):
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


def mean_loop(phi, cls, h, beta, drive, z0, out):
    """Every mode of the linear response (no remainder) integrated over the steps (the
    step's mean ``phi_1 z + h phi_2 g0 + h phi_3 dg`` times its length, as in
    :func:`sweep_loop`), into ``out``; the forcing ``beta @ (w - w_r, I, 1)`` formed step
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
sweep_kernel = _jit(sweep_loop)
coupling_kernel = _jit(coupling_loop)
lines_kernel = _jit(lines_loop)
inner_kernel = _jit(inner_loop)
amplitude_kernel = _jit(amplitude_loop)
error_kernel = _jit(error_loop)
mean_kernel = _jit(mean_loop)
