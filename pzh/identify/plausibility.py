"""Is a fitted set physical? Checks of the identified model on its own tests, reported with
the fit beside its statistical warnings (``FitResult.plausibility``, ``result.json``, the
report and ``pzh fit``'s output).

A fit minimises residuals; it does not know that the lumped model does not cavitate, that
the amplifier clips, or that a nearly undamped resonance placed on a harmonic of a test
frequency can fit a table for the wrong reason. Each test is simulated once at the estimate
and the unit is linearised at rest (valve B open, the one-sided tests' state):

- a node below the vapour pressure, and the stack voltage beyond the stack's range
  (``stack.min_voltage`` to ``stack.max_voltage``) or the current beyond the amplifier's
  ``stack.max_current`` (the simulation's own warnings, per test): a drive whose level is
  free (a charge, which pzh takes from a current or shifts to start at 0) by its
  peak-to-peak voltage against the range's width, a recorded stack voltage by its own
  extremes (:func:`pzh.simulate.stack_voltage_check`);
- a mode up to the 9th harmonic of the fastest test with a damping ratio under 0.02 (a
  triangular charge's k-th harmonic is 1/k^2 of its fundamental: the 7th and 9th still
  move the trace where a resonance multiplies them by 25 or more):
  lightly damped enough to ring for tens of cycles where the tests excite it (the line
  modes far above, lightly damped by the lumped laminar resistance, are not flagged);
- a mode with a damping ratio under 0.05 (a resonant gain over 10) within 3 % (or twice
  its damping ratio, its half-power band twice over) of a harmonic ``k`` of a test's
  drive, where the linearised response lifts that harmonic to 5 % of the fundamental or
  more (the drive's own k-th harmonic, for a triangle 1/k^2 at odd k and none at even k,
  times ``|G(k f)/G(f)|``: under a damping ratio of 0.01 the 7th of a triangle can reach
  the fundamental; 5 % moves a peak-to-peak by up to 2.5 times a table's 2 %): the fit
  may be using the resonance to move that test's metrics. A short lump's kilohertz mode
  that hardly moves the piston is not flagged, however light.
"""

from __future__ import annotations

import warnings

import numpy as np

from pzh.identify.experiments import PreparedExperiment, _drive, _schedule, model_key
from pzh.model import UnitModel
from pzh.simulate import SolverOptions, simulate
from pzh.valves import split_timing

LIGHT_DAMPING = 0.02
COINCIDENT_DAMPING = 0.05
COINCIDENCE = 0.03
HARMONICS = 9
AMPLIFIED = 0.05


def plausibility(exps: list[PreparedExperiment], models: dict[tuple[str, str], UnitModel],
                 values: dict[str, float], solver: SolverOptions | None = None) -> list[str]:
    """What is unphysical or suspect about ``values`` on the tests ``exps`` (one line each)."""
    from pzh.linear import linearize

    model_values, timing = split_timing(values)
    out: list[str] = []
    drives = []
    for pe in exps:
        model = models[model_key(pe)]
        p = {k: v for k, v in model_values.items() if k in model.p_names}
        drive = _drive(model, pe)
        if pe.exp.freq:
            drives.append((pe.exp.name, pe.exp.freq, drive))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                r = simulate(model, drive, valves=_schedule(model, pe, timing),
                             params=p, solver=solver, level_known=drive.kind == "voltage")
            except RuntimeError as exc:
                out.append(f"{pe.exp.name}: not simulated at the estimate ({exc})")
                continue
        out += [f"{pe.exp.name}: {w}" for w in r.warnings]
    model = next(iter(models.values()))
    p = {k: v for k, v in model_values.items() if k in model.p_names}
    lm = linearize(model, "B-open", "voltage" if model.control == "voltage" else "charge",
                   None, p)
    band = HARMONICS * (1.0 + COINCIDENCE) * max((f for _, f, _ in drives), default=0.0)
    rows = lm.pole_table()  # one eigendecomposition for both checks
    for row in rows:
        fn, zeta = row["fn_hz"], row["zeta"]
        if fn > band:
            break
        if zeta < LIGHT_DAMPING:
            out.append(f"a lightly damped mode at {fn:.4g} Hz (damping ratio {zeta:.3g}): the "
                       "fitted set rings for tens of cycles; check that the damping is "
                       "physical")
    for row in rows:
        fn, zeta = row["fn_hz"], row["zeta"]
        if zeta >= COINCIDENT_DAMPING or row["imag"] <= 0:
            continue
        for name, f, drive in drives:
            k = max(1, round(fn / f))
            if abs(fn - k * f) >= max(COINCIDENCE, 2.0 * zeta) * k * f:
                continue
            G_f, G_kf = np.abs(np.ravel(lm.freqresp(np.array([f, k * f]))))
            lifted = _drive_share(drive, f, k) * float(G_kf / G_f)
            if lifted >= AMPLIFIED:
                out.append(f"{name}: the mode at {fn:.4g} Hz (damping ratio {zeta:.3g}) lies "
                           f"on harmonic {k} of the {f:g} Hz drive, which the response lifts "
                           f"to {lifted:.0%} of the fundamental: the fit may be using the "
                           "resonance to move that test's metrics")
    return out


def _drive_share(drive, freq: float, k: int) -> float:
    """The drive's k-th harmonic over its fundamental, over its whole cycles resampled
    uniformly (a drive is piecewise linear between its samples, which need not be uniform);
    a drive shorter than one period is taken as an ideal triangle (1/k^2 at odd k, 0 at
    even k)."""
    from pzh.metrics import harmonics

    t = np.asarray(drive.t, dtype=float)
    cycles = int(np.floor((t[-1] - t[0]) * freq + 1e-9))
    if cycles < 1:
        return 1.0 / k**2 if k % 2 else 0.0
    n = max(256, 16 * k)
    grid = t[0] + np.arange(cycles * n) / (n * freq)
    h = harmonics(grid, np.interp(grid, t, np.asarray(drive.w, dtype=float)), freq,
                  orders=(1, k))
    return h.get(k, 0.0) / h[1] if h.get(1) else 0.0
