"""Summary targets: tabulated metrics of a test (a paper's table, a datasheet, a colleague's
summary) instead of its trace.

A ``[[summaries]]`` entry of a fit spec states a test the way a table does (pattern,
frequency, the triangular charge of fig. 5.6) and its metrics with their uncertainties:
peak-to-peak of the last cycle (``pp``), a harmonic's amplitude (``h1``, ``h3``, ...) or a
ratio of two (``h3/h1``), the displacement per cycle of a pumping test (``dx``). The test is
simulated like any other (the same models, the same exact sensitivities); its metrics are
functions of the last cycle of the trace, and their derivatives follow from the trace's
Jacobian by the chain rule (:func:`metrics`). Each residual is ``(metric - value) / sd``, a
row like a prior's: the stated uncertainty is its scale.

What a table can and cannot give: a quantity measured on the rig (table 5.2's peak-to-peak)
is a target, with the table's uncertainty. A quantity of another model is not: fig. 5.27 is
the thesis's simulated response (its caption), and table 5.1 prints simulated/measured - 1
of that simulation, whose own harmonic amplitudes are not printed. Table 5.1 yields a
measured quantity only through that simulation: the measured ratio of two harmonics is the
simulation's ratio times the ratio of the two (1 + pct/100) factors, and the simulation's
ratio has to be read off its response; such a derived target carries the reading's
uncertainty (identification/thesis-tables.toml, docs/thesis.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pzh.drives import triangular_charge
from pzh.errors import InputError
from pzh.io import Experiment
from pzh.valves import parse_pattern

METRIC = re.compile(r"^(pp|dx|h[1-9]\d*)(/h[1-9]\d*)?$")


@dataclass(frozen=True)
class Target:
    """One tabulated metric: its name (``pp``, ``h3``, ``h3/h1``, ``dx``), value and standard
    deviation (um for ``pp``, ``h<k>`` and ``dx``; a ratio is dimensionless)."""

    metric: str
    value: float
    sd: float


@dataclass(frozen=True)
class SummaryTest:
    """A test stated as a table states it, and its targets."""

    name: str
    pattern: str
    freq: float
    charge: float  # peak-to-peak of the triangular charge [C]
    cycles: int
    points_per_cycle: int
    targets: tuple[Target, ...]
    drive_gain_sd: float = 0.0
    """The drive level as a stated unknown: above 0 a gain on the charge with a Gaussian
    prior 1 +- sd (fig. 5.20's caption: simulated "with the corresponding measured charge
    input", a level the table does not print)."""


def check_metric(name: str) -> str:
    """``name`` if it is a metric :func:`metrics` knows, else ValueError naming the forms."""
    if not METRIC.match(name) or ("/" in name and not name.startswith("h")):
        raise InputError(f"unknown metric {name!r}: use pp, dx, h<k> or h<k>/h<j> "
                         "(e.g. h3/h1)")
    return name


def experiment(test: SummaryTest, source: Path, rig: str) -> Experiment:
    """The test as an :class:`~pzh.io.Experiment` with no recording: the stated drive on
    its grid, the pattern's valve windows; the displacement is zero (never compared)."""
    d = triangular_charge(test.freq, test.charge, cycles=test.cycles,
                          points_per_cycle=test.points_per_cycle)
    pat = parse_pattern(test.pattern)
    kind = "pumping" if pat.is_pumping else "oscillation"
    windows = pat.command_windows(test.freq, float(d.t[-1])) if pat.is_pumping else {}
    return Experiment(name=test.name, source=source, csv=source, rig=rig, kind=kind,
                      freq=test.freq, pattern=test.pattern, t=d.t, displacement=np.zeros_like(d.t),
                      charge=d.w, valve_windows=windows, sha256="",
                      report=[f"summary test: {test.pattern} at {test.freq:g} Hz, "
                              f"{test.charge * 1e3:g} mC p-p triangular charge, "
                              f"{test.cycles} cycles"])


def metrics(test: SummaryTest, y: np.ndarray, J: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """The targets' metrics of the trace ``y`` [um] (the test's grid) and their Jacobian
    from the trace's ``J``, on the last cycle: ``pp`` the largest minus the smallest
    sample; ``h<k>`` the amplitude of the k-th harmonic by the DFT of the cycle's samples
    (``2 |sum y_n e^(-2 pi i k n/N)| / N``); ``dx`` the change over the cycle."""
    N = test.points_per_cycle
    yc, Jc = y[-N - 1:], J[-N - 1:]
    n = np.arange(N)
    values, rows = [], []

    def harmonic(k: int) -> tuple[float, np.ndarray]:
        e = np.exp(-2j * np.pi * k * n / N) * (2.0 / N)
        c = e @ yc[:N]
        dc = e @ Jc[:N]
        a = abs(c)
        return a, (np.real(np.conj(c) * dc) / a if a > 0 else np.zeros(J.shape[1]))

    for tg in test.targets:
        head, _, tail = tg.metric.partition("/")
        if head == "pp":
            i, j = int(np.argmax(yc)), int(np.argmin(yc))
            v, g = yc[i] - yc[j], Jc[i] - Jc[j]
        elif head == "dx":
            v, g = yc[-1] - yc[0], Jc[-1] - Jc[0]
        else:
            v, g = harmonic(int(head[1:]))
            if tail:
                b, gb = harmonic(int(tail[1:]))
                v, g = v / b, (g * b - v * gb) / b**2
        values.append(v)
        rows.append(g)
    return np.array(values, float), np.array(rows, float).reshape(len(values), J.shape[1])
