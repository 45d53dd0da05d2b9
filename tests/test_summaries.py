"""Fits to tabulated metrics (peak-to-peak, harmonics) instead of traces."""

from pathlib import Path

import numpy as np
import pytest

from pzh.drives import triangular_charge
from pzh.identify.experiments import experiment_function, prepare_summary
from pzh.identify.spec import FitSpec
from pzh.identify.summaries import SummaryTest, Target, metrics
from pzh.metrics import harmonics
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import SolverOptions, simulate

pytestmark = pytest.mark.filterwarnings("ignore:.*amplifier")
RIG = "nasser2000-double-ended"


def _spec(tmp_path: Path) -> FitSpec:
    return FitSpec(name="t", source=tmp_path / "t.toml", rig=RIG, experiments=[], free=[])


def test_metric_sensitivities_match_central_differences(tmp_path):
    """d(pp, h1, h3/h1)/d(theta) by the chain rule through the fit's trace Jacobian (at a
    fixed valve state: the modal integrator on one step plan), against central differences
    of plain IDAS simulations at tight tolerances (another integrator)."""
    model = build_model(load_rig(RIG))
    test = SummaryTest(name="s", pattern="one-sided-B", freq=30.0, charge=6.5e-3, cycles=2,
                       points_per_cycle=200, targets=(Target("pp", 0, 1), Target("h1", 0, 1),
                                                      Target("h3/h1", 0, 1)))
    pe = prepare_summary(test, _spec(tmp_path))
    names = ["air.pipe_B", "fluid.viscosity"]
    values = {"air.pipe_B": 0.004, "fluid.viscosity": 0.05}
    tight = SolverOptions(method="idas", rtol=1e-8, atol=1e-8)
    f = experiment_function(model, pe, names, values, SolverOptions())
    y, J = f(np.array([values[n] for n in names]))
    m, dm = metrics(test, np.asarray(y).ravel(), np.asarray(J))
    d = triangular_charge(30.0, 6.5e-3, cycles=2, points_per_cycle=200)
    for j, n in enumerate(names):
        h = 1e-3 * values[n]
        ms = []
        for s in (+1, -1):
            r = simulate(model, d, "one-sided-B", params={**values, n: values[n] + s * h},
                         solver=tight)
            ms.append(metrics(test, np.interp(pe.t, r.t, r.xc_um), np.zeros((pe.t.size, 1)))[0])
        fd = (ms[0] - ms[1]) / (2 * h)
        np.testing.assert_allclose(dm[:, j], fd, rtol=2e-3, atol=1e-6 * np.abs(fd).max())


def test_a_fit_to_tabulated_metrics_recovers_the_truth(tmp_path):
    """Peak-to-peak and 3rd-to-1st harmonic ratios at 10, 50 and 90 Hz, tabulated from a
    network twice as fine as the fit's (pzh.metrics on plain simulations, not the fit's
    metric code), with 1 % and 5 % uncertainties: air in pipe B and the viscosity come
    back from a start a factor of 3 off."""
    from pzh.identify import fit, load_spec

    truth = {"air.pipe_B": 0.004, "fluid.viscosity": 0.05}
    fine = build_model(load_rig(RIG), ModelOptions(lump_factor=2))
    entries = []
    for f in (10.0, 50.0, 90.0):
        d = triangular_charge(f, 6.5e-3, cycles=4, points_per_cycle=400)
        r = simulate(fine, d, "one-sided-B", params=truth)
        last = r.t >= r.t[-1] - 1 / f - 1e-12
        x = r.xc_um[last][:-1]
        h = harmonics(r.t[last][:-1], x, f, orders=(1, 3))
        entries.append(f"""
[[summaries]]
name = "osc-B-{f:g}Hz"
pattern = "one-sided-B"
frequency = "{f:g} Hz"
cycles = 4
targets.pp = {{ value = "{np.ptp(x):.6g} um", sd = "1 %" }}
targets."h3/h1" = {{ value = {h[3] / h[1]:.6g}, sd = "5 %" }}
""")
    spec_file = tmp_path / "tables.toml"
    spec_file.write_text('[fit]\nname = "tables"\n' + "".join(entries) + """
[parameters]
"air.pipe_B" = { guess = 0.012, min = 1e-5, max = 0.1 }
"fluid.viscosity" = { guess = 0.15, min = 0.005, max = 1.0 }
""")
    res = fit(load_spec(spec_file), progress=False, jobs=2)
    for n, v in truth.items():
        assert abs(res.estimate[n] / v - 1) < 0.1, (n, res.estimate[n])
        lo, hi = res.interval95[n]
        assert lo < v < hi, (n, lo, hi)
    assert all(abs(tg.z) < 2 for sm in res.summaries for tg in sm.targets)


def test_a_resonance_placed_on_a_harmonic_is_flagged(tmp_path):
    """The recorded thesis-tables set with a thin oil (0.004 Pa s) and no seal friction: its
    slowest mode that shows in the piston (found here from the linearisation) is flagged on
    the 3rd harmonic of a test and on the 13th (which the resonance lifts above 5 % of the
    fundamental), not a fifth off the 3rd nor on the 4th (a triangle has none)."""
    import json

    from pzh.identify.experiments import _models
    from pzh.identify.plausibility import plausibility
    from pzh.linear import linear_model

    doc = json.loads((Path(__file__).resolve().parents[1] / "identification" / "results"
                      / "thesis-tables" / "result.json").read_text())
    values = {**doc["fixed"], **{k: v["estimate"] for k, v in doc["parameters"].items()
                                 if not k.startswith("drive.")}, "fluid.viscosity": 0.004,
              "friction.viscous": 0.0}
    lm = linear_model(load_rig(RIG), "B-open", params=values)

    def lift(r, k):  # the mode's peak over the response at the k-th subharmonic
        G = np.abs(np.ravel(lm.freqresp(np.array([r["fn_hz"], r["fn_hz"] / k]))))
        return G[0] / G[1]

    # a mode that shows in the piston's response: it lifts a triangle's 13th harmonic
    # (1/169) to over 5 % of the fundamental
    mode = next(r for r in lm.pole_table() if r["zeta"] < 0.05 and r["imag"] > 0
                and lift(r, 13) > 0.05 * 169)
    spec = _spec(tmp_path)
    flags = {}
    for f in (mode["fn_hz"] / 3, mode["fn_hz"] / 3.6, mode["fn_hz"] / 13):
        test = SummaryTest(name=f"osc-{f:.0f}", pattern="one-sided-B", freq=f, charge=6.5e-3,
                           cycles=2, points_per_cycle=200, targets=(Target("pp", 1, 1),))
        exps = [prepare_summary(test, spec)]
        flags[f] = plausibility(exps, _models(spec, exps), values)
    on, off, far = flags.values()
    this = f"the mode at {mode['fn_hz']:.4g} Hz"
    assert any(this in w and "lies on harmonic 3 of the" in w for w in on), on
    assert not any(this in w and "lies on harmonic" in w for w in off), off
    # a triangle's 13th harmonic is 1/169 of its fundamental, but not under a resonance
    assert any(this in w and "harmonic 13 of the" in w for w in far), far
    # an even harmonic of a triangle is nil, however sharp the mode on it
    test = SummaryTest(name="even", pattern="one-sided-B", freq=mode["fn_hz"] / 4,
                       charge=6.5e-3, cycles=2, points_per_cycle=200,
                       targets=(Target("pp", 1, 1),))
    exps = [prepare_summary(test, spec)]
    even = plausibility(exps, _models(spec, exps), values)
    assert not any(this in w and "lies on harmonic" in w for w in even), even


def test_a_drive_on_any_grid_gives_its_harmonic_content():
    """The plausibility check's drive harmonics: a triangle given only at its corners and at
    a first sample 1 us in (a non-uniform grid, as a square-wave current estimate is) has
    the Fourier series' 1/9 and 1/25 at 3f and 5f and nothing at 2f; a drive shorter than
    one period is taken as an ideal triangle."""
    from pzh.drives import Drive
    from pzh.identify.plausibility import _drive_share

    f = 7.0
    corners = np.arange(0, 4 * 2 + 1) / (2 * f)
    t = np.sort(np.r_[corners, 1e-6])
    w = np.interp(t, corners, np.where(np.arange(corners.size) % 2, 1e-3, 0.0))
    d = Drive(t=t, w=w, kind="charge")
    assert _drive_share(d, f, 3) == pytest.approx(1 / 9, rel=2e-3)  # sampled: aliasing
    assert _drive_share(d, f, 5) == pytest.approx(1 / 25, rel=5e-3)
    assert _drive_share(d, f, 2) < 1e-9
    short = Drive(t=t[:3], w=w[:3], kind="charge")
    assert _drive_share(short, f, 3) == pytest.approx(1 / 9)
