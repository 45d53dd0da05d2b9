"""The nonlinear remainder of the modal form: its forcing of every mode from a trajectory
(by the step moments of the states it reads), the fixed point of the passes that solve the
modes with it, and the error estimate of its lines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pzh.compiled import evaluate
from pzh.modal.form import ModalError, ModalForm, symbolic
from pzh.modal.kernels import coupling_kernel, error_kernel, lines_kernel
from pzh.modal.steps import Forcing, Shift, Steps, inner, shifted_modes, stacked, sweep
from pzh.modal.store import Lease
from pzh.model import UnitModel


@dataclass
class FixedPoint:
    """The remainder's fixed point on the fine grid (:func:`iterate`)."""

    S: np.ndarray  # the modes on the fine grid, stacked real over imaginary (2M x steps+1)
    S_err: np.ndarray | None  # their error estimate (None without a remainder)
    forcing: Forcing  # the last pass's (what points inside the steps are computed from)
    passes: int  # solves of the modal system (1 = linear, no remainder)
    change: float  # largest change of the states the remainder reads in the last pass
    trace: np.ndarray  # those states at the run's end after every pass (passes x states)


def iterate(model: UnitModel, form: ModalForm, steps: Steps, rate: np.ndarray, w: np.ndarray,
            drive: Forcing, z0: np.ndarray, tol: float, max_passes: int,
            buffers: tuple[np.ndarray, np.ndarray], lease: Lease) -> FixedPoint:
    """The fixed point of the remainder on the fine grid, from the drive's forcing ``drive``
    (:func:`pzh.modal.steps.drive_forcing`) and the modes' start ``z0``.

    Every pass solves the modes with the remainder from the step moments of the states it
    reads; from the fourth pass on, the moments a pass starts from are Anderson-mixed
    (:func:`anderson`) from the last two passes'. The iteration stops when a pass changes
    those states by at most ``tol`` at every grid point, or when the last two changes shrink
    by ``q < 0.5`` each and the error left, about ``change q / (1 - q)``, is within ``tol``;
    it gives up when two passes in a row stay above the smallest change so far (the first
    mixed pass may overshoot: at 8x the lumps, 1 s at 50 Hz, the changes run 0.38, 0.11,
    0.020, 0.038, then 0.00078).
    One ratio is not enough: the first pass's change (linear to nonlinear) says little about
    the contraction of the next (with it alone, the 4x-lump rig stopped at 3 passes and 3
    tolerances of x_c error; docs/numerics.md)."""
    passes, change = 1, 0.0
    S, mom = sweep(steps, drive, z0, form.remainder is not None, buffers)
    if form.remainder is None:
        return FixedPoint(S=S, S_err=None, forcing=drive, passes=1, change=0.0,
                          trace=np.zeros((1, 0)))
    rem = Remainder(model, form, steps, rate, w, lease)
    X_need = rem.states(S)
    trace = [X_need[:, -1].copy()]
    N = rem.moments(mom)
    rem.own_shares(N)
    history: list[tuple[np.ndarray, np.ndarray]] = []  # (moments in, moments out)
    ratios: list[float] = []
    last = None
    best, since_best = np.inf, 0
    while True:
        forcing = rem.forcing(N, mom, drive)
        S, mom = sweep(steps, forcing, z0, True, buffers)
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
        N = anderson(history) if len(history) > 1 else N_out
    return FixedPoint(S=S, S_err=rem.error(S, mom, drive), forcing=forcing, passes=passes,
                      change=change, trace=np.array(trace))


_ANDERSON = 1


def anderson(history: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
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


class Remainder:
    """The nonlinear rows on one fine grid: their forcing of every mode from a trajectory,
    and the error estimate."""

    def __init__(self, model: UnitModel, form: ModalForm, steps: Steps, rate: np.ndarray,
                 w: np.ndarray, lease: Lease):
        sym = symbolic(model)
        self.model, self.form, self.steps, self.w = model, form, steps, w
        self.split, self.jac = sym.split, sym.jac_nl
        n = rate.size
        self.u = np.empty((form.u_ref.size, n))
        self.u[0], self.u[1:] = rate, form.u_ref[1:, None]
        self.Vs = stacked(form.V_need)
        self.ref = form.x_ref[form.need]
        nn = form.need.size
        self.L, L_rate, L_1 = (form.lin_nl[:, :nn], form.lin_nl[:, nn:nn + 1],
                               form.lin_nl[:, nn + 1:])
        self.lin_const = L_rate * rate + L_1  # rows x steps
        self.u2 = np.hstack([self.u, self.u])
        self.J_ref = form.lin_nl[:, :nn].ravel()[sym.jac_entries, None]
        self.entries = sym.split_entries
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

    def forcing(self, N: np.ndarray, mom: np.ndarray, drive: Forcing) -> Forcing:
        """From the step moments ``N`` of the states the remainder reads (:meth:`moments`)
        and the modes' own ``mom`` of the last pass: every mode's forcing for the next, the
        drive's plus the remainder on every step as the line with the
        remainder's exact mean and first moment, less the mode's own share, which goes into
        its exponent (``eps``, from the first pass: :meth:`own_shares`)."""
        form, n = self.form, self.steps.h.size
        # the coefficients along the line with the states' mean and first moment (a moving
        # volume sampled at the step's ends would carry the lumps' ringing into them)
        slope = 12.0 * (N[1] - N[0] / 2)
        ends = np.hstack([N[0] - slope / 2, N[0] + slope / 2])
        split = evaluate(self.split, {"x": ends, "u": self.u2, "p": form.p}, 2 * n,
                         self.model.derived.evaluations)
        a, B = split["a"], split["B"]
        D0 = (a[:, :n] + a[:, n:]) / 2 - self.L @ (N[0] - self.ref[:, None]) - self.lin_const
        D1 = (a[:, :n] / 6 + a[:, n:] / 3 - self.L @ (N[1] - self.ref[:, None] / 2)
              - self.lin_const / 2)
        for e, (r, j) in enumerate(self.entries):  # + B y, B linear along the step
            B0, dB = B[e, :n], B[e, n:] - B[e, :n]
            D0[r] += B0 * N[0][j] + dB * N[1][j]
            D1[r] += B0 * N[1][j] + dB * N[2][j]
        lines_kernel(form.W_nl, np.ascontiguousarray(D0.T), np.ascontiguousarray(D1.T),
                     self.eps, self.shifted, mom, drive.g0, drive.dg, self.g0, self.dg)
        return Forcing(g0=self.g0, dg=self.dg, shift=Shift(eps=self.eps, shifted=self.shifted))

    def own_shares(self, N: np.ndarray) -> None:
        """Every mode's own share of the remainder, ``eps = W (dr/dx) V`` at the step's mean
        state, and the modes whose exponent takes it (:func:`_shifted_modes`), from the
        linear pass's states ``N``, once before the iteration, then kept: the fixed point
        does not depend on ``eps`` (the share is taken out of the forcing by the last pass's
        moments and put into the exponent), only which part of the remainder the lines carry
        does; recomputed every pass it would move that split, and the passes would chase it
        (docs/numerics.md)."""
        form, n = self.form, self.steps.h.size
        dJ = evaluate(self.jac, {"x": N[0], "u": self.u, "p": form.p}, n,
                      self.model.derived.evaluations)["J"] - self.J_ref
        # only where the bound sum_q |C_kq| max|dJ_q| could shift the mode (zero for the
        # modes the remainder does not reach)
        bound = np.abs(form.coupling) @ np.abs(dJ).max(axis=1)
        maybe = shifted_modes(self.steps, bound)
        coupling_kernel(form.coupling, np.ascontiguousarray(dJ.T), maybe, self.eps,
                         self.eps_max)
        self.shifted = shifted_modes(self.steps, self.eps_max)

    def error(self, S: np.ndarray, work: np.ndarray, drive: Forcing) -> np.ndarray:
        """Modal response to the curvature the lines miss (the drive's forcing ``drive``
        unchanged; :func:`pzh.modal.kernels.error_loop`), from the
        remainder at every step's middle (the modes there computed into ``work``, scratch of
        2M x steps or more)."""
        form, steps = self.form, self.steps
        M, n = form.lam.size, steps.h.size
        eps, shifted, g0, dg = self.eps, self.shifted, self.g0, self.dg
        forcing = Forcing(g0=g0, dg=dg, shift=Shift(eps=eps, shifted=shifted))
        mid = inner(steps, forcing, S, np.arange(n), np.full(n, 0.5),
                    work.reshape(-1)[:2 * M * n].reshape(2 * M, n))
        X = self.ref[:, None] + self.Vs @ mid
        if self.iw_row is not None:
            X[self.iw_row] = 0.5 * (self.w[:-1] + self.w[1:])
        r = (evaluate(form.remainder, {"x": X, "u": self.u, "p": form.p}, n,
                      self.model.derived.evaluations)["f"]
             - self.L @ (X - self.ref[:, None]) - self.lin_const)
        S_err = self.lease((2 * M, n + 1))
        error_kernel(steps.phi, steps.lam, steps.cls, steps.h, eps, shifted, form.W_nl,
                     np.ascontiguousarray(r.T), mid, g0, dg, drive.g0, drive.dg, S_err)
        return S_err
