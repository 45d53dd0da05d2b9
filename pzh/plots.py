"""Plots a user opens first: every axis labelled with its unit."""

from __future__ import annotations

import os

import numpy as np

from pzh.files import save_figure


def subplots(nrows: int = 1, ncols: int = 1, **kw):
    """A figure and its axes without pyplot: library plots never switch the user's backend
    (a notebook keeps showing its inline figures) and need no display."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=kw.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **kw)


def bode_plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: str | os.PathLike,
              unit: str = "um/mC", title: str = ""):
    """Magnitude and phase of one or more frequency responses on shared log axes."""
    fig, (am, ap) = subplots(2, 1, sharex=True, figsize=(8, 6))
    for label, (f, H) in curves.items():
        am.loglog(f, np.abs(H), label=label)
        ap.semilogx(f, np.degrees(np.unwrap(np.angle(H))), label=label)
    am.set_ylabel(f"|x_c / input| [{unit}]")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    for a in (am, ap):
        a.grid(True, which="both", alpha=0.3)
    am.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    return path


def experiment_plot(e, path: str | os.PathLike):
    """Raw and conditioned signals of an experiment on a shared time axis."""
    panels = []
    if "current" in e.raw:
        panels.append(("raw current [mA]", e.raw["current"] * 1e3, None))
    if e.charge is not None:
        panels.append(("charge [mC] (conditioned)", e.charge * 1e3, None))
    if e.voltage is not None:
        panels.append(("stack voltage [V]", e.voltage, None))
    panels.append(("displacement [um]", e.raw["displacement"] * 1e6, e.xc_um))
    if "valve_A" in e.raw or "valve_B" in e.raw:  # (a loaded experiment maps both or neither)
        panels.append(("valve commands [V]", e.raw.get("valve_A"), e.raw.get("valve_B")))
    fig, ax = subplots(len(panels), 1, sharex=True, figsize=(8, 1.9 * len(panels) + 1))
    ax = np.atleast_1d(ax)
    for a, (label, y1, y2) in zip(ax, panels, strict=True):
        if label.startswith("valve"):
            if y1 is not None:
                a.plot(e.t, y1, label="A")
            if y2 is not None:
                a.plot(e.t, y2, "--", label="B")
            a.legend(loc="upper right")
        elif y2 is not None:
            a.plot(e.t, y1, color="0.6", lw=0.8, label="raw")
            a.plot(e.t, y2, color="k", lw=1.0, label="conditioned")
            a.legend(loc="upper left")
        else:
            a.plot(e.t, y1, lw=0.8)
        a.set_ylabel(label)
        a.grid(True, alpha=0.3)
    ax[-1].set_xlabel("time [s]")
    fig.suptitle(f"{e.name}: {e.kind}, {e.freq} Hz", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return path
