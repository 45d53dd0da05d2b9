"""Identification speed: the default fit against the fit a user without pzh would write first.

Usage: python benchmarks/identify.py [--quick] [--budget SECONDS]

pzh: ``pzh fit`` on identification/caseII.toml (4 experiments, 6 parameters; exact IDAS
sensitivities, experiments in parallel on all cores). Baseline: ``scipy.optimize.
least_squares`` (TRF, the same bounds, log transforms, start and residual weighting) with
2-point finite-difference Jacobians around ``scipy.integrate.solve_ivp`` (BDF with the sparse
CasADi Jacobian, as benchmarks/simulate.py) simulations of the same model on the same
recorded inputs, one experiment after another. The baseline gets a wall-time budget (default
1800 s, 60 s with --quick); when it runs out the table shows the best cost it reached and
the speed-up as a lower bound.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
warnings.filterwarnings("ignore")


class BudgetError(Exception):
    pass


def baseline(spec, budget_s: float) -> dict:
    from pzh.drives import Drive
    from pzh.identify.experiments import _load_experiments, _schedule, model_key
    from pzh.valves import input_grid

    exps, models = _load_experiments(spec)
    names = [p.name for p in spec.free]
    t0 = time.perf_counter()
    fns = {}
    for k, m in models.items():
        f = m.ode_function()
        J = ca.Function("J", [m.t, m.x, m.u, m.p],
                        [ca.jacobian(f(m.t, m.x, m.u, m.p), m.x)])
        fns[k] = (f, J)
    best = {"cost": math.inf, "nfev": 0, "sims": 0}

    def simulate(pe, vals):
        m = models[model_key(pe)]
        f, J = fns[model_key(pe)]
        sched = _schedule(m, pe, {n: vals[n] for n in vals if n.startswith("valves.")})
        t, U, _ = input_grid(Drive(t=pe.t, w=pe.w, kind="charge"), sched)
        p = m.params({k: v for k, v in vals.items() if k in m.p_names})
        x = m.rest_state(w0=float(pe.w[0]))[0]
        change = np.flatnonzero(np.any(np.abs(np.diff(U, axis=1)) > 0, axis=0)) + 1
        bounds = np.concatenate([[0], change, [U.shape[1]]])
        out = [x]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if time.perf_counter() - t0 > budget_s:
                raise BudgetError
            u = U[:, a]
            sol = solve_ivp(lambda tt, y, u=u: np.asarray(f(tt, y, u, p)).ravel(),
                            (t[a], t[b]), x, method="BDF", t_eval=t[a + 1:b + 1], rtol=1e-5,
                            atol=1e-3, jac=lambda tt, y, u=u: J(tt, y, u, p).sparse())
            if not sol.success:
                raise RuntimeError(sol.message)
            out.extend(sol.y.T)
            x = sol.y[:, -1]
        X = np.array(out).T
        i = m.index["x_c"]
        rows = np.searchsorted(t, pe.t - 1e-12)
        best["sims"] += 1
        return X[i, rows] * m.x_scale[i] * 1e6

    def residuals(phi):
        vals = dict(spec.fixed)
        vals.update({p.name: p.from_phi(x) for p, x in zip(spec.free, phi, strict=True)})
        res = []
        for pe in exps:
            r = (simulate(pe, vals) - pe.y)[pe.sel]
            r = r - r.mean()
            res.append(r * math.sqrt(pe.spec.weight / r.size) / pe.sigma)
        r = np.concatenate(res)
        cost = 0.5 * float(r @ r)
        best["nfev"] += 1
        best["cost"] = min(best["cost"], cost)
        return r

    lo = np.array([p.to_phi(p.lower) for p in spec.free])
    hi = np.array([p.to_phi(p.upper) for p in spec.free])
    x0 = np.array([p.to_phi(p.guess) for p in spec.free])
    status = "converged"
    try:
        least_squares(residuals, x0, jac="2-point", bounds=(lo, hi), method="trf",
                      x_scale="jac", max_nfev=spec.max_nfev, xtol=3e-4, ftol=1e-4)
    except BudgetError:
        status = f"stopped at the {budget_s:.0f} s budget"
    return {"wall_s": time.perf_counter() - t0, "cost": best["cost"], "nfev": best["nfev"],
            "sims": best["sims"], "status": status, "names": names}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="baseline budget 60 s")
    ap.add_argument("--budget", type=float, default=None, help="baseline budget [s]")
    args = ap.parse_args()
    budget = args.budget or (60.0 if args.quick else 1800.0)
    from pzh.identify import fit, load_spec

    spec = load_spec(ROOT / "identification" / "caseII.toml")
    t = time.perf_counter()
    r = fit(spec, progress=False, jobs=0)
    t_pzh = time.perf_counter() - t
    b = baseline(spec, budget)
    print(f"default fit: {len(spec.experiments)} experiments, {len(spec.free)} parameters "
          f"({', '.join(p.name for p in spec.free)}), same start and bounds")
    print(f"{'method':58s} {'wall s':>8s} {'evals':>6s} {'cost':>10s}  status")
    print(f"{'pzh fit (exact IDAS sensitivities, experiments in parallel)':58s} "
          f"{t_pzh:8.1f} {r.nfev:6d} {r.cost:10.4g}  {r.status}")
    print(f"{'least_squares 2-point FD + solve_ivp BDF (serial)':58s} {b['wall_s']:8.1f} "
          f"{b['nfev']:6d} {b['cost']:10.4g}  {b['status']} ({b['sims']} simulations)")
    ratio = b["wall_s"] / t_pzh
    bound = ">" if b["status"] != "converged" else ""
    print(f"speed-up {bound}{ratio:.1f}x" + (
        f"; the baseline's best cost {b['cost']:.4g} vs pzh {r.cost:.4g}"
        if b["status"] != "converged" else ""))


if __name__ == "__main__":
    sys.exit(main())
