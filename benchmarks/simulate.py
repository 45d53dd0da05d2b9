"""Simulation speed: pzh (IDAS on the CasADi DAE) against scipy solve_ivp on the same model.

Prints a table. Usage: python benchmarks/simulate.py [--quick]

- one-sided 50 Hz on the default rig: wall time per simulated second, for pzh's default
  solver settings and for scipy's BDF with the sparse Jacobian from CasADi (the valve flows
  eliminated), each at the loosest tolerance that reaches the same accuracy against a
  tight-tolerance IDAS reference (max error in x_c over the run);
- cost versus lumps (every segment's lump count x1, x2, x4, x8).
Ratios are taken within the same run, since the machines are noisy.
"""

from __future__ import annotations

import argparse
import time
import warnings

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from pzh.drives import triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions, simulate

warnings.filterwarnings("ignore", message=".*vapour pressure.*")


def best_of(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def scipy_bdf(model, drive, rtol, atol_scaled):
    """solve_ivp BDF on the ODE form, restarted at every corner of the drive."""
    f = model.ode_function()
    J = ca.Function("J", [model.x, model.u, model.p], [ca.jacobian(f(model.x, model.u, model.p),
                                                                   model.x)])
    p = model.params()
    x0, _ = model.rest_state()
    rate = drive.rate
    corners = np.flatnonzero(np.abs(np.diff(rate)) > 0) + 1
    bounds = np.concatenate([[0], corners, [rate.size]])
    xs = [x0]
    x = x0
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        u = np.array([rate[a], 0.0, 1.0])
        sol = solve_ivp(lambda t, y, u=u: np.asarray(f(y, u, p)).ravel(),
                        (drive.t[a], drive.t[b]), x, method="BDF", t_eval=drive.t[a + 1:b + 1],
                        jac=lambda t, y, u=u: J(y, u, p).sparse(), rtol=rtol, atol=atol_scaled)
        if not sol.success:
            raise RuntimeError(sol.message)
        xs.append(sol.y.T)
        x = sol.y[:, -1]
    X = np.vstack([xs[0][None, :]] + xs[1:]).T
    return X[model.index["x_c"]] * model.x_scale[model.index["x_c"]] * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="short form for CI")
    args = ap.parse_args()
    cycles = 2 if args.quick else 5
    repeat = 1 if args.quick else 3
    rig = load_rig()
    model = build_model(rig)
    drive = triangular_charge(50.0, 6.5e-3, cycles=cycles)
    T = drive.duration

    ref = simulate(model, drive, solver=SolverOptions(rtol=1e-10, atol=1e-10, max_order=5)).xc_um
    t_pzh, res = best_of(lambda: simulate(model, drive), repeat)
    err_pzh = np.abs(res.xc_um - ref).max()

    rows = [("pzh IDAS (default: BDF<=2, rtol 1e-4)", t_pzh, err_pzh)]
    cut = build_model(rig, ModelOptions(inertia_cutoff=20e3))
    t_cut, res_cut = best_of(lambda: simulate(cut, drive), repeat)
    rows.append(("pzh IDAS, inertia_cutoff 20 kHz", t_cut, np.abs(res_cut.xc_um - ref).max()))
    t_base = None
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6):
        t_s, xc = best_of(lambda rtol=rtol: scipy_bdf(model, drive, rtol, 1e-3 * rtol / 1e-4),
                          1)
        err = np.abs(xc - ref).max()
        rows.append((f"scipy solve_ivp BDF, rtol {rtol:g}", t_s, err))
        if err <= err_pzh:
            t_base = t_s
            break
    print(f"one-sided 50 Hz, default rig, {T:g} s simulated ({model.nx} states)")
    print(f"{'solver':44s} {'wall s':>8s} {'s per sim s':>12s} {'max err um':>11s}")
    for name, t, e in rows:
        print(f"{name:44s} {t:8.3f} {t / T:12.3f} {e:11.2e}")
    print(f"real-time factor of pzh: {T / t_pzh:.2f}x faster than real time")
    if t_base is not None:
        print(f"speed-up over solve_ivp at equal or better accuracy: {t_base / t_pzh:.1f}x")
    else:
        print("solve_ivp did not reach pzh's accuracy within rtol 1e-6 (speed-up > "
              f"{rows[-1][1] / t_pzh:.1f}x)")

    print("\ncost versus lumps (one-sided 50 Hz, pzh default solver)")
    print(f"{'lumps x':>8s} {'states':>7s} {'wall s':>8s} {'s per sim s':>12s} {'per state':>10s}")
    base = None
    for k in (1, 2, 4, 8):
        m = build_model(rig, ModelOptions(lump_factor=k))
        t, _ = best_of(lambda m=m: simulate(m, drive), repeat)
        base = base or t / m.nx
        print(f"{k:8d} {m.nx:7d} {t:8.3f} {t / T:12.3f} {t / m.nx / base:10.2f}")


if __name__ == "__main__":
    main()
