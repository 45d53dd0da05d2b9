"""Evaluating CasADi Functions on NumPy arrays without element-wise conversion.

CasADi converts a NumPy argument to a DM (and a DM result back) element by element, about
50 ns per number: for a 74-state model on a 10 000-point grid that is 35 ms each way, more
than the integration itself. :func:`call` hands the arrays' memory to the Function through a
``FunctionBuffer`` instead (measured: output map of 1 001 points 8.8 ms -> 1.1 ms).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def call(f: ca.Function, args: dict[str, object], outputs: list[str]) -> dict[str, np.ndarray]:
    """``f`` evaluated on ``args`` (by input name; scalars and arrays broadcast to the input's
    shape, a 1-D array of the input's height as a column; missing inputs are zero); returns
    the named ``outputs`` as dense arrays.

    Falls back to the ordinary call for sparse inputs or outputs. Raises ``RuntimeError`` if
    the Function reports a failure (as an ordinary call does).
    """
    sparse = any(not f.sparsity_in(f.index_in(n)).is_dense() for n in args) or any(
        not f.sparsity_out(f.index_out(n)).is_dense() for n in outputs)
    if sparse:
        res = f.call({k: ca.DM(np.asarray(v, float)) if not isinstance(v, ca.DM) else v
                      for k, v in args.items()})
        return {n: np.asarray(res[n].full()) for n in outputs}
    buf, evaluate = f.buffer()
    held = []  # the buffers must outlive the evaluation
    for name, value in args.items():
        i = f.index_in(name)
        shape = (f.size1_in(i), f.size2_in(i))
        a = np.asarray(value, dtype=float)
        if a.ndim == 1 and a.size == shape[0]:  # a column, repeated along the input's width
            a = a.reshape(-1, 1)
        a = np.broadcast_to(a, shape)
        flat = np.ascontiguousarray(a.T).ravel()  # CasADi stores column by column
        held.append(flat)
        buf.set_arg(i, memoryview(flat))
    out = {}
    for name in outputs:
        i = f.index_out(name)
        shape = (f.size1_out(i), f.size2_out(i))
        flat = np.zeros(shape[0] * shape[1])
        buf.set_res(i, memoryview(flat))
        out[name] = (flat, shape)
    evaluate()
    if buf.ret() != 0:
        try:
            status = f.stats().get("return_status", "")
        except RuntimeError:  # the buffer's memory keeps no statistics
            status = ""
        raise RuntimeError(f"{f.name()} failed (return code {buf.ret()}) {status}".rstrip())
    return {n: flat.reshape(shape[1], shape[0]).T for n, (flat, shape) in out.items()}
