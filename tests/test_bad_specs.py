"""Generated bad specs, rigs and parameter values: physical ranges, the vapour pressure, sweep
requests and fit specs that no run can use, each refused in one line before anything runs.

The cases are made from small good files by changing one thing, and are held to the shared
contract of :mod:`badinput` (exit code 2, one line ``pzh...: error: ...`` naming the file or
flag and the key, a fix, no traceback). Beside each check a test loads the nearest good
input, so that the check is seen to let it through.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
from badinput import Case, assert_refused

from pzh.drives import MAX_CHARGE_FACTOR, MAX_CYCLES
from pzh.errors import InputError
from pzh.parameters import ParameterError, check_parameter
from pzh.rig import RigError, load_rig
from pzh.schema import MAX_JOBS, MAX_MULTISTART, check_fit_option
from pzh.sweep import MAX_RUNS, SweepError, load_sweep

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "measurements" / "formats" / "csv" / "osc-B-50Hz.toml"  # 0-0.1 s, one-sided B

# ------------------------------------------------------------------- physical ranges

ABSURD = {  # parameter -> SI values past the physical range of its rig type
    "fluid.viscosity": ["1e32", "2e4", "1e5"],
    "fluid.bulk_modulus": ["1e12", "5e11"],
    "fluid.density": ["50", "30000", "1e6"],
    "valves.transition_time": ["2", "3600"],
    "mechanics.rod_mass": ["1e6"], "mechanics.output_piston_mass": ["2e4"],
    "mechanics.rod_stiffness": ["1e15"], "stack.stiffness": ["1e13"],
    "stack.capacitance": ["10"], "load.force": ["1e9", "-1e9"], "load.damping": ["1e12"],
    "friction.coulomb": ["1e9"], "friction.viscous": ["1e10"], "load.stiffness": ["1e13"],
    "loss.pipe_A": ["1e5"], "loss.valves": ["1e7"],
}
WITH_UNITS = {"fluid.viscosity": ['"1e32 Pa*s"', '"20000 Pa*s"'],
              "fluid.bulk_modulus": ['"1000 GPa"'], "fluid.density": ['"50 kg/m^3"'],
              "valves.transition_time": ['"1 h"', '"2 s"'],
              "mechanics.rod_mass": ['"100 t"']}


def _param_cases(tmp: Path) -> list[Case]:
    out = []
    for name, values in ABSURD.items():
        for v in values:
            out.append(Case("--param", ("poles", "--param", f"{name}={v}"), ("--param",)))
        f = tmp / f"params-{name}.toml"
        f.write_text(f'"{name}" = {values[0]}\n')
        out.append(Case("--params", ("poles", "--params", str(f)), (f.name,)))
    return out


def _rig_cases(tmp: Path) -> list[Case]:
    out = []
    head = 'base = "nasser2000-double-ended"\nname = "child"\n'
    for k, (section, key, value) in enumerate((
            ("fluid", "viscosity", '"1e32 Pa*s"'), ("fluid", "viscosity", '"1e5 Pa*s"'),
            ("fluid", "bulk_modulus", '"1e12 Pa"'), ("fluid", "density", '"50 kg/m^3"'),
            ("fluid", "density", '"30 g/cm^3"'), ("fluid", "fill_pressure", '"10 GPa"'),
            ("stack", "stiffness", '"1e9 N/um"'), ("stack", "free_stroke", '"5 cm"'),
            ("stack", "rated_voltage", '"1 MV"'), ("stack", "capacitance", '"1 F"'),
            ("stack", "max_current", '"1 MA"'), ("mechanics", "rod_mass", '"100 t"'),
            ("mechanics", "rod_stiffness", '"1e15 N/m"'), ("valves", "transition_time",
                                                          '"1 h"'),
            ("load", "force", '"-1e9 N"'), ("friction", "smoothing_velocity", '"100 m/s"'),
            # the liquid boils at rest: the vapour pressure at or above the fill pressure
            ("fluid", "vapour_pressure", '"1 MPa"'), ("fluid", "vapour_pressure", '"100 psi"'),
            ("fluid", "fill_pressure", '"500 Pa"'))):
        f = tmp / f"rig{k}.toml"
        f.write_text(head + f"\n[{section}]\n{key} = {value}\n")
        out.append(Case("rig file", ("rig", "show", str(f)), (f"{section}.{key}",)))
    for item in ("fluid.vapour_pressure=1 MPa", "fluid.fill_pressure=0.5 kPa",
                 "fluid.viscosity=1e32 Pa*s", "valves.transition_time=1 h"):
        out.append(Case("--set", ("simulate", "--cycles", "1", "--set", item),
                        (item.split("=")[0].split(".")[1],)))
    return out


# ------------------------------------------------------------------------ sweeps

SWEEP = """method = "{method}"
cycles = {cycles}
{extra}
[operating]
pattern = {pattern}
freq_hz = {freq}

[parameters]
{params}
"""


def sweep_text(params: str = '"air.pipe_A" = [0.01, 0.02]', method: str = "grid",
               extra: str = "", pattern: str = '"offset25-BA"', freq: str = "5.0",
               cycles: str = "1") -> str:
    return SWEEP.format(method=method, extra=extra, params=params, pattern=pattern, freq=freq,
                        cycles=cycles)


def _sweep_cases(tmp: Path) -> list[Case]:
    out = []
    k = 0

    def add(names: tuple[str, ...], **kw) -> None:
        nonlocal k
        f = tmp / f"sweep{k}.toml"
        k += 1
        f.write_text(sweep_text(**kw))
        out.append(Case("sweep spec", ("sweep", str(f), "--jobs", "1", "--quiet", "--out",
                                       str(tmp / f"out{k}")), tuple(f"{f.name}: {n}"
                                                                    for n in names)))

    # empty lists
    add(("operating.pattern",), pattern="[]")
    add(("operating.freq_hz",), freq="[]")
    add(("outputs",), extra="outputs = []")
    add(("parameters.air.pipe_A",), params='"air.pipe_A" = []')
    # cycles: a whole number in [1, MAX_CYCLES]
    for v in ("1000000000", str(int(MAX_CYCLES) + 1), "1.5", "true", '"3"', "0", "-2"):
        add(("cycles",), cycles=v)
    # the drive: the stack's charge; transition times of a valve
    for v in ('"65 C"', '"1 C"', '"70 mC"'):
        add(("amplitude",), extra=f"amplitude = {v}")
    for v in ('["6.5 mC", "100 mC"]', '["1 C"]'):
        add(("parameters.amplitude",), params=f"amplitude = {v}")
    for v in ('["30 ms", "1 h"]', '["2 s"]', '["30 ms", "-5 ms"]'):
        add(("parameters.valves.transition_time",),
            params=f'"valves.transition_time" = {v}')
    add(("operating.freq_hz",), freq="1e6")
    add(("operating.freq_hz",), freq="[3.0, 2e6]")
    # too many runs
    twenty = "[" + ", ".join(f"{0.001 * (i + 1):g}" for i in range(20)) + "]"
    add(("[parameters]",), params="\n".join(f'"air.{g}" = {twenty}'
                                          for g in ("pipe_A", "pipe_B", "pump", "cylinder")))
    hundred = "[" + ", ".join(f"{0.0001 * (i + 1):g}" for i in range(100)) + "]"
    add(("[parameters]",), params=f'"air.pipe_A" = {hundred}\n"air.pipe_B" = {hundred}\n'
                                f'"loss.valves" = {twenty}')
    add(("samples",), method="sobol", extra="samples = 65536",
        params='"air.pipe_A" = [0.001, 0.02]')
    add(("samples",), method="sobol", extra="samples = 8192",
        params='"air.pipe_A" = [0.001, 0.02]\n"air.pipe_B" = [0.001, 0.02]',
        freq="[3.0, 5.0, 7.0, 9.0, 4.0, 6.0]")
    add(("samples",), method="morris", extra="samples = 60000",
        params='"air.pipe_A" = [0.001, 0.02]')
    # a pattern that holds the valves among outputs of pumping
    for pattern, extra in (('"one-sided-B"', ""), ('["offset25-BA", "one-sided-A"]', ""),
                           ('"one-sided-B"', 'outputs = ["max_voltage_V", "speed_mm_s"]'),
                           ('"duty:B=0.2-0.45"', 'outputs = ["return_um"]'),
                           ('"one-sided-A"', 'outputs = ["dx_per_cycle_um"]')):
        add(("operating.pattern",), pattern=pattern, extra=extra)
    # physical ranges of swept values, named by the sweep file and key, never --set
    for name, vals in (("fluid.air_fraction", "[0.01, 2.0]"),
                       ("fluid.air_fraction", "[-0.1]"),
                       ("fluid.viscosity", '["0.03 Pa*s", "1e32 Pa*s"]'),
                       ("fluid.density", "[50.0]"), ("fluid.bulk_modulus", "[1e12]"),
                       ("stack.max_voltage", '["1 MV"]'),
                       ("fluid.vapour_pressure", '["1 MPa"]'),
                       ("mechanics.rod_mass", "[1e6]")):
        add((f"parameters.{name}",), params=f'"{name}" = {vals}')
    return out


# ------------------------------------------------------------------------ fit specs

SPEC = """[fit]
name = "bad"
rig = "nasser2000-double-ended"

[[experiments]]
file = "{exp}"
{entry}
[parameters]
"air.pipe_B" = {{ guess = 0.005, min = 0.0005, max = 0.05 }}
{params}
{tail}
"""


def spec_text(entry: str = "", params: str = "", tail: str = "") -> str:
    return SPEC.format(exp=EXP, entry=entry, params=params, tail=tail)


def _spec_cases(tmp: Path) -> list[Case]:
    out = []
    k = 0

    def add(names: tuple[str, ...], **kw) -> None:
        nonlocal k
        f = tmp / f"spec{k}.toml"
        k += 1
        f.write_text(spec_text(**kw))
        out.append(Case("fit spec", ("fit", str(f), "--out", str(tmp / f"fit{k}")),
                        tuple(f"{f.name}: {n}" for n in names)))

    # a window outside the record (0-0.1 s)
    for w in ('["-0.01 s", "0.05 s"]', '["-1 s", "0.08 s"]', '["-20 ms", "60 ms"]',
              '["0 s", "0.2 s"]', '["0.02 s", "1 s"]'):
        add(("experiments[0].window",), entry=f"window = {w}")
    # a validation test that the fit uses
    for entry, v_window in (("", ""), ("", 'window = ["0.02 s", "0.08 s"]'),
                            ('window = ["0 s", "0.06 s"]', 'window = ["0.04 s", "0.1 s"]')):
        add(("validation[0]",), entry=entry,
            tail=f'[[validation]]\nfile = "{EXP}"\n{v_window}\n')
    # solver options out of their declared ranges
    for key, vals in (("profile", ("50", "5", "-1", "true", "1.5")),
                      ("multistart", (str(MAX_MULTISTART + 1), "-1", "1e6", "true")),
                      ("max_nfev", ("0", "2.5")), ("seed", ("-3",))):
        for v in vals:
            add((f"solver.{key}",), tail=f"[solver]\n{key} = {v}\n")
    # parameter values past their physical range on each road of a spec
    for name, value in (("fluid.viscosity", "1e32"), ("fluid.density", "50.0"),
                        ("valves.transition_time", '"1 h"'), ("loss.pipe_A", "1e5"),
                        ("mechanics.rod_mass", '"100 t"')):
        add(("fixed",), tail=f'[fixed]\n"{name}" = {value}\n')
    for name, entry in (("fluid.viscosity", "{ guess = 0.05, min = 0.01, max = 1e5 }"),
                        ("valves.transition_time", '{ guess = 0.05, min = 0.01, max = "2 s" }'),
                        ("fluid.bulk_modulus", "{ guess = 1.5e9, min = 1e8, max = 1e12 }")):
        add((f"parameters.{name}",), params=f'"{name}" = {entry}')
    add(("priors.fluid.viscosity",),
        params='"fluid.viscosity" = { guess = 0.05, min = 0.01, max = 1.0 }',
        tail='[priors]\n"fluid.viscosity" = { mean = 1e32, sd = 0.01 }\n')
    # tabulated tests: their triangular charge, checked as every request is
    for pattern, freq, extra in (("one-sided-B", "50 Hz", 'charge = "65 C"'),
                                 ("one-sided-B", "50 Hz", "cycles = 100000"),
                                 ("offset25-BA", "20 Hz", ""),  # the rig's 50 ms valves
                                 ("one-sided-A", "2 MHz", "")):
        add(("summaries[0]",), tail=f'[[summaries]]\nname = "t"\npattern = "{pattern}"\n'
            f'frequency = "{freq}"\n{extra}\n'
            'targets = { pp = { value = "44.9 um", sd = "5 %" } }\n')
    # a test's steady: true, false, "auto" or "every-cycle", the four named
    for v in ('"yes"', "1", '"True"', '{ on = true }'):
        add(("experiments[0].steady = ",), entry=f"steady = {v}")
    # a ratio target is a plain number: a unit, a word or a bad percentage is named
    for target in ('{ value = "0.1 um", sd = "30 %" }', '{ value = 0.1, sd = "x %" }',
                   '{ value = "many", sd = 0.01 }', '{ value = 0.1, sd = "0.01 um" }'):
        add(("summaries[0].targets.h3/h1",),
            tail='[[summaries]]\nname = "t"\npattern = "one-sided-B"\n'
            f'frequency = "50 Hz"\ntargets."h3/h1" = {target}\n')
    return out


@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> list[Case]:
    t = tmp_path_factory.mktemp("badspecs")
    made = []
    for name, make in (("params", _param_cases), ("rig", _rig_cases),
                       ("sweep", _sweep_cases), ("spec", _spec_cases)):
        d = t / name
        d.mkdir()
        made += make(d)
    return made


def test_every_bad_spec_is_refused_in_one_line(cases, capsys):
    """At least 80 cases: exit code 2, one line naming the file or flag and the key, a fix,
    no traceback, nothing run."""
    assert len(cases) >= 80, len(cases)
    assert_refused(cases, capsys)


# ------------------------------------------------------- the nearest good input passes


@pytest.mark.parametrize("name, value", [
    ("fluid.viscosity", 1e4), ("fluid.viscosity", "10 kPa*s"), ("fluid.density", 100.0),
    ("fluid.density", 25000.0), ("fluid.density", "13.534 g/cm^3"),
    ("fluid.bulk_modulus", 1e11), ("valves.transition_time", 1.0),
    ("valves.transition_time", "0 s"), ("mechanics.rod_mass", 1e4),
    ("stack.stiffness", 1e12), ("load.force", -1e8), ("load.damping", 1e9),
    ("loss.pipe_A", 1e4), ("stack.capacitance", 0.1)])
def test_the_ends_of_each_range_are_accepted(name, value):
    assert isinstance(check_parameter(name, value, "--param"), float)


@pytest.mark.parametrize("name, value", [
    ("fluid.viscosity", 1.0001e4), ("fluid.density", 99.9), ("fluid.bulk_modulus", 1.01e11),
    ("valves.transition_time", 1.001), ("loss.pipe_A", 1.0001e4)])
def test_just_past_each_range_is_refused_with_the_range(name, value):
    with pytest.raises(ParameterError, match=r"^--param: .*give .* in [\[(]"):
        check_parameter(name, value, "--param")


def test_every_bundled_rig_and_its_values_lie_inside_the_ranges():
    from pzh.rig import builtin_rigs

    for name in builtin_rigs():
        load_rig(name)
    load_rig(ROOT / "identification" / "thesis-rig.toml")


def test_a_vapour_pressure_just_below_the_fill_pressure_loads(tmp_path):
    rig = load_rig(overrides={"fluid.vapour_pressure": "689 kPa"})  # fill: 100 psi = 689.5
    assert rig.fluid.vapour_pressure < rig.fluid.fill_pressure
    with pytest.raises(RigError, match=r"fluid\.vapour_pressure .*fluid\.fill_pressure"):
        load_rig(overrides={"fluid.vapour_pressure": "690 kPa"})


def _sweep(tmp_path: Path, **kw) -> object:
    f = tmp_path / "good.toml"
    f.write_text(sweep_text(**kw))
    return load_sweep(f)


def test_the_largest_allowed_sweep_drive_loads(tmp_path):
    rig = load_rig()
    room = rig.stack.capacitance * (rig.stack.max_voltage - rig.stack.min_voltage)
    amp = 0.999 * MAX_CHARGE_FACTOR * room
    spec = _sweep(tmp_path, extra=f"amplitude = {amp!r}", cycles=str(int(MAX_CYCLES)))
    assert spec.amplitude == pytest.approx(amp) and spec.cycles == MAX_CYCLES
    spec = _sweep(tmp_path, params=f"amplitude = [0.001, {amp!r}]")
    assert max(spec.parameters["amplitude"]) == pytest.approx(amp)
    # a transition time past an operating point's half period loads: that point's row
    # says the valves cannot follow (120 ms at 5 Hz; the rig's 50 ms at 20 Hz)
    spec = _sweep(tmp_path, params='"valves.transition_time" = ["30 ms", "120 ms"]')
    assert max(spec.parameters["valves.transition_time"]) == pytest.approx(0.12)
    assert _sweep(tmp_path, freq="[5.0, 20.0]").operating[-1]["freq_hz"] == 20.0
    # a one-sided pattern may run at any frequency with fixed valves, on their outputs
    spec = _sweep(tmp_path, pattern='"one-sided-B"', freq="[50.0, 200.0]",
                  extra='outputs = ["max_voltage_V", "min_pressure_kPa"]')
    assert [op["pattern"] for op in spec.operating] == ["one-sided-B"] * 2


def test_a_sweep_of_exactly_the_most_runs_loads(tmp_path):
    ten = "[" + ", ".join(f"{0.001 * (i + 1):g}" for i in range(10)) + "]"
    params = "\n".join(f'"air.{g}" = {ten}' for g in ("pipe_A", "pipe_B", "pump", "cylinder",
                                                        "valves"))
    spec = _sweep(tmp_path, params=params)
    assert len(spec.operating) * 10 ** len(spec.parameters) == MAX_RUNS
    with pytest.raises(SweepError, match=f"make {2 * MAX_RUNS} runs, more than {MAX_RUNS}"):
        _sweep(tmp_path, params=params, freq="[5.0, 6.0]")


def test_a_swept_air_fraction_names_the_sweep_file_not_set(tmp_path):
    with pytest.warns(UserWarning) as said:
        _sweep(tmp_path, params='"fluid.air_fraction" = [0.01, 0.02]')
    lines = [str(w.message) for w in said if "air of every segment" in str(w.message)]
    assert len(lines) == 1, lines  # once per swept key, not once per value
    assert lines[0].startswith(f"{tmp_path / 'good.toml'}: parameters.fluid.air_fraction = ")
    assert "--set" not in lines[0] and "--param" not in lines[0]
    with pytest.raises(SweepError) as refused:
        _sweep(tmp_path, params='"fluid.air_fraction" = [0.01, 2.0]')
    assert "parameters.fluid.air_fraction = 2.0" in str(refused.value)
    assert "--set" not in str(refused.value)


def _spec(tmp_path: Path, **kw):
    from pzh.identify.spec import load_spec

    f = tmp_path / "good.toml"
    f.write_text(spec_text(**kw))
    return load_spec(f)


def test_the_nearest_good_fit_specs_load(tmp_path):
    spec = _spec(tmp_path, entry='window = ["0 s", "0.1 s"]')  # the whole record
    assert spec.experiments[0].window == (0.0, 0.1)
    held = _spec(tmp_path, entry='window = ["0 s", "0.05 s"]',
                 tail=f'[[validation]]\nfile = "{EXP}"\nwindow = ["0.05 s", "0.1 s"]\n')
    assert len(held.validation) == 1  # the same record, windows that do not overlap
    n = len(spec.free)
    assert _spec(tmp_path, tail=f"[solver]\nprofile = {n}\nmultistart = "
                                f"{MAX_MULTISTART}\n").profile == n
    with pytest.raises(InputError, match=f"solver.profile = {n + 1}: the fit has {n} free"):
        _spec(tmp_path, tail=f"[solver]\nprofile = {n + 1}\n")


def test_check_fit_option_gives_the_command_line_the_spec_ranges():
    assert check_fit_option("jobs", 0, "--jobs") == 0  # every core
    assert check_fit_option("jobs", MAX_JOBS, "--jobs") == MAX_JOBS
    assert check_fit_option("multistart", MAX_MULTISTART, "--multistart") == MAX_MULTISTART
    assert check_fit_option("profile", 3, "--profile", free=3) == 3
    assert check_fit_option("profile", 7, "--profile") == 7  # the count not yet known
    for key, value, free in (("jobs", -1, None), ("jobs", MAX_JOBS + 1, None),
                             ("multistart", -1, None), ("multistart", MAX_MULTISTART + 1,
                                                        None),
                             ("profile", -1, None), ("profile", 4, 3), ("profile", 1.5, None),
                             ("multistart", True, None), ("max_nfev", 0, None)):
        with pytest.raises(InputError, match=rf"^--{key} = .*give a whole number"):
            check_fit_option(key, value, f"--{key}", free=free)


def test_loading_a_good_sweep_warns_of_nothing(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sweep(tmp_path)


def test_a_fit_spec_guess_and_bounds_may_carry_units(tmp_path):
    """parameters.NAME's guess, min and max (and a prior's mean) are quantities as [fixed]'s
    values are: "30 ms" is 0.03 s, "50 cP" 0.05 Pa s."""
    from pzh.identify import load_spec

    exp = Path(__file__).resolve().parents[1] / "measurements" / "formats" / "csv" / \
        "osc-B-50Hz.toml"
    f = tmp_path / "spec.toml"
    f.write_text(f"""[fit]
[[experiments]]
file = "{exp}"
[parameters]
"valves.transition_time" = {{ guess = "30 ms", min = "2 ms", max = 0.09 }}
"fluid.viscosity" = {{ guess = "50 cP", min = "1 cP", max = "2 Pa*s" }}
[priors]
"fluid.viscosity" = {{ mean = "60 cP", sd = 0.5 }}
""")
    spec = load_spec(f)
    free = {p.name: p for p in spec.free}
    t, v = free["valves.transition_time"], free["fluid.viscosity"]
    assert (t.guess, t.lower, t.upper) == pytest.approx((0.03, 0.002, 0.09))
    assert (v.guess, v.lower, v.upper) == pytest.approx((0.05, 0.001, 2.0))
    assert spec.priors["fluid.viscosity"][0] == pytest.approx(0.06)
