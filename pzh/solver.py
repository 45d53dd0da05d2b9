"""The integrator's settings and the one IDAS factory, for simulation (:mod:`pzh.simulate`)
and sensitivities (:mod:`pzh.sensitivity`) alike; neither imports the other.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from pzh import modal


class SimulationError(RuntimeError):
    """The integrator failed; the message says where and what to try."""


@dataclass(frozen=True)
class SolverOptions:
    """Integrator settings; the IDAS ones in one dict near the call, as in CasADi's examples.

    BDF order is capped at 2 by default: the lumped network has many lightly damped modes at
    5-250 kHz (short wide lumps have little resistance), which lie outside the stability
    wedge of BDF orders 3-5 and force IDAS into steps of a microsecond. BDF2 is A-stable;
    with it a 50 Hz run needs 5x fewer steps at the same accuracy (docs/numerics.md).

    ``method``: ``"idas"``; ``"modal"`` (:mod:`pzh.modal`: the linear network integrated
    exactly in its eigenbasis, the nonlinear rows iterated; fixed valve states only); or
    ``"auto"`` (the default): modal for runs at a fixed valve state when ``atol >= 1e-4``,
    IDAS for every switching run, for tighter tolerances (the modal method's own error, from
    its interpolation of the nonlinear terms, does not shrink with the tolerance) and
    whenever the modal iteration does not converge.
    """

    method: Literal["auto", "idas", "modal"] = "auto"
    rtol: float = 1e-5
    atol: float = 1e-3  # on scaled states: MPa, cm^3/s, um, mm/s, mC
    max_order: int = 2
    max_num_steps: int = 1_000_000
    keep_algebraic: bool = False
    """Integrate the valve flows as algebraic states. Off by default: they are explicit
    (``q = G(s) dp``), and eliminating them keeps the forward sensitivities consistent when a
    valve input jumps (IDAS does not re-initialise algebraic sensitivities at a restart)."""
    sens_error_control: bool = True  # include forward sensitivities in IDAS's error test
    modal_options: modal.ModalOptions = field(default_factory=modal.ModalOptions)
    """Steps, passes and refinements of the modal integrator (:class:`pzh.modal.ModalOptions`)."""

    def casadi(self) -> dict:
        return {
            "reltol": self.rtol,
            "abstol": self.atol,
            "max_order": self.max_order,
            "max_num_steps": self.max_num_steps,
            "linear_solver": "csparse",
            "fsens_err_con": self.sens_error_control,
            # SUNDIALS's and CasADi's own lines on stderr (IDAS's "mxstep steps taken", one
            # "Inf detected" per Jacobian evaluation) would come before, and bury, the one
            # line pzh gives for a failed run
            "disable_internal_warnings": True,
            "show_eval_warnings": False,
        }


TIGHT = SolverOptions(method="idas", rtol=1e-8, atol=1e-8, max_order=5)
"""Tolerances for references and conservation checks."""


@contextlib.contextmanager
def native_stderr(lines: list[str]) -> Iterator[None]:
    """Inside, what CasADi and SUNDIALS write to stderr is kept in ``lines`` instead: IDAS
    prints "At t = ..., mxstep steps taken" before it raises, which would come before, and
    bury, the one line pzh gives. CasADi's Python bindings write through ``sys.stderr``;
    native code writing to the process's fd 2 is caught too."""
    kept = io.StringIO()
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no fd 2 to redirect
        saved = None
    with tempfile.TemporaryFile() as tmp, contextlib.redirect_stderr(kept):
        if saved is not None:
            os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            tmp.seek(0)
            text = kept.getvalue() + tmp.read().decode(errors="replace")
            lines.extend(line.strip(" ,") for line in text.splitlines() if line.strip())


def idas_failure(exc: RuntimeError, lines: list[str]) -> str:
    """IDAS's reason for a failed run, in one line: its return flag and where it stopped."""
    text = str(exc)
    flag = text[text.find("returned"):].split(".")[0] if "returned" in text else text[-120:]
    where = next((line.replace(", ,", ",").rstrip(".").replace("At t", "at t", 1)
                  for line in lines if line.startswith("At t")), "")
    return " ".join(part for part in ("IDAS " + flag.strip(), where) if part)


FIRST_TIME = 1.0
"""The latest first requested time [s] after a run's start that IDAS's initial-condition
iteration is scaled by (:func:`idas`)."""


def idas(name: str, dae: dict, t: np.ndarray, solver: SolverOptions) -> ca.Function:
    """The IDAS integrator of a CasADi DAE dict with outputs at ``t[1:]``: the one factory
    for simulation (:func:`integrator`) and sensitivities (:mod:`pzh.sensitivity`).

    IDAS's consistent initial conditions (``IDACalcIC``) take a first requested time to
    scale their Newton iteration; CasADi's default puts it at the end of the whole run,
    and from about 4 s of a 50 Hz run (200 cycles) that iteration fails at once
    (``IDA_LINESEARCH_FAIL``; 2 s pass). It is held to at most :data:`FIRST_TIME` after
    the start; shorter runs keep CasADi's default (at the first output time instead, tight
    runs' central differences moved by 0.2-0.9 %)."""
    t = np.asarray(t, float)
    opts = solver.casadi()
    if t.size > 1 and t[-1] - t[0] > FIRST_TIME:
        opts["first_time"] = float(FIRST_TIME / (t[-1] - t[0]))
    return ca.integrator(name, "idas", dae, float(t[0]), t[1:], opts)
