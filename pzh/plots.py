"""Plots a user opens first: every axis labelled with its unit."""

from __future__ import annotations

import os

import numpy as np


def bode_plot(curves: dict[str, tuple[np.ndarray, np.ndarray]], path: str | os.PathLike,
              unit: str = "um/mC", title: str = ""):
    """Magnitude and phase of one or more frequency responses on shared log axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (am, ap) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
