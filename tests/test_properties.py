"""Generated inputs, as a user or another tool might write them: every one ends in a valid
result or in one line that names the file (and the key or line), never a traceback.

With the CSV property of tests/test_io.py these are 1 060 generated cases in CI: mutated
bytes of a real recording (300), mutated experiment descriptions (250), TDMS files with
generated channels (150), rig overrides (150), fit specs (60).
"""

import copy
import string
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from pzh.io import ExperimentError, load_experiment

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "measurements" / "caseII" / "osc-B-30Hz"
CSV_BYTES = BASE.with_suffix(".csv").read_bytes()
DESCRIPTION = tomllib.loads(BASE.with_suffix(".toml").read_text())
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])


def _one_line(exc: Exception, *names: str) -> None:
    msg = str(exc)
    assert "\n" not in msg, msg
    assert any(n in msg for n in names), msg


def _valid(e) -> None:
    assert np.all(np.isfinite(e.t)) and np.all(np.diff(e.t) > 0)
    assert np.all(np.isfinite(e.displacement))
    assert e.charge is None or np.all(np.isfinite(e.charge))


def _toml(d: dict, indent: str = "") -> str:
    """A small TOML writer for the generated descriptions (tables of scalars and inline
    tables)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {val(x)}' for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    out = []
    for table, body in d.items():
        if isinstance(body, dict):
            out.append(f"[{table}]")
            out += [f'"{k}" = {val(v)}' for k, v in body.items()]
        else:
            out.insert(0, f'"{table}" = {val(body)}')
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------ recordings

mutation = st.tuples(st.sampled_from(["delete", "insert", "replace", "cut", "bom", "latin"]),
                     st.integers(0, len(CSV_BYTES) - 1), st.binary(min_size=1, max_size=4))


@settings(max_examples=300, **SETTINGS)
@given(mutations=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_recording_bytes(tmp_path, mutations):
    data = bytearray(CSV_BYTES)
    for kind, at, chunk in mutations:
        at = min(at, len(data) - 1) if data else 0
        if kind == "delete":
            del data[at:at + len(chunk)]
        elif kind == "insert":
            data[at:at] = chunk
        elif kind == "replace":
            data[at:at + len(chunk)] = chunk
        elif kind == "cut":
            del data[at:]
        elif kind == "bom":
            data[0:0] = b"\xef\xbb\xbf"
        else:
            data = bytearray(bytes(data).replace(b"x_um", b"x_\xb5m"))
    (tmp_path / "osc-B-30Hz.csv").write_bytes(bytes(data))
    (tmp_path / "osc-B-30Hz.toml").write_text(BASE.with_suffix(".toml").read_text())
    try:
        e = load_experiment(tmp_path / "osc-B-30Hz.toml")
    except ExperimentError as exc:
        _one_line(exc, "osc-B-30Hz.csv", "osc-B-30Hz.toml")
        return
    _valid(e)


scalar = st.one_of(st.text(alphabet=string.ascii_letters + string.digits + " .-%", max_size=10),
                   st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**6),
                   st.booleans(), st.sampled_from(["3 Hz", "mA", "um", "2 kHz", "1 GHz",
                                                   "interpolate", "-1 s", "0 V"]))
key = st.one_of(st.sampled_from(["name", "csv", "file", "rig", "kind", "pattern", "frequency",
                                 "column", "unit", "group", "lowpass", "resample", "gaps",
                                 "vibrometer_half_range", "debounce", "encoding", "delimiter",
                                 "decimal", "charge", "tolerance", "phase", "scale"]),
                st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=8))
edit = st.tuples(st.sampled_from(["experiment", "columns", "conditioning", "csv", "drive",
                                  "colour"]),
                 st.sampled_from(["set", "drop", "nest"]), key, scalar, st.integers(0, 99))


@settings(max_examples=250, **SETTINGS)
@given(edits=st.lists(edit, min_size=1, max_size=4))
def test_mutated_experiment_descriptions(tmp_path, edits):
    d = copy.deepcopy(DESCRIPTION)
    for table, how, k, v, pick in edits:  # pick: the existing key to drop or nest into
        body = d.setdefault(table, {})
        if how == "drop" and body:
            body.pop(sorted(body)[pick % len(body)], None)
        elif how == "nest" and table == "columns" and body:
            role = sorted(body)[pick % len(body)]
            if isinstance(body[role], dict):
                body[role][k] = v
        else:
            body[k] = v
    (tmp_path / "osc-B-30Hz.csv").write_bytes(CSV_BYTES)
    f = tmp_path / "osc-B-30Hz.toml"
    f.write_text(_toml(d))
    try:
        e = load_experiment(f)
    except ExperimentError as exc:
        _one_line(exc, "osc-B-30Hz")
        return
    _valid(e)


@settings(max_examples=150, **SETTINGS)
@given(names=st.lists(st.sampled_from(["x_um", "current_mA", "valve_A_V", "valve_B_V", "t",
                                       "x_mm"]), min_size=1, max_size=5, unique=True),
       n=st.integers(0, 400), increment=st.one_of(st.none(), st.floats(-1e-3, 1e-3)),
       group=st.sampled_from(["DAQ", "Untitled"]), ragged=st.booleans())
def test_generated_tdms_files(tmp_path, names, n, increment, group, ragged):
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    rng = np.random.default_rng(n)
    objs = [RootObject(), GroupObject(group)]
    for i, name in enumerate(names):
        props = {} if increment is None else {"wf_increment": increment}
        size = n + (i if ragged else 0)
        objs.append(ChannelObject(group, name, rng.normal(size=size), properties=props))
    with TdmsWriter(tmp_path / "r.tdms") as w:
        w.write_segment(objs)
    text = BASE.with_suffix(".toml").read_text().replace('csv = "osc-B-30Hz.csv"',
                                                          'file = "r.tdms"')
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("time ="))
    f = tmp_path / "r.toml"
    f.write_text(text)
    try:
        e = load_experiment(f)
    except ExperimentError as exc:
        _one_line(exc, "r.tdms", "r.toml")
        return
    _valid(e)


# ------------------------------------------------------------------------- rigs


@settings(max_examples=150, **SETTINGS)
@given(overrides=st.dictionaries(
    st.sampled_from(["fluid.viscosity", "fluid.air_fraction", "fluid.bulk_modulus",
                     "stack.capacitance", "stack.rated_voltage", "mechanics.rod_mass",
                     "valves.transition_time", "cylinder.kind", "fluid.viscocity"]),
    st.one_of(st.sampled_from(["0.03 Pa*s", "-1", "0", "nan", "1e-12", "2 mm", "double-ended",
                               "1 uF", "0.5", "1e30"]), st.floats(allow_nan=True)),
    min_size=1, max_size=3))
@example(overrides={"stack.capacitance": "1 uF"})  # a blocked capacitance below zero
@example(overrides={"fluid.viscosity": "0.03 Pa*s", "cylinder.kind": "double-ended"})
@pytest.mark.filterwarnings(r"ignore:--set fluid\.air_fraction=.* is the air of every segment")
def test_generated_rig_overrides(overrides):
    """An override is refused with the rig's name and the field at fault, or applied as
    written: a quantity in its SI value, a fraction as the number, a name as the name."""
    from pzh.rig import RigError, load_rig

    given_ = {k: str(v) for k, v in overrides.items()}
    try:
        rig = load_rig("nasser2000-double-ended", given_)
    except RigError as exc:
        assert "nasser2000-double-ended" in str(exc) or "--set" in str(exc)
        assert any(k.split(".")[1] in str(exc) for k in given_), str(exc)
        return
    si = {"0.03 Pa*s": 0.03, "1 uF": 1e-6, "double-ended": "double-ended"}
    for k, v in given_.items():
        table, name = k.split(".")
        got = getattr(getattr(rig, table), name)
        expected = si.get(v, v)
        if isinstance(got, str):
            assert got == expected, (k, v, got)
        else:
            assert got == pytest.approx(float(expected), rel=1e-12), (k, v, got)


# -------------------------------------------------------------------- fit specs

FIT = {"fit": {"name": "g"}, "parameters": {"air.pipe_B": {"guess": 0.01, "min": 1e-6,
                                                           "max": 0.2}}}


@settings(max_examples=60, **SETTINGS)
@given(edits=st.lists(st.tuples(st.sampled_from(["fit", "solver", "parameters", "fixed",
                                                 "priors", "nonsense"]), key, scalar),
                      min_size=1, max_size=3))
def test_generated_fit_specs(tmp_path, edits):
    from pzh.identify import SpecError, load_spec

    (tmp_path / "osc-B-30Hz.csv").write_bytes(CSV_BYTES)
    (tmp_path / "osc-B-30Hz.toml").write_text(BASE.with_suffix(".toml").read_text())
    d = copy.deepcopy(FIT)
    for table, k, v in edits:
        d.setdefault(table, {})[k] = v
    text = _toml(d) + '\n[[experiments]]\nfile = "osc-B-30Hz.toml"\n'
    f = tmp_path / "spec.toml"
    f.write_text(text)
    try:
        spec = load_spec(f)
    except SpecError as exc:
        _one_line(exc, "spec.toml")
        return
    # accepted: the one free parameter as written (a generated key has no dot, so it cannot
    # name air.pipe_B; the drive's nuisance parameters come with the experiment)
    assert [(p.name, p.guess, p.lower, p.upper) for p in spec.free
            if not p.name.startswith("drive.")] == [("air.pipe_B", 0.01, 1e-6, 0.2)]
    assert len(spec.experiments) == 1
