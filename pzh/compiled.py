"""CasADi SX functions evaluated at many points by a compiled loop (numba).

CasADi's virtual machine costs about 3 ns per instruction and point; the model's output map
(343 instructions) takes 9 ms for 10 000 points, a fifth of a 50 Hz second's modal
integration. :func:`compiled_map` turns an SX function's instruction list into a straight-line
numba kernel looped over the points (about 10x faster), cached on disk by the hash of its
source (``$PZH_CACHE``, default ``~/.cache/pzh``) so that a new process compiles nothing. An
instruction without a translation raises ``NotImplementedError`` and the callers keep
CasADi's map.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

import casadi as ca
import numpy as np

from pzh.fastcall import call
from pzh.files import numba_cache, user_cache, write_text
from pzh.memo import Memo

_BINARY = {
    "OP_ADD": "{0} + {1}", "OP_SUB": "{0} - {1}", "OP_MUL": "{0} * {1}", "OP_DIV": "{0} / {1}",
    "OP_POW": "{0} ** {1}", "OP_CONSTPOW": "{0} ** {1}", "OP_FMAX": "max({0}, {1})",
    "OP_FMIN": "min({0}, {1})", "OP_ATAN2": "math.atan2({0}, {1})",
    "OP_HYPOT": "math.hypot({0}, {1})", "OP_COPYSIGN": "math.copysign({0}, {1})",
    "OP_FMOD": "math.fmod({0}, {1})", "OP_IF_ELSE_ZERO": "({1} if {0} != 0 else 0.0)",
    "OP_LT": "(1.0 if {0} < {1} else 0.0)", "OP_LE": "(1.0 if {0} <= {1} else 0.0)",
    "OP_EQ": "(1.0 if {0} == {1} else 0.0)", "OP_NE": "(1.0 if {0} != {1} else 0.0)",
    "OP_AND": "(1.0 if {0} != 0 and {1} != 0 else 0.0)",
    "OP_OR": "(1.0 if {0} != 0 or {1} != 0 else 0.0)",
}
_UNARY = {
    "OP_ASSIGN": "{0}", "OP_NEG": "-{0}", "OP_SQ": "{0} * {0}", "OP_TWICE": "2.0 * {0}",
    "OP_INV": "1.0 / {0}", "OP_SQRT": "math.sqrt({0})", "OP_EXP": "math.exp({0})",
    "OP_LOG": "math.log({0})", "OP_SIN": "math.sin({0})", "OP_COS": "math.cos({0})",
    "OP_TAN": "math.tan({0})", "OP_ASIN": "math.asin({0})", "OP_ACOS": "math.acos({0})",
    "OP_ATAN": "math.atan({0})", "OP_SINH": "math.sinh({0})", "OP_COSH": "math.cosh({0})",
    "OP_TANH": "math.tanh({0})", "OP_ASINH": "math.asinh({0})", "OP_ACOSH": "math.acosh({0})",
    "OP_ATANH": "math.atanh({0})", "OP_FABS": "abs({0})", "OP_ERF": "math.erf({0})",
    "OP_FLOOR": "float(math.floor({0}))", "OP_CEIL": "float(math.ceil({0}))",
    "OP_NOT": "(1.0 if {0} == 0 else 0.0)",
    "OP_SIGN": "(1.0 if {0} > 0 else (-1.0 if {0} < 0 else 0.0))",
    "OP_LOG1P": "math.log1p({0})", "OP_EXPM1": "math.expm1({0})",
}
_CODES = {getattr(ca, k): k for k in dir(ca) if k.startswith("OP_")}


def kernel_source(f: ca.Function) -> str:
    """Python source of a numba kernel evaluating ``f`` at every point: arguments are the
    inputs as (points or 1) x nnz arrays and the outputs as points x nnz arrays."""
    if not f.is_a("SXFunction"):
        raise NotImplementedError(f"{f.name()} is not an SX function")
    n_in, n_out = f.n_in(), f.n_out()
    args = [f"i{j}" for j in range(n_in)] + [f"o{j}" for j in range(n_out)]
    body = []
    for k in range(f.n_instructions()):
        op = _CODES.get(f.instruction_id(k), "?")
        ins, outs = f.instruction_input(k), f.instruction_output(k)
        if op == "OP_INPUT":
            body.append(f"w{outs[0]} = i{ins[0]}[r{ins[0]}, {ins[1]}]")
        elif op == "OP_OUTPUT":
            body.append(f"o{outs[0]}[k, {outs[1]}] = w{ins[0]}")
        elif op == "OP_CONST":
            body.append(f"w{outs[0]} = {float(f.instruction_constant(k))!r}")
        elif op in _BINARY:
            body.append(f"w{outs[0]} = " + _BINARY[op].format(f"w{ins[0]}", f"w{ins[1]}"))
        elif op in _UNARY:
            body.append(f"w{outs[0]} = " + _UNARY[op].format(f"w{ins[0]}"))
        else:
            raise NotImplementedError(f"no translation of CasADi's {op} (in {f.name()})")
    lines = ["import math", "import numba", "",
             "@numba.njit(cache=True, error_model='numpy', nogil=True)",
             f"def kernel({', '.join(args)}):",
             "    n = o0.shape[0]" if n_out else "    n = 0",
             "    for k in range(n):"]
    lines += [f"        r{j} = k if i{j}.shape[0] > 1 else 0" for j in range(n_in)]
    lines += ["        " + b for b in body]
    return "\n".join(lines) + "\n"


def _cache_dir() -> Path | None:
    numba_cache()
    return user_cache("kernels")


def _name(source: str) -> str:
    return "pzh_kernel_" + hashlib.sha1(source.encode()).hexdigest()[:16]


def _on_disk(f: ca.Function, kept: Evaluations) -> bool:
    """Whether this machine compiled ``f``'s kernel before (then loading it is cheap)."""
    key = (f.name(), f.n_instructions())
    if key not in kept.on_disk:
        d = _cache_dir()
        try:
            kept.on_disk[key] = d is not None and (d / f"{_name(kernel_source(f))}.py").exists()
        except NotImplementedError:
            kept.on_disk[key] = False
    return kept.on_disk[key]


def _load(source: str):
    name = _name(source)
    if name in sys.modules:
        return sys.modules[name].kernel
    d = _cache_dir()
    if d is None:  # compile in memory, without the disk cache
        scope: dict = {}
        exec(compile(source.replace("cache=True", "cache=False"), name, "exec"), scope)
        return scope["kernel"]
    path = d / f"{name}.py"
    if not path.exists():
        write_text(path, source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[name] = module
    return module.kernel


class CompiledMap:
    """``f`` at many points: ``cm({name: array}, n)`` -> ``{output name: nnz x n array}``.

    An input is either one column per point (``rows x n``) or one column for all (``rows``
    or ``rows x 1``); missing inputs are zero. Outputs are column-major views (as CasADi
    stores them)."""

    def __init__(self, f: ca.Function):
        for j in range(f.n_in()):
            if not f.sparsity_in(j).is_dense() or f.size2_in(j) != 1:
                raise NotImplementedError(f"{f.name()}: input {j} is not a dense column")
        for j in range(f.n_out()):
            if not f.sparsity_out(j).is_dense() or f.size2_out(j) != 1:
                raise NotImplementedError(f"{f.name()}: output {j} is not a dense column")
        self.f = f
        self.kernel = _load(kernel_source(f))

    def __call__(self, args: dict[str, object], n: int) -> dict[str, np.ndarray]:
        f = self.f
        ins = []
        for j in range(f.n_in()):
            rows = f.size1_in(j)
            a = np.asarray(args.get(f.name_in(j), 0.0), dtype=float)
            if a.ndim == 1 and rows == 1 and a.size == n:
                a = a.reshape(1, n)
            if a.ndim == 2 and a.shape[1] == n and n > 1:
                ins.append(np.ascontiguousarray(a.T))  # points x rows
            else:
                ins.append(np.ascontiguousarray(np.broadcast_to(a.reshape(-1), (rows,))
                                                ).reshape(1, rows))
        outs = [np.empty((n, f.size1_out(j))) for j in range(f.n_out())]
        self.kernel(*ins, *outs)
        return {f.name_out(j): outs[j].T for j in range(f.n_out())}


COMPILE_WORK = 1e6
"""Instructions x points from which a kernel is compiled (about 3 ms in CasADi's machine;
the first compilation of a function takes 0.2-2 s, later processes load it from disk)."""


class Evaluations:
    """What :func:`evaluate` keeps for one model: the compiled kernel of every function (None
    where it has no translation or numba could not type it) and the last sixteen CasADi maps
    by function and point count; whether a kernel is on disk already."""

    def __init__(self) -> None:
        self.kernels: dict[tuple[str, int], CompiledMap | None] = {}
        self.on_disk: dict[tuple[str, int], bool] = {}
        self.maps = Memo(keep=16)

    def clear(self) -> None:
        self.kernels.clear()
        self.on_disk.clear()
        self.maps.clear()


def evaluate(f: ca.Function, args: dict[str, object], n: int, kept: Evaluations) -> dict:
    """``f`` at ``n`` points (inputs as for :class:`CompiledMap`): compiled when the work
    repays it or a kernel already exists, else CasADi's map through the buffer interface."""
    key = (f.name(), f.n_instructions())
    if key in kept.kernels or f.n_instructions() * n >= COMPILE_WORK or _on_disk(f, kept):
        cm = compiled_map(f, kept)
        if cm is not None:
            try:
                return cm(args, n)
            except Exception:  # numba could not type the kernel: CasADi's map from now on
                kept.kernels[key] = None
    F = kept.maps.get((f.name(), f.n_instructions(), n), lambda: f.map(n))
    return call(F, args, [f.name_out(j) for j in range(f.n_out())])


def compiled_map(f: ca.Function, kept: Evaluations | None = None) -> CompiledMap | None:
    """A :class:`CompiledMap` of ``f`` (memoised in ``kept``), or None where ``f`` has an
    instruction without a translation (the caller then uses CasADi's map)."""
    key = (f.name(), f.n_instructions())
    if kept is not None and key in kept.kernels:
        return kept.kernels[key]
    try:
        cm = CompiledMap(f)
    except NotImplementedError:
        cm = None
    if kept is not None:
        kept.kernels[key] = cm
    return cm
