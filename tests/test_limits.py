"""The stack's voltage range (thesis fig. 2.13: input voltage -20 to 150 V; sec. 2.2: the
amplifier's 1.55 A) and how a drive is judged against it: a drive whose level is free (a
charge, which pzh takes from a current) by its peak-to-peak voltage against the range's
width, one whose level is known (a stack voltage, a charge declared with its level) by its
own extremes."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from pzh.drives import Drive, triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import RigError, Stack, load_rig
from pzh.simulate import simulate, stack_voltage_check

ROOT = Path(__file__).resolve().parents[1]
RIGS = ("nasser2000-double-ended", "nasser2000-single-ended")


def _stack_warnings(result) -> list[str]:
    return [w for w in result.warnings if "stack voltage" in w]


def _run(model, drive, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(model, drive, valves="one-sided-B", **kw)


@pytest.mark.parametrize("name", RIGS)
def test_the_built_in_rigs_give_the_thesis_s_limits(name):
    """Fig. 2.13: 39 uF, "-20 to 150 V"; sec. 2.2: 1.55 A. The thesis's 6.5 mC (sec. 5.4.1)
    on 39 uF is 167 V: more than 150 V, less than the 170 V of the stack's range."""
    stack = load_rig(name).stack
    assert (stack.min_voltage, stack.max_voltage) == (-20.0, 150.0)
    assert stack.max_current == 1.55 and stack.capacitance == pytest.approx(39e-6)
    q_over_c = 6.5e-3 / stack.capacitance
    assert stack.max_voltage < q_over_c < stack.max_voltage - stack.min_voltage


def test_a_rig_with_only_max_voltage_has_a_unipolar_range():
    """A stack table without min_voltage (older rig files) drives from 0 V to max_voltage;
    min_voltage must lie below max_voltage."""
    stack = Stack(stiffness="37 N/um", free_stroke="110 um", rated_voltage="150 V",
                  capacitance="39 uF", max_voltage="120 V")
    assert (stack.min_voltage, stack.max_voltage) == (0.0, 120.0)
    assert load_rig(overrides={"stack.min_voltage": "-30 V"}).stack.min_voltage == -30.0
    with pytest.raises(RigError, match="min_voltage"):
        load_rig(overrides={"stack.min_voltage": "150 V"})


def test_the_check_gives_the_bias_a_free_level_needs():
    stack = load_rig().stack
    v = np.array([-0.3, 167.6, -0.3])
    warning, how = stack_voltage_check(stack, v, level_known=False)
    assert warning is None
    assert "spans 167.9 V peak to peak, within the 170 V of -20..150 V" in how
    assert "needs a bias of -17.6 V to stay within -20..150 V (any from -19.7" in how
    # already inside: no bias
    assert stack_voltage_check(stack, v - 18.0, level_known=False)[1].endswith(
        "stays within -20..150 V")
    # known level: the same trace passes 150 V
    warning, _ = stack_voltage_check(stack, v, level_known=True)
    assert "reaches -0.3 to 167.6 V, beyond the stack's range -20..150 V" in warning
    assert "would fit with a bias of -17.6 V" in warning


def test_a_charge_that_fits_with_a_bias_does_not_warn(model):
    """6 mC at 10 Hz on the default rig: its stack voltage peaks above 150 V (the old
    rule's warning) but spans less than the range's 170 V, so a bias of about -11 V keeps
    it inside; declared with its level (from 0 V) it does not fit."""
    drive = triangular_charge(10.0, 6.0e-3, cycles=2)
    r = _run(model, drive)
    v = r["voltage_V"]
    assert v.max() > 150.0 and np.ptp(v) < 170.0
    assert _stack_warnings(r) == []
    _, how = stack_voltage_check(model.rig.stack, v, level_known=False)
    bias = float(how.split("needs a bias of ")[1].split(" V")[0])
    assert -20.0 < bias < -5.0  # as printed, to 4 digits
    assert v.min() + bias >= -20.01 and v.max() + bias <= 150.01
    known = _run(model, drive, level_known=True)
    [w] = _stack_warnings(known)
    assert "beyond the stack's range -20..150 V" in w and "the drive's level is known" in w


def test_a_span_beyond_the_range_warns_with_the_span_the_range_and_the_bias(model):
    """7.5 mC (192 V on 39 uF alone) fits no bias: the warning names the span, the range
    and the best bias (the one centring it), through simulate's own warnings."""
    drive = triangular_charge(10.0, 7.5e-3, cycles=2)
    with pytest.warns(UserWarning, match="more than the 170 V of the stack's range"):
        r = simulate(model, drive, valves="one-sided-B")
    v = r["voltage_V"]
    [w] = _stack_warnings(r)
    centre = 65.0 - 0.5 * (v.min() + v.max())
    assert f"spans {np.ptp(v):.4g} V peak to peak" in w
    assert "-20..150 V (stack.min_voltage..stack.max_voltage)" in w
    assert f"at the best bias, {centre:+.4g} V, it still passes each end by " \
           f"{0.5 * (np.ptp(v) - 170.0):.3g} V" in w


def test_a_known_level_voltage_outside_the_range_warns(rig):
    """A stack voltage is known with its level: 0 to 160 V passes 150 V (its 160 V span
    would fit 10 V lower); -15 to 145 V is inside."""
    model = build_model(rig, ModelOptions(control="voltage"))
    t = np.linspace(0.0, 0.2, 41)
    tri = 160.0 * (1.0 - np.abs(1.0 - 2.0 * ((t * 10.0) % 1.0)))
    r = _run(model, Drive(t=t, w=tri, kind="voltage", freq=10.0))
    [w] = _stack_warnings(r)
    assert "reaches 0 to 160 V, beyond the stack's range -20..150 V" in w
    assert "its 160 V peak to peak would fit with a bias of -10 V" in w
    assert _stack_warnings(_run(model, Drive(t=t, w=tri - 15.0, kind="voltage",
                                             freq=10.0))) == []


def _values(result: Path) -> dict[str, float]:
    doc = json.loads(result.read_text())
    return {**doc["fixed"], **{k: v["estimate"] for k, v in doc["parameters"].items()
                               if not k.startswith("drive.")}}


def test_the_thesis_tables_6_5_mC_tests_fit_the_range():
    """The thesis's own tests (table 5.2, 6.5 mC p-p, sec. 5.4.1) at the bundled fit's
    estimate, through the fit's plausibility check: about 168 V peak to peak, within the
    170 V of -20..150 V, so no stack-voltage warning."""
    from pzh.identify import load_spec
    from pzh.identify.experiments import _models, _prepared
    from pzh.identify.plausibility import plausibility

    spec = load_spec(ROOT / "identification" / "thesis-tables.toml")
    exps = _prepared(spec)
    assert len(exps) == 5 and all(np.ptp(pe.w) == pytest.approx(6.5e-3) for pe in exps)
    out = plausibility(exps, _models(spec, exps), _values(
        ROOT / "identification" / "results" / "thesis-tables" / "result.json"))
    assert not [w for w in out if "stack voltage" in w], out


def test_the_default_fit_s_bundled_drives_fit_the_range():
    """The default fit's tests (identification/lab.toml), each drive estimated from its
    recorded current as the fit does (drive "current-fit"), through the fit's plausibility
    check at the bundled estimate: no stack-voltage warning."""
    from pzh.identify.experiments import _models, prepare
    from pzh.identify.plausibility import plausibility
    from pzh.identify.spec import ExperimentSpec, FitSpec
    from pzh.io import load_experiment

    lab = ROOT / "measurements" / "lab"
    names = ("osc-B-10Hz", "osc-B-50Hz", "osc-A-50Hz", "offset25-BA-3Hz", "onset50-BA-5Hz")
    exps = [prepare(load_experiment(lab / f"{n}.toml"),
                    ExperimentSpec(path=lab / f"{n}.toml", drive="current-fit",
                                   points_per_cycle=40 if n.startswith("osc") else 60))
            for n in names]
    spec = FitSpec(name="lab", source=ROOT / "identification" / "lab.toml",
                   rig="nasser2000-double-ended", experiments=[], free=[])
    out = plausibility(exps, _models(spec, exps), _values(
        ROOT / "identification" / "results" / "lab" / "result.json"))
    assert not [w for w in out if "stack voltage" in w], out
