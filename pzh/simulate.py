"""Simulation of the unit's DAE with IDAS, and the result object users work with.

For a fixed valve state (one-sided oscillation, both closed, both open) the whole run is one
IDAS integration on the drive's grid; the drive's rate is piecewise constant on that grid, so
IDAS restarts only at the grid points.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd

from pzh.drives import Drive
from pzh.model import UnitModel

VALVE_STATES: dict[str, tuple[float, float]] = {
    # name: (s_A, s_B)
    "one-sided-B": (0.0, 1.0),
    "one-sided-A": (1.0, 0.0),
    "B-open": (0.0, 1.0),
    "A-open": (1.0, 0.0),
    "both": (1.0, 1.0),
    "none": (0.0, 0.0),
}


class SimulationError(RuntimeError):
    """The integrator failed; the message says where and what to try."""


@dataclass(frozen=True)
class SolverOptions:
    """IDAS settings (one dict near the call, as in CasADi's own examples).

    BDF order is capped at 2 by default: the lumped network has many lightly damped modes at
    5-250 kHz (short wide lumps have little resistance), which lie outside the stability
    wedge of BDF orders 3-5 and force IDAS into steps of a microsecond. BDF2 is A-stable;
    with it a 50 Hz run needs 5x fewer steps at the same accuracy (docs/numerics.md).
    """

    rtol: float = 1e-4
    atol: float = 1e-3  # on scaled states: MPa, cm^3/s, um, mm/s, mC
    max_order: int = 2
    max_num_steps: int = 1_000_000

    def casadi(self) -> dict:
        return {
            "reltol": self.rtol,
            "abstol": self.atol,
            "max_order": self.max_order,
            "max_num_steps": self.max_num_steps,
            "linear_solver": "csparse",
        }


TIGHT = SolverOptions(rtol=1e-8, atol=1e-8, max_order=5)
"""Tolerances for references and conservation checks."""


@dataclass
class SimResult:
    """Time traces of one simulation, in physical units."""

    t: np.ndarray
    y: np.ndarray  # outputs x time
    x: np.ndarray  # scaled states x time
    z: np.ndarray  # scaled algebraic states x time
    output_names: list[str]
    output_units: list[str]
    params: dict[str, float]
    x_names: list[str] = field(default_factory=list)
    x_scale: np.ndarray | None = None
    label: str = ""
    warnings: list[str] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.y[self.output_names.index(name)]
        except ValueError:
            raise KeyError(f"no output {name!r}; outputs are {self.output_names}") from None

    def state(self, name: str) -> np.ndarray:
        """A differential state in SI units (pressures relative to the fill pressure)."""
        try:
            i = self.x_names.index(name)
        except ValueError:
            raise KeyError(f"no state {name!r}; states are {self.x_names}") from None
        return self.x[i] * self.x_scale[i]

    @property
    def xc_um(self) -> np.ndarray:
        """Output piston displacement [um], positive towards side A."""
        return self["xc_um"]

    def node_pressures(self) -> dict[str, np.ndarray]:
        """Absolute pressure of every node [Pa]."""
        return {n[2:]: self.y[i] for i, n in enumerate(self.output_names) if n.startswith("p:")}

    def min_pressures(self) -> dict[str, float]:
        """Lowest absolute pressure reached in every node [Pa]."""
        return {k: float(v.min()) for k, v in self.node_pressures().items()}

    def to_dataframe(self) -> pd.DataFrame:
        """One row per time point; pressures as ``p_<node>_Pa``."""
        cols: dict[str, np.ndarray] = {"time_s": self.t}
        for name, row in zip(self.output_names, self.y, strict=True):
            if name.startswith("p:"):
                name = "p_" + name[2:].replace("/", "_").replace("[", "_").replace("]", "") + "_Pa"
            cols[name] = row
        return pd.DataFrame(cols)

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dataframe` atomically (temporary file, then rename)."""
        return write_atomic_csv(self.to_dataframe(), path)

    def plot(self, path: str | os.PathLike | None = None, title: str | None = None):
        """Displacement, stack charge and voltage, valve openings on a shared time axis."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
        ax[0].plot(self.t, self["xc_um"], color="k")
        ax[0].set_ylabel("piston x_c [um]")
        ax[1].plot(self.t, self["charge_mC"], color="C0")
        ax[1].set_ylabel("stack charge [mC]")
        ax[2].plot(self.t, self["voltage_V"], color="C1")
        ax[2].set_ylabel("stack voltage [V]")
        ax[3].plot(self.t, self["s_A"], label="valve A")
        ax[3].plot(self.t, self["s_B"], "--", label="valve B")
        ax[3].set_ylabel("opening s [-]")
        ax[3].set_ylim(-0.05, 1.05)
        ax[3].legend(loc="upper right")
        ax[3].set_xlabel("time [s]")
        for a in ax:
            a.grid(True, alpha=0.3)
        fig.suptitle(title or self.label)
        fig.tight_layout()
        if path is not None:
            fig.savefig(path, dpi=120)
            plt.close(fig)
        return fig


def write_atomic_csv(df: pd.DataFrame, path: str | os.PathLike) -> Path:
    """Write a CSV so that a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            df.to_csv(fh, index=False, float_format="%.9g")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def valve_openings(valves: str | tuple[float, float]) -> tuple[float, float]:
    """(s_A, s_B) for a named fixed valve state or a pair of openings in [0, 1]."""
    if isinstance(valves, str):
        if valves not in VALVE_STATES:
            raise ValueError(f"unknown valve state {valves!r}; use one of "
                             f"{', '.join(VALVE_STATES)} or a pair (s_A, s_B)")
        return VALVE_STATES[valves]
    s_A, s_B = (float(v) for v in valves)
    if not (0.0 <= s_A <= 1.0 and 0.0 <= s_B <= 1.0):
        raise ValueError(f"valve openings must be in [0, 1] (got {valves})")
    return s_A, s_B


def _check_drive(model: UnitModel, drive: Drive) -> None:
    want = "voltage" if model.control == "voltage" else "charge"
    if drive.kind != want:
        raise ValueError(
            f"the model is {model.control}-controlled, so it needs a {want} drive "
            f"(got a {drive.kind} drive); build the model with ModelOptions(control=...)"
        )


def simulate(
    model: UnitModel,
    drive: Drive,
    valves: str | tuple[float, float] = "one-sided-B",
    params: dict[str, float] | np.ndarray | None = None,
    solver: SolverOptions | None = None,
    x0: np.ndarray | None = None,
) -> SimResult:
    """Simulate the unit with the valves held in one state, from rest (or ``x0``, scaled).

    Returns a :class:`SimResult` on the drive's time grid. Pressures below the fluid's vapour
    pressure are reported in ``result.warnings`` (and as a Python warning).
    """
    _check_drive(model, drive)
    s_A, s_B = valve_openings(valves)
    p = params if isinstance(params, np.ndarray) else model.params(params)
    solver = solver or SolverOptions()
    t = drive.t
    rate = drive.rate
    U = np.vstack([rate, np.full_like(rate, s_A), np.full_like(rate, s_B)])
    if x0 is None:
        x0, _ = model.rest_state(w0=float(drive.w[0]))
    z0 = np.asarray(model.algebraic_function()(x0, U[:, 0], p)).ravel()
    F = ca.integrator("sim", "idas", model.dae(), float(t[0]), t[1:], solver.casadi())
    try:
        res = F(x0=x0, z0=z0, p=p, u=U)
    except RuntimeError as exc:
        raise SimulationError(
            f"IDAS failed on {drive.label or 'the drive'} with valves {valves}: {exc}. "
            "Try a tighter tolerance, fewer points per cycle, or check the parameters."
        ) from None
    X = np.hstack([np.asarray(x0).reshape(-1, 1), np.asarray(res["xf"])])
    Zs = np.hstack([z0.reshape(-1, 1), np.asarray(res["zf"])])
    Uo = np.hstack([U[:, :1], U])
    Y = np.asarray(model.outputs.map(X.shape[1])(X, Zs, Uo, np.tile(p.reshape(-1, 1),
                                                                     (1, X.shape[1]))))
    result = SimResult(
        t=t.copy(), y=Y, x=X, z=Zs,
        output_names=model.output_names, output_units=model.output_units,
        params=dict(zip(model.p_names, map(float, p), strict=True)),
        x_names=model.x_names, x_scale=model.x_scale,
        label=f"{model.rig.name}: {drive.label}, valves {valves}",
    )
    _pressure_warnings(model, result)
    return result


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
