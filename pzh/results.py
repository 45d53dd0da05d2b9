"""The result of a simulation: time traces in physical units, and their files.

:class:`SimResult` holds every output of the unit on the run's grid (node pressures, flows,
displacements, the stack's charge and voltage, region masses), the scaled states, and what
produced them (parameters, solver, valve modes). Its CSV and figures are written atomically
(:mod:`pzh.files`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd

from pzh.files import save_figure, write_csv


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
    modes: list[tuple[float, float, str]] = field(default_factory=list)
    method: Literal["idas", "modal"] = "idas"
    """Which integrator ran: IDAS, or the modal integrator (:mod:`pzh.modal`)."""
    fallback: str = ""
    """Why the modal integrator gave way to IDAS (``method = "auto"``), or empty."""
    solver: str = ""  # the run described for people, e.g. "IDAS (BDF <= 2)", "modal, 4 passes"
    solver_stats: dict[str, float] = field(default_factory=dict)
    """The modal integrator's run: ``passes``, ``steps``, ``refinements``, ``error_estimate``
    (its estimated global error over the tolerances); empty for IDAS."""
    regions: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """The fluid regions the valves separate (:meth:`pzh.network.Network.regions`), each
    with the valves that bound it (and ``"reservoir"`` where a line joins it to one)."""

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

    def _pressure_rows(self) -> dict[str, int]:
        """Output row of every node's pressure, by node name."""
        return {n[2:]: i for i, n in enumerate(self.output_names) if n.startswith("p:")}

    def node_pressures(self) -> dict[str, np.ndarray]:
        """Absolute pressure of every node [Pa]."""
        return {k: self.y[i] for k, i in self._pressure_rows().items()}

    def min_pressures(self) -> dict[str, float]:
        """Lowest absolute pressure reached in every node [Pa]."""
        # one reduction over the whole array (row by row would stride through a column-major
        # one: 24 ms against 2 with 8x lumps)
        low = self.y.min(axis=1)
        return {k: float(low[i]) for k, i in self._pressure_rows().items()}

    def fluid_mass(self) -> pd.DataFrame:
        """Fluid mass of every region and of all of them (``total``) [kg], by time [s]."""
        cols = {n[2:]: self.y[i] for i, n in enumerate(self.output_names) if n.startswith("m:")}
        return pd.DataFrame(cols, index=pd.Index(self.t, name="time_s"))

    def trapped_mass(self) -> pd.DataFrame:
        """:meth:`fluid_mass` where it cannot change, NaN elsewhere [kg].

        A region's mass is trapped while every valve bounding it is fully closed (opening
        exactly 0) and leak-free (``valves.leakage = 0``) and no reservoir joins it; the total
        wherever no region meets a reservoir. The equations conserve it exactly, so what it
        changes by in a trapped stretch is the integrator's error.
        """
        mass = self.fluid_mass()
        tight = self.params.get("valves.leakage", 0.0) == 0.0
        closed = {v: self[f"s_{v}"] == 0.0 for v in ("A", "B")}
        for name, bounds in self.regions.items():
            trapped = np.full(self.t.size, tight and "reservoir" not in bounds)
            for v in bounds:
                if v in closed:
                    trapped &= closed[v]
            mass.loc[~trapped, name] = np.nan
        if any("reservoir" in b for b in self.regions.values()):
            mass["total"] = np.nan
        return mass

    def to_dataframe(self) -> pd.DataFrame:
        """One row per time point; pressures as ``p_<node>_Pa``, region masses as
        ``mass_<region>_kg``."""
        cols: dict[str, np.ndarray] = {"time_s": self.t}
        for name, row in zip(self.output_names, self.y, strict=True):
            if name.startswith("p:"):
                name = "p_" + name[2:].replace("/", "_").replace("[", "_").replace("]", "") + "_Pa"
            elif name.startswith("m:"):
                name = "mass_" + name[2:].replace(".", "_") + "_kg"
            cols[name] = row
        return pd.DataFrame(cols)

    def to_csv(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dataframe` atomically (temporary file, then rename)."""
        return write_csv(self.to_dataframe(), path)

    def plot(self, path: str | os.PathLike | None = None, title: str | None = None):
        """Displacement, valve openings and stack stroke on a shared time axis (fig. 5.47)."""
        from pzh.plots import subplots

        panels = [("xc_um", "piston x_c [um]")]
        panels.append(("valves", "valve opening s [-]"))
        if "xr_um" in self.output_names:
            panels.append(("xr_um", "stack stroke x_r [um]"))
        panels.append(("charge_mC", "stack charge [mC]"))
        fig, ax = subplots(len(panels), 1, sharex=True, figsize=(8, 2.0 * len(panels) + 1))
        for a, (name, ylabel) in zip(ax, panels, strict=True):
            if name == "valves":
                a.plot(self.t, self["s_A"], label="valve A")
                a.plot(self.t, self["s_B"], "--", label="valve B")
                a.set_ylim(-0.05, 1.05)
                a.legend(loc="upper right")
            else:
                a.plot(self.t, self[name], color="k" if name == "xc_um" else "C2")
            a.set_ylabel(ylabel)
            a.grid(True, alpha=0.3)
        ax[-1].set_xlabel("time [s]")
        fig.suptitle(title or self.label, fontsize=10)
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path, dpi=120)
        return fig
