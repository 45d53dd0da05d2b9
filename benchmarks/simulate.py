"""Simulation speed: pzh (IDAS on the CasADi DAE) against scipy solve_ivp on the same model.

Usage: python benchmarks/simulate.py [--quick]

Cases on the default rig: one-sided 50 Hz for 1 s (oscillation; pzh's default is then the
modal integrator, IDAS is shown beside it), offset25 5 Hz and onset50 5 Hz (pumping through
every valve mode, IDAS). For each: wall time per simulated second of pzh's default solver,
and of scipy's BDF on the same equations (valve flows eliminated, sparse
Jacobian from CasADi, restarted at every input change), each at the loosest tolerance that
reaches pzh's accuracy against a tight IDAS reference (max error in x_c). Then the cost of
the oscillation case versus lumps (every segment's lump count x1, x2, x4, x8), and with
frequency-dependent line friction (fluid.line_friction = "unsteady") against steady. Ratios
are taken within one run, since the machines are noisy.
"""

from __future__ import annotations

import argparse
import time
import warnings

import casadi as ca
import numpy as np
from _timing import best_of
from scipy.integrate import solve_ivp

from pzh.drives import triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions, simulate
from pzh.valves import input_grid, make_schedule

warnings.filterwarnings("ignore", message=".*vapour pressure.*")
REF = SolverOptions(method="idas", rtol=1e-10, atol=1e-10, max_order=5)
IDAS = SolverOptions(method="idas")


class BaselineError(RuntimeError):
    """solve_ivp gave up (e.g. a step below the spacing of floating-point numbers)."""


def scipy_bdf(model, drive, valves, rtol, atol, budget_s):
    """solve_ivp BDF on the ODE form; returns x_c [um] on the pzh grid (None past the budget)."""
    f = model.ode_function()
    J = ca.Function("J", [model.t, model.x, model.u, model.p],
                    [ca.jacobian(f(model.t, model.x, model.u, model.p), model.x)])
    p = model.params()
    sched = make_schedule(valves, model.rig, drive.freq, float(drive.t[-1]))
    t, U, _ = input_grid(drive, sched)
    x = model.rest_state()[0]
    change = np.flatnonzero(np.any(np.abs(np.diff(U, axis=1)) > 0, axis=0)) + 1
    bounds = np.concatenate([[0], change, [U.shape[1]]])
    out = [x]
    t_start = time.perf_counter()
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        u = U[:, a]
        sol = solve_ivp(lambda tt, y, u=u: np.asarray(f(tt, y, u, p)).ravel(), (t[a], t[b]), x,
                        method="BDF", t_eval=t[a + 1:b + 1], rtol=rtol, atol=atol,
                        jac=lambda tt, y, u=u: J(tt, y, u, p).sparse())
        if not sol.success:
            raise BaselineError(sol.message)
        out.extend(sol.y.T)
        x = sol.y[:, -1]
        if time.perf_counter() - t_start > budget_s:
            return None
    X = np.array(out).T
    i = model.index["x_c"]
    return X[i] * model.x_scale[i] * 1e6


def case(name, model, drive, valves, repeat, budget_s):
    T = drive.duration
    ref = simulate(model, drive, valves, solver=REF).xc_um
    # the first call on a new model: kernels loaded from disk (numba compiles them once per
    # machine), linearisation and eigenbasis, the step choice and the IDAS integrator
    model.derived.clear()
    t0 = time.perf_counter()
    simulate(model, drive, valves)
    t_cold = time.perf_counter() - t0
    t_pzh, res = best_of(lambda: simulate(model, drive, valves), repeat)
    err_pzh = np.abs(res.xc_um - ref).max()
    rows = [(f"pzh default: {res.solver}"[:44], t_pzh, err_pzh)]
    if res.method == "modal":
        rows.append(("  first call on a new model (see comment)", t_cold, err_pzh))
        t_idas, r_idas = best_of(lambda: simulate(model, drive, valves, solver=IDAS), 1)
        rows.append(("pzh IDAS (rtol 1e-5, BDF<=2)", t_idas, np.abs(r_idas.xc_um - ref).max()))
    t_base = None
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6):
        t0 = time.perf_counter()
        try:
            xc = scipy_bdf(model, drive, valves, rtol, rtol * 10, budget_s)
        except BaselineError as exc:
            rows.append((f"solve_ivp BDF rtol {rtol:g}: failed ({exc})"[:44],
                         time.perf_counter() - t0, np.nan))
            continue
        t_s = time.perf_counter() - t0
        if xc is None:
            rows.append((f"solve_ivp BDF rtol {rtol:g}: stopped", t_s, np.nan))
            break
        err = np.abs(xc - ref).max()
        rows.append((f"solve_ivp BDF rtol {rtol:g}", t_s, err))
        if err <= err_pzh:
            t_base = t_s
            break
    print(f"\n{name}: {T:g} s simulated, {model.nx} states")
    print(f"  {'solver':44s} {'wall s':>8s} {'ms per sim s':>13s} {'max err um':>11s}")
    for label, t, e in rows:
        print(f"  {label:44s} {t:8.3f} {1e3 * t / T:13.1f} {e:11.2e}")
    print(f"  pzh: {T / t_pzh:.1f}x faster than real time")
    if t_base is not None:
        print(f"  speed-up over solve_ivp at equal accuracy: {t_base / t_pzh:.0f}x")
    else:
        print(f"  solve_ivp did not reach pzh's accuracy within its budget: speed-up > "
              f"{rows[-1][1] / t_pzh:.0f}x")


def interleaved(models: dict, drive, rounds: int) -> tuple[dict, dict]:
    """Each model's solver (from a first call) and best wall time over ``rounds`` of
    round-robin runs: the machine's drift hits every model alike."""
    solvers = {k: simulate(m, drive).solver for k, m in models.items()}
    best = dict.fromkeys(models, np.inf)
    for _ in range(rounds):
        for k, m in models.items():
            t, _ = best_of(lambda m=m: simulate(m, drive), 1)
            best[k] = min(best[k], t)
    return solvers, best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="short form for CI")
    args = ap.parse_args()
    repeat = 1 if args.quick else 3
    budget = 5.0 if args.quick else 120.0
    rig = load_rig()
    osc = build_model(rig)
    pump = build_model(rig, ModelOptions(pumping=True))
    case("one-sided B, 50 Hz", osc,
         triangular_charge(50.0, 6.5e-3, cycles=2 if args.quick else 50), "one-sided-B",
         repeat, budget)
    for pat in ("offset25", "onset50"):
        case(f"{pat} BA, 5 Hz", pump,
             triangular_charge(5.0, 6.5e-3, cycles=1 if args.quick else 5), pat, repeat, budget)

    drive = triangular_charge(50.0, 6.5e-3, cycles=2 if args.quick else 50)
    print("\ncost versus lumps (one-sided 50 Hz, pzh default solver; the lump counts "
          "interleaved, best of the rounds)")
    print(f"  {'lumps x':>8s} {'states':>7s} {'solver':>30s} {'ms per sim s':>13s} "
          f"{'cost/state vs x1':>17s}")
    factors = (1, 2, 4, 8)
    models = {k: build_model(rig, ModelOptions(lump_factor=k)) for k in factors}
    solvers, best = interleaved(models, drive, repeat + 2)
    base = best[1] / models[1].nx
    for k, m in models.items():
        print(f"  {k:8d} {m.nx:7d} {solvers[k][:30]:>30s} {1e3 * best[k] / drive.duration:13.1f} "
              f"{best[k] / m.nx / base:17.2f}")
    slope = np.log(best[8] / best[1]) / np.log(models[8].nx / models[1].nx)
    print(f"  cost ~ states^{slope:.2f} from x1 to x8 (1 = linear)")

    print("\nline friction (one-sided 50 Hz, pzh default solver; interleaved, best of the "
          "rounds)")
    laws = {law: build_model(rig, ModelOptions(line_friction=law))
            for law in ("steady", "unsteady")}
    solvers, best = interleaved(laws, drive, repeat + 2)
    for law, m in laws.items():
        print(f"  {law:>8s} {m.nx:7d} {solvers[law][:30]:>30s} "
              f"{1e3 * best[law] / drive.duration:13.1f} {best[law] / best['steady']:8.2f}x")


if __name__ == "__main__":
    main()
