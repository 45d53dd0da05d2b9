"""Forward sensitivities of a run: the DAE with its variational equations, one IDAS run.

``S = dx/dtheta`` obeys ``S' = f_x S + f_p + f_u dU/dtheta`` along the trajectory; appended to
the states, IDAS integrates both in one run with one error test (:func:`sensitivity_dae`).
Model parameters act through ``f_p``, the valve transition times through the inputs (the
opening ramps' ends move with them; ``dU/dtheta`` per interval from CasADi AD of the same
piecewise-linear opening the simulation uses, :func:`pzh.valves.timing_symbols`), the
drive's own parameters (its gain, delay and the amplifier's lag,
:class:`pzh.drives.AmplifierDrive`) through their directions ``dQ/dtheta`` on the drive's
grid. The opening is continuous in time, so no jump terms are needed.

This is the one sensitivity path: :func:`forward_sensitivities` serves the fit
(:mod:`pzh.identify`) and :func:`pzh.sensitivity.final_output_gradient`. CasADi's own forward
derivative of the integrator (the ``jacobian`` of an MX graph through it) gives the same
numbers but cost 28-42 s per evaluation of a pumping test of the default fit, against
0.5-0.7 s for the variational equations here (docs/identification.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from pzh.drives import Drive
from pzh.errors import InputError
from pzh.model import UnitModel
from pzh.parameters import is_drive_parameter
from pzh.solver import SimulationError, SolverOptions, idas, idas_failure, native_stderr
from pzh.valves import (
    TIMING_PARAMS,
    Pattern,
    ValveSchedule,
    input_grid,
    make_schedule,
    timing_symbols,
    timing_value,
)


def sensitivity_dae(model: UnitModel, free: list[str],
                    drive: tuple[np.ndarray, np.ndarray] | None = None,
                    scale: np.ndarray | None = None,
                    directions: dict[str, np.ndarray] | None = None) -> dict:
    """The DAE augmented with its forward variational equations for the ``free`` parameters.

    ``S' = (df/dx) S + (df/dp_free + (df/du) dU/dtheta) c``: one IDAS run gives the trajectory
    and its exact sensitivities (error-controlled like the states). Transition times act
    through the inputs (``dU/dtheta``, constant on each interval of the split grid).

    ``scale`` (``c``, default 1) makes the integrated sensitivities ``dx/dtheta * c``; with
    ``c = theta`` they are relative (``dx/d ln theta``), of the size of the (scaled) states,
    so that IDAS's absolute tolerance means the same for both. Unscaled, the sensitivity to a
    1 % air fraction is 100 times the states and its error test forced 35x more steps on the
    pumping tests (docs/identification.md).

    With a recorded ``drive`` ``(t, Q)`` the charge is
    ``Q(t) + sum_j s_j D_j(t)``, each linear between the drive's samples: ``D_j`` the
    ``directions`` (``dQ/dtheta_j`` of the drive's parameters at the values the run is built
    for, e.g. ``drive.gain[NAME]``), ``s_j`` their offsets from those values (parameters
    after the model's, 0 at the run's own point). Other experiments' drive parameters get
    zero columns.
    """
    f = model.ode_explicit
    directions = directions or {}
    s_sym = ca.SX.sym("drive_offsets", len(directions))
    if drive is not None:
        # the recorded drive as a function of time (linear between samples) instead of a
        # rate input that changes at every sample: IDAS then restarts only at valve events
        iw = model.index["w"]
        grid = [np.asarray(drive[0], float)]
        Q = ca.interpolant("drive", "linear", grid, np.asarray(drive[1], float))(model.t)
        for j, d in enumerate(directions.values()):
            Q = Q + s_sym[j] * ca.interpolant(f"drive_d{j}", "linear", grid,
                                              np.asarray(d, float))(model.t)
        Q = Q / model.x_scale[iw]
        f = ca.substitute(f, model.x[iw], Q)
        f = ca.vertcat(f[:iw], ca.jacobian(Q, model.t), f[iw + 1:])
    n = len(free)
    S = ca.SX.sym("S", model.nx, n)
    dU = ca.SX.sym("dU", model.u.numel(), n)
    cols = []
    fp = ca.jacobian(f, model.p)
    names = list(directions)
    for name in free:
        if name in directions:
            cols.append(ca.jacobian(f, s_sym[names.index(name)]))
        elif name in TIMING_PARAMS or is_drive_parameter(name):
            cols.append(ca.SX.zeros(model.nx, 1))
        else:
            cols.append(fp[:, model.p_names.index(name)])
    forcing = ca.horzcat(*cols) + ca.mtimes(ca.jacobian(f, model.u), dU)
    if scale is not None:
        forcing = ca.mtimes(forcing, ca.diag(ca.DM(np.asarray(scale, dtype=float))))
    rhs = ca.mtimes(ca.jacobian(f, model.x), S) + forcing
    return {"t": model.t, "x": ca.vertcat(model.x, ca.vec(S)),
            "u": ca.vertcat(model.u, ca.vec(dU)), "p": ca.vertcat(model.p, s_sym),
            "ode": ca.vertcat(f, ca.vec(rhs))}


DRIVE_SCALE = 1e-3
"""The scale [s] of a drive delay's sensitivity (its value is 0): a millisecond, the order of
a drive's phase error, so that IDAS's error test sees it like the states."""


@dataclass
class Trajectory:
    """A run and its sensitivities on the split grid ``t`` (the start included)."""

    t: np.ndarray  # [s]
    x: np.ndarray  # scaled states, nx x len(t)
    dx: np.ndarray  # d x / d theta (scaled states per SI unit of theta), nx x n x len(t)
    u_end: np.ndarray  # the inputs on the last interval, nu
    du_end: np.ndarray  # d U / d theta on the last interval, nu x n


def forward_sensitivities(model: UnitModel, drive: Drive, schedule: ValveSchedule,
                          free: list[str], values: dict[str, float], solver: SolverOptions,
                          directions: dict[str, np.ndarray] | None = None,
                          x0: np.ndarray | None = None):
    """``f(theta) -> Trajectory`` of ``model`` on ``drive`` and ``schedule``, differentiated
    with respect to the ``free`` parameters (model parameters, :data:`TIMING_PARAMS`, and
    the drive's parameters whose ``directions`` ``dQ/dtheta`` on ``drive.t`` are given).

    Built for the numeric ``values`` (they decide the split grid: ramp ends move with the
    transition times); ``theta`` are the ``free`` parameters in SI. The drive enters as a
    function of time (linear between its samples), so IDAS restarts only at valve events.
    The sensitivities are integrated relative (``S theta``, :func:`sensitivity_dae`) and
    returned absolute. The run starts from ``x0`` (scaled; default at rest, the stack at the
    drive's first value), its sensitivities from zero."""
    timing_names = [n for n in free if n in TIMING_PARAMS]
    th_t = ca.MX.sym("th", len(timing_names))
    t_grid, U, _ = input_grid(drive, schedule, timing_symbols(timing_names, schedule, th_t)
                              if timing_names else None)
    nu = model.u.numel()
    if timing_names:
        Uf = ca.Function("U", [th_t], [U, ca.jacobian(ca.vec(U), th_t)])
        th_vals = [values.get(n, timing_value(n, schedule.times)) for n in timing_names]
        Uv, dUv = (np.asarray(a) for a in Uf(th_vals))
        dUv = dUv.reshape(nu, -1, len(timing_names), order="F")  # nu x N x n_timing
    else:
        Uv, dUv = np.asarray(U, dtype=float), None
    N = Uv.shape[1]
    dU_all = np.zeros((nu, len(free), N))
    for j, n in enumerate(free):
        if n in timing_names:
            dU_all[:, j, :] = dUv[:, :, timing_names.index(n)]
    u_end = Uv[:, -1].copy()  # the last interval's inputs, the drive's rate included
    Uv = Uv.copy()
    Uv[0, :] = 0.0  # the drive enters as a function of time (sensitivity_dae)
    U_aug = np.vstack([Uv, dU_all.reshape(nu * len(free), N, order="F")])
    # relative sensitivities (see sensitivity_dae), at the values the function is built for
    directions = {n: d for n, d in (directions or {}).items() if n in free}
    c = np.array([abs(values[n]) if values.get(n) else
                  (DRIVE_SCALE if n in directions else 1.0) for n in free])
    dae = sensitivity_dae(model, free, (drive.t, drive.w), c, directions)
    F = idas("sens", dae, t_grid, solver)
    p = model.params({k: v for k, v in values.items() if k in model.p_names})
    if x0 is None:
        x0, _ = model.rest_state(w0=float(drive.w[0]))
    s0 = np.concatenate([x0, np.zeros(model.nx * len(free))])

    drive_names = list(directions)

    def evaluate(theta) -> Trajectory:
        pv = np.append(p, np.zeros(len(drive_names)))
        for j, n in enumerate(free):
            if n in model.p_names:
                pv[model.p_names.index(n)] = theta[j]
            elif n in directions:
                pv[p.size + drive_names.index(n)] = theta[j] - values.get(n, 0.0)
        said: list[str] = []
        try:
            with native_stderr(said):
                X = np.asarray(F(x0=s0, p=pv, u=U_aug)["xf"])
        except RuntimeError as exc:
            what = drive.label or "the drive"
            raise SimulationError(f"IDAS failed with sensitivities on {what} with valves "
                                  f"{schedule.label}: {idas_failure(exc, said)}") from None
        X = np.hstack([s0[:, None], X])
        S = X[model.nx:].reshape(len(free), model.nx, -1).transpose(1, 0, 2) / c[None, :, None]
        return Trajectory(t=t_grid, x=X[:model.nx], dx=S, u_end=u_end,
                          du_end=dU_all[:, :, -1])

    return evaluate


def final_output_gradient(
    model: UnitModel,
    drive: Drive,
    valves: str | Pattern | ValveSchedule,
    output: str = "xc_um",
    wrt: list[str] | tuple[str, ...] = ("valves.transition_time",),
    params: dict[str, float] | None = None,
    solver: SolverOptions | None = None,
    freq: float | None = None,
    transition_time: float | None = None,
) -> tuple[float, dict[str, float]]:
    """An output at the end of a run and its exact derivatives (the variational equations of
    :mod:`pzh.sensitivity`, integrated by IDAS with the run).

    ``wrt`` may name model parameters and the timing parameters of :data:`TIMING_PARAMS`. The
    transition times move the ramp ends; the opening is continuous in time, so the
    derivative needs no jump terms and is exact up to the integrator's tolerance.
    """
    freq = freq if freq is not None else drive.freq
    schedule = make_schedule(valves, model.rig, freq, float(drive.t[-1]), transition_time)
    solver = solver or SolverOptions()
    wrt = list(wrt)
    for n in wrt:
        if n not in model.p_names and n not in TIMING_PARAMS:
            raise InputError(f"unknown parameter {n!r}; model parameters are "
                           f"{', '.join(model.p_names)}; timing: {', '.join(TIMING_PARAMS)}")
    p = model.params(params)
    values = dict(zip(model.p_names, map(float, p), strict=True))
    values.update({n: timing_value(n, schedule.times) for n in wrt if n in TIMING_PARAMS})
    tr = forward_sensitivities(model, drive, schedule, wrt, values,
                               replace(solver, keep_algebraic=False))(
        np.array([values[n] for n in wrt]))
    # the output's own derivative at the end: through the states, the parameters and the
    # inputs of the last interval (the valve flows eliminated)
    U = ca.SX.sym("u", model.u.numel())
    z = ca.substitute(model.z_explicit, model.u, U)
    y = ca.substitute(model.outputs(model.t, model.x, model.z, U, model.p)[model.output(output)],
                      model.z, z)
    fy = ca.Function("y", [model.t, model.x, U, model.p],
                     [y, ca.jacobian(y, model.x), ca.jacobian(y, model.p), ca.jacobian(y, U)])
    val, yx, yp, yu = (np.asarray(a) for a in fy(tr.t[-1], tr.x[:, -1], tr.u_end, p))
    dy = yx @ tr.dx[:, :, -1] + yu @ tr.du_end
    grad = {}
    for j, n in enumerate(wrt):
        grad[n] = float(dy[0, j] + (yp[0, model.p_names.index(n)] if n in model.p_names
                                    else 0.0))
    return float(val.ravel()[0]), grad
