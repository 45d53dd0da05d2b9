"""Compiled evaluation of CasADi SX functions (pzh.compiled) against CasADi itself."""

import casadi as ca
import numpy as np
import pytest

from pzh import compiled
from pzh.model import ModelOptions, build_model


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PZH_CACHE", str(tmp_path))


def _casadi_map(f, args, n):
    ins = []
    for j in range(f.n_in()):
        a = np.asarray(args[f.name_in(j)], float)
        if a.ndim == 1 and f.size1_in(j) == 1 and a.size == n:
            a = a.reshape(1, n)
        ins.append(a if a.ndim == 2 else np.tile(a.reshape(-1, 1), (1, n)))
    res = f.map(n)(*ins)
    res = res if isinstance(res, (list, tuple)) else [res]
    return {f.name_out(j): np.asarray(res[j]) for j in range(f.n_out())}


def test_every_translated_operation_matches_casadi():
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y")
    e = [ca.sin(x[0]) * y + 2.5, ca.tanh(x[1]) / ca.fmax(y, 1e-3), ca.sqrt(x[0] ** 2 + 1) ** 1.5,
         ca.if_else(x[2] > 0.3, x[0] * x[1], -x[2]), ca.fabs(x[1] - y), ca.exp(-x[2]) - ca.log(y),
         ca.fmin(x[0], x[1]) ** y, ca.atan2(x[0], y), 1 / x[2], ca.sign(x[1] - 0.5)]
    f = ca.Function("f", [x, y], [ca.vertcat(*e)], ["x", "y"], ["out"])
    rng = np.random.default_rng(1)
    n = 500
    args = {"x": rng.uniform(0.05, 1.0, (3, n)), "y": np.array([0.7])}
    cm = compiled.CompiledMap(f)
    got = cm(args, n)["out"]
    want = _casadi_map(f, args, n)["out"]
    assert np.allclose(got, want, rtol=1e-13, atol=1e-14)


def test_model_outputs_and_valve_flows_match_casadi(rig):
    m = build_model(rig, ModelOptions(pumping=True))  # the polytropic law: pow, fmax
    rng = np.random.default_rng(2)
    n = 300
    X = rng.normal(0, 0.3, (m.nx, n))
    U = np.vstack([rng.normal(0, 0.5, n), rng.uniform(0, 1, (4, n))])
    args = {"t": rng.uniform(0, 1, n), "x": X, "u": U, "p": m.params()}
    z = compiled.CompiledMap(m.algebraic_function())(args, n)["z"]
    assert np.allclose(z, _casadi_map(m.algebraic_function(), args, n)["z"], rtol=1e-12)
    args["z"] = z
    y = compiled.CompiledMap(m.outputs)(args, n)["y"]
    want = _casadi_map(m.outputs, args, n)["y"]
    assert np.allclose(y, want, rtol=1e-12, atol=1e-9 * np.abs(want).max())


def test_kernels_are_cached_on_disk(tmp_path):
    x = ca.SX.sym("x")
    f = ca.Function("g", [x], [x * x + 1.0], ["x"], ["y"])
    compiled.CompiledMap(f)
    assert list((tmp_path / "kernels").glob("pzh_kernel_*.py"))
    assert compiled._on_disk(f, compiled.Evaluations())


def test_untranslated_operation_falls_back_to_casadi():
    x = ca.SX.sym("x", 2)
    f = ca.Function("h", [x], [ca.mtimes(x.T, x) + ca.erfinv(x[0] / 2)], ["x"], ["y"])
    assert compiled.compiled_map(f) is None  # no erfinv in the kernel language
    n = 50
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (2, n))
    got = compiled.evaluate(f, {"x": X}, n, compiled.Evaluations())["y"]
    assert np.allclose(got, _casadi_map(f, {"x": X}, n)["y"])


def test_a_modal_simulation_writes_nothing_inside_the_package(tmp_path):
    """A new process (its interpreter told not to write bytecode) runs the modal integrator's
    numba loops and the compiled output map: every file it writes is in the user's cache
    (``PZH_CACHE``), none beside pzh's sources, where an installed package would be changed."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import pzh

    package = Path(pzh.__file__).parent
    before = {p: p.stat().st_mtime_ns for p in package.rglob("*") if p.is_file()}
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PZH_CACHE=str(tmp_path / "cache"), PYTHONDONTWRITEBYTECODE="1")
    code = ("from pzh.cli import main; raise SystemExit(main(['simulate', '--pattern', "
            "'one-sided-B', '--freq', '50', '--cycles', '2', '--solver', 'modal', '--out', "
            f"{str(tmp_path / 'o.csv')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    after = {p: p.stat().st_mtime_ns for p in package.rglob("*") if p.is_file()}
    changed = sorted(str(p.relative_to(package)) for p in after if before.get(p) != after[p])
    assert not changed, changed
    assert not list(package.rglob("*.nb[ic]"))  # nor numba caches from an earlier run
    written = [p.name for p in (tmp_path / "cache").rglob("*") if p.is_file()]
    assert any(n.endswith(".nbi") for n in written), written  # the numba loops were cached there
