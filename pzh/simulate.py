"""Simulation of the unit's DAE with IDAS, and the result object users work with.

For a fixed valve state (one-sided oscillation, both closed, both open) the whole run is one
IDAS integration on the drive's grid; the drive's rate is piecewise constant on that grid, so
IDAS restarts only at the grid points.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np

from pzh import modal
from pzh.compiled import evaluate
from pzh.drives import Drive
from pzh.errors import InputError
from pzh.fastcall import call
from pzh.model import UnitModel
from pzh.results import SimResult
from pzh.solver import (
    TIGHT,
    SimulationError,
    SolverOptions,
    idas,
    idas_failure,
    native_stderr,
)
from pzh.valves import (
    Pattern,
    ValveSchedule,
    input_grid,
    make_schedule,
    valve_modes,
)

__all__ = ["TIGHT", "SimResult", "SimulationError", "SolverOptions", "integrator", "simulate",
           "stack_voltage_check", "uses_modal"]
"""The solver's settings and errors live in :mod:`pzh.solver`; they are named here too, as
what a simulation takes and raises."""


def uses_modal(solver: SolverOptions, schedule: ValveSchedule) -> bool:
    """Whether ``method = "auto"`` takes the modal integrator: a fixed valve state (no
    switching), the ODE form, and a tolerance the modal fixed point reaches cheaply."""
    return (solver.method == "auto" and not schedule.windows and not solver.keep_algebraic
            and solver.atol >= 1e-4)


def _check_drive(model: UnitModel, drive: Drive) -> None:
    want = "voltage" if model.control == "voltage" else "charge"
    if drive.kind != want:
        raise InputError(
            f"the model is {model.control}-controlled, so it needs a {want} drive "
            f"(got a {drive.kind} drive); build the model with ModelOptions(control=...)"
        )


def integrator(model: UnitModel, t: np.ndarray, solver: SolverOptions,
               params: np.ndarray | None = None) -> ca.Function:
    """The IDAS integrator of ``model`` with outputs at ``t[1:]``; the last four are kept on
    the model, so runs on one grid (a sweep, a fit, repeated calls) build it once (3-5 ms).

    With ``params`` the parameter values are folded into the equations (no ``p`` input):
    a quarter fewer operations per residual (1452 -> 1087 on the default rig), 10 % faster
    integration; without, ``p`` stays an input (for sensitivities)."""
    t = np.asarray(t, dtype=float)

    def build() -> ca.Function:
        dae = dict(model.dae() if solver.keep_algebraic else model.ode_dae())
        if params is not None:
            for k in ("ode", "alg"):
                if k in dae:
                    dae[k] = ca.substitute(dae[k], model.p, ca.DM(np.asarray(params, float)))
            del dae["p"]
        return idas("sim", dae, t, solver)

    key = (t.tobytes(), solver, None if params is None else np.asarray(params).tobytes())
    return model.derived.integrators.get(key, build)


def simulate(
    model: UnitModel,
    drive: Drive,
    valves: str | tuple[float, float] | Pattern | ValveSchedule = "one-sided-B",
    params: dict[str, float] | np.ndarray | None = None,
    solver: SolverOptions | None = None,
    x0: np.ndarray | None = None,
    freq: float | None = None,
    transition_time: float | None = None,
    level_known: bool | None = None,
) -> SimResult:
    """Simulate the unit through every valve mode, from rest (or ``x0``, scaled).

    ``valves`` is a fixed state (``"one-sided-B"``, ``"none"``, ...), a pair of openings, a
    timing pattern (``"offset25"``, ``"onset50-AB"``, ``"duty:B=0.2-0.45,A=0.7-0.95"``; the
    period is ``1/freq``, by default the drive's) or a :class:`ValveSchedule`. Time is split at
    every drive corner, command edge and ramp end; one IDAS run carries the state through all
    of them (the inputs are constant between splits). At a fixed valve state the default
    solver is the modal integrator (:mod:`pzh.modal`, IDAS where it does not converge);
    ``result.solver`` says which ran. Pressures below the vapour pressure are reported in
    ``result.warnings``, and a stack voltage or current beyond the stack's limits
    (:func:`stack_voltage_check`): ``level_known`` says whether the drive's level is known
    (None: a voltage drive's is, a charge's is not, as a charge from a current has none).
    """
    _check_drive(model, drive)
    freq = freq if freq is not None else drive.freq
    schedule = make_schedule(valves, model.rig, freq, float(drive.t[-1]), transition_time)
    p = params if isinstance(params, np.ndarray) else model.params(params)
    solver = solver or SolverOptions()
    t, U, pieces = input_grid(drive, schedule)
    if x0 is None:
        x0, _ = model.rest_state(w0=float(drive.w[0]))
    X, used, stats, fallback, method = None, "", {}, "", "idas"
    fixed = not schedule.windows and not solver.keep_algebraic
    if solver.method == "modal" or uses_modal(solver, schedule):
        if not fixed:
            raise InputError("method='modal' needs a fixed valve state (no switching) and "
                             "keep_algebraic=False; use method='idas' or 'auto'")
        try:
            run = modal.integrate(model, t, U, np.asarray(x0, float), p, tol=solver.atol,
                                 rtol=solver.rtol, options=solver.modal_options)
            stats, method = run.stats(), "modal"
            X, used = run.X, (f"modal, {run.passes} passes, {run.steps} steps"
                              + (f" ({run.refinements} refinements)" if run.refinements else ""))
        except modal.ModalError as exc:
            if solver.method == "modal":
                raise SimulationError(f"modal integration failed on {drive.label or 'the drive'}"
                                      f" with valves {schedule.label}: {exc}; use method='idas'"
                                      ) from None
            fallback = str(exc)
            used = f"IDAS (modal did not converge: {exc})"
    if X is None:
        X = _integrate_idas(model, t, U, x0, p, solver, drive, schedule)
        used = used or f"IDAS (BDF <= {solver.max_order})"
    Uo = np.hstack([U[:, :1], U])
    n = X.shape[1]
    P = p.reshape(-1, 1)
    # algebraic states consistent with the inputs of the interval ending at each output time
    # (with keep_algebraic IDAS's own are the same up to its tolerance)
    Zs = evaluate(model.algebraic_function(), {"t": t, "x": X, "u": Uo, "p": P}, n,
                  model.derived.evaluations)["z"]
    Y = evaluate(model.outputs, {"t": t, "x": X, "z": Zs, "u": Uo, "p": P}, n,
                 model.derived.evaluations)["y"]
    result = SimResult(
        t=t.copy(), y=Y, x=X, z=Zs,
        output_names=model.output_names, output_units=model.output_units,
        params=dict(zip(model.p_names, map(float, p), strict=True)),
        x_names=model.x_names, x_scale=model.x_scale,
        label=f"{model.rig.name}: {drive.label}, valves {schedule.label}",
        modes=valve_modes(pieces, float(t[-1])), solver=used, solver_stats=stats,
        method=method, fallback=fallback,
        regions={r.name: r.valves + (("reservoir",) if r.reservoir else ())
                 for r in model.regions},
    )
    _pressure_warnings(model, result)
    _amplifier_warnings(model, result,
                        drive.kind == "voltage" if level_known is None else level_known)
    return result


def _integrate_idas(model: UnitModel, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
                    p: np.ndarray, solver: SolverOptions, drive: Drive,
                    schedule: ValveSchedule) -> np.ndarray:
    """Scaled states on ``t`` (the start included) from one IDAS run."""
    F = integrator(model, t, solver, params=p)
    args = {"x0": x0, "u": U}
    if solver.keep_algebraic:  # consistent valve flows to start from
        args["z0"] = np.asarray(model.algebraic_function()(t[0], x0, U[:, 0], p)).ravel()
    said: list[str] = []
    try:
        with native_stderr(said):
            res = call(F, args, ["xf"])
    except RuntimeError as exc:
        raise SimulationError(
            f"IDAS failed on {drive.label or 'the drive'} with valves {schedule.label}: "
            f"{idas_failure(exc, said)}. Try a tighter tolerance, fewer points per cycle, or "
            "check the parameters."
        ) from None
    return np.hstack([np.asarray(x0, float).reshape(-1, 1), res["xf"]])


def stack_voltage_check(stack, v: np.ndarray, level_known: bool) -> tuple[str | None, str]:
    """The stack voltage ``v`` [V] against the stack's range ``stack.min_voltage`` to
    ``stack.max_voltage`` (thesis fig. 2.13: -20 to 150 V): a warning (None when it fits)
    and a line that says how it fits.

    A drive whose level is known (a voltage drive, a charge declared with its level) must
    stay inside the range. One whose level is free (a charge from a current: its
    integration constant is arbitrary, thesis sec. 5.4.1, fig. 5.5-5.6) shifts the voltage
    by a constant (``V = (Q + x_o F)/C``, eq. 2.24): it fits when its peak-to-peak is within
    ``max - min``, at the bias that puts it inside (the one nearest to the level as given).

    >>> from pzh.rig import load_rig
    >>> stack = load_rig().stack
    >>> v = np.array([0.0, 167.0, 0.0])
    >>> warning, how = stack_voltage_check(stack, v, level_known=False)
    >>> warning is None, how.split(": ")[1]
    (True, 'needs a bias of -17 V to stay within -20..150 V (any from -20 to -17 V)')
    >>> print(stack_voltage_check(stack, v, level_known=True)[0])  # doctest: +ELLIPSIS
    the stack voltage reaches 0 to 167 V, beyond the stack's range -20..150 V ...
    """
    lo, hi = float(stack.min_voltage), float(stack.max_voltage)
    vmin, vmax = float(np.min(v)), float(np.max(v))
    span, room = vmax - vmin, hi - lo
    tol = 1e-9 * room
    within = f"{lo:g}..{hi:g} V"
    keys = "stack.min_voltage..stack.max_voltage"
    b_lo, b_hi = lo - vmin, hi - vmax  # the biases that keep it inside (b_lo <= b_hi if any)
    if span <= room + tol:
        bias = 0.0 if b_lo <= tol and b_hi >= -tol else (b_lo if b_lo > 0 else b_hi)
        fit = (f"needs a bias of {bias:+.4g} V to stay within {within} (any from "
               f"{b_lo:+.4g} to {b_hi:+.4g} V)" if bias else f"stays within {within}")
    if level_known:
        if vmin >= lo - tol and vmax <= hi + tol:
            return None, f"the stack voltage, {vmin:.4g} to {vmax:.4g} V, stays within {within}"
        shift = (f"its {span:.4g} V peak to peak would fit with a bias of {bias:+.4g} V"
                 if span <= room + tol else
                 f"its {span:.4g} V peak to peak exceeds the range's {room:g} V at any bias")
        msg = (f"the stack voltage reaches {vmin:.4g} to {vmax:.4g} V, beyond the stack's "
               f"range {within} ({keys}; the drive's level is known): {shift}; a real "
               "amplifier would clip this drive")
        return msg, msg
    if span <= room + tol:
        return None, (f"the stack voltage spans {span:.4g} V peak to peak, within the "
                      f"{room:g} V of {within}: {fit}")
    centre = 0.5 * (lo + hi) - 0.5 * (vmin + vmax)
    msg = (f"the stack voltage spans {span:.4g} V peak to peak, more than the {room:g} V of "
           f"the stack's range {within} ({keys}) at any bias (the drive's level is free, as "
           f"a charge from a current): at the best bias, {centre:+.4g} V, it still passes "
           f"each end by {0.5 * (span - room):.3g} V; a real amplifier would clip this drive")
    return msg, msg


def _amplifier_warnings(model: UnitModel, result: SimResult, level_known: bool) -> None:
    """The drive beyond the stack's limits: its voltage against ``stack.min_voltage`` to
    ``stack.max_voltage`` (:func:`stack_voltage_check`), its current against the
    amplifier's ``stack.max_current`` (thesis sec. 2.2: 1.55 A). The model follows any
    drive, the amplifier cannot."""
    stack = model.rig.stack
    found = []
    if "voltage_V" in result.output_names:
        msg, _ = stack_voltage_check(stack, result["voltage_V"], level_known)
        found += [msg] if msg else []
    if "current_A" in result.output_names:
        peak = float(np.abs(result["current_A"]).max())
        if peak > stack.max_current * (1 + 1e-9):
            found.append(f"the stack current reaches {peak:.4g} A, beyond the amplifier's "
                         f"{stack.max_current:g} A (stack.max_current): a real amplifier "
                         "would clip this drive")
    for msg in found:
        result.warnings.append(msg)
        warnings.warn(msg, stacklevel=3)


def _pressure_warnings(model: UnitModel, result: SimResult) -> None:
    p_v = model.rig.fluid.vapour_pressure
    low = {k: v for k, v in result.min_pressures().items() if v < p_v}
    if low:
        worst = min(low, key=low.get)
        msg = (f"{len(low)} node(s) fall below the vapour pressure {p_v:.3g} Pa "
               f"(lowest: {worst} at {low[worst]:.3g} Pa absolute); the lumped model does not "
               "cavitate, so results there are not physical (thesis sec. 6.1)")
        result.warnings.append(msg)
        warnings.warn(msg, stacklevel=3)
