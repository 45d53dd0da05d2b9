"""Where inputs enter: one check for every parameter value, results that keep their rig,
TOML read one way, and the CLI's handling of errors that are not the user's."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from pzh.cli import main
from pzh.parameters import ParameterError, check_parameter
from pzh.rig import RigError, load_rig

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "identification" / "results" / "thesis-tables" / "result.json"


@pytest.mark.parametrize("name, value", [
    ("air.pipe_A", 1.5), ("air.pipe_A", -1e-6), ("fluid.viscosity", 0.0),
    ("fluid.viscosity", float("nan")), ("fluid.density", float("inf")),
    ("fluid.viscosity", "30 ms"), ("valves.transition_time", -0.01), ("load.stiffness", -1.0),
    ("valves.leakage", 1.0), ("loss.pipe_B", 0.0), ("mechanics.rod_mass", 0.0)])
def test_a_value_the_rig_file_refuses_is_refused_as_a_parameter(name, value):
    """The same value written into a rig file (through ``--set``-style overrides of the
    built-in rig) is refused by the rig's schema, and as a parameter by the one check, with
    the source named."""
    rig_key = {"air.pipe_A": "fluid.air_fraction", "loss.pipe_B": None}.get(name, name)
    if rig_key is not None and isinstance(value, float) and value == value:
        with pytest.raises(RigError):
            load_rig("nasser2000-double-ended",
                     {rig_key: value if rig_key.startswith(("fluid.air", "valves.leakage"))
                      else f"{value} {_SI[name]}"})
    with pytest.raises(ParameterError, match=r"^--param: " + name.replace(".", r"\.")):
        check_parameter(name, value, "--param")


_SI = {"fluid.viscosity": "Pa*s", "fluid.density": "kg/m^3", "valves.transition_time": "s",
       "load.stiffness": "N/m", "mechanics.rod_mass": "kg", "air.pipe_A": "",
       "valves.leakage": ""}


def test_accepted_values_are_in_si_and_units_convert():
    assert check_parameter("fluid.viscosity", "30 mPa*s", "x") == pytest.approx(0.03)
    assert check_parameter("valves.transition_time", "55 ms", "x") == pytest.approx(0.055)
    assert check_parameter("air.pipe_A", 0.0, "x") == 0.0  # no air is a volume fraction
    assert check_parameter("load.force", -3.0, "x") == -3.0  # a force may pull


@pytest.mark.parametrize("text, hz", [
    ("180 rpm", 3.0), ("3 rpm", 0.05), ("90 rev/min", 1.5), ("2 revolution/s", 2.0),
    ("4 cycle/s", 4.0), ("0.5 turn/s", 0.5), ("1 rps", 1.0), (f"{6 * math.pi!r} rad/s", 3.0),
    ("360 deg/s", 1.0), ("3 Hz", 3.0), ("1 kHz", 1000.0), ("2 1/s", 2.0), ("60 1/min", 1.0)])
def test_a_frequency_in_turns_a_minute_counts_turns(text, hz):
    """A frequency written as the rate of an angle is turns a second: 180 rpm is 3 Hz and
    2 pi rad/s is 1 Hz (pint alone reads 1 rpm as 2 pi / 60 Hz); Hz, 1/s and kHz as they are."""
    from pzh.units import parse_quantity

    assert parse_quantity(text, "frequency", "experiment.frequency") == pytest.approx(hz,
                                                                                      rel=1e-12)


def test_a_recording_declared_in_rpm_loads_at_its_frequency(tmp_path):
    """experiment.frequency, conditioning.lowpass and drive.bandwidth in rpm: the pumping
    test at 3 Hz declared "180 rpm" loads at 3 Hz, low-passed at 500 Hz, its amplifier's
    time constant 1 / (2 pi 1 kHz)."""
    from pzh.io import load_experiment

    src = ROOT / "measurements" / "caseII"
    shutil.copy(src / "offset25-BA-3Hz.csv", tmp_path)
    text = (src / "offset25-BA-3Hz.toml").read_text()
    (tmp_path / "p.toml").write_text(
        text.replace('frequency = "3 Hz"', 'frequency = "180 rpm"')
        + 'lowpass = "30000 rpm"\n[drive]\nbandwidth = "60000 rev/min"\n')
    e = load_experiment(tmp_path / "p.toml")
    assert e.freq == pytest.approx(3.0)
    assert any("low-passed at 500 Hz" in line for line in e.report), e.report
    assert e.commanded.time_constant == pytest.approx(1.0 / (2.0 * math.pi * 1e3))


def test_params_keeps_the_rig_of_its_fit(tmp_path, capsys):
    """The thesis-tables fit ran on its own rig (frequency-dependent friction): simulating
    with its result uses that rig unless --rig is given, and a different --rig warns. The
    same simulation on the default rig differs in peak-to-peak."""
    argv = ["simulate", "--params", str(THESIS), "--pattern", "one-sided-B", "--freq", "90",
            "--cycles", "3", "--out", str(tmp_path / "a.csv")]
    assert main(argv) == 0
    own = capsys.readouterr()
    doc = json.loads(THESIS.read_text())
    assert doc["rig_identity"]["name"] in own.out
    with pytest.warns(UserWarning, match="is not the rig the fit"):
        assert main(argv[:-1] + [str(tmp_path / "b.csv"), "--rig",
                                 "nasser2000-double-ended"]) == 0
    other = capsys.readouterr()
    pp = [float(out.split("peak-to-peak ")[1].split()[0]) for out in (own.out, other.out)]
    assert abs(pp[0] - pp[1]) > 1.0, pp  # um: the rigs differ (56.8 against 52.5 measured)


def test_a_result_whose_rig_changed_or_went_missing_is_refused(tmp_path, capsys):
    folder = tmp_path / "fit"
    folder.mkdir()
    doc = json.loads(THESIS.read_text())
    rig = tmp_path / "rig.toml"
    shutil.copy((THESIS.parent / doc["rig"]).resolve(), rig)
    doc["rig"] = "../rig.toml"
    (folder / "result.json").write_text(json.dumps(doc))
    argv = ["simulate", "--params", str(folder / "result.json"), "--cycles", "1", "--out",
            str(tmp_path / "o.csv")]
    rig.write_text(rig.read_text() + '\n[valves]\ntransition_time = "0.04 s"\n')
    assert main(argv) == 2
    assert "has changed since the fit" in capsys.readouterr().err
    rig.unlink()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "cannot be read" in err and "--rig" in err


def test_toml_files_with_a_byte_order_mark_are_read(tmp_path, capsys):
    """A rig, an experiment description and a sweep spec saved by an editor that writes the
    UTF-8 byte-order mark are read as without it."""
    src = ROOT / "measurements" / "formats" / "csv"
    for f in src.iterdir():
        shutil.copy(f, tmp_path / f.name)
    exp = tmp_path / "osc-B-50Hz.toml"
    exp.write_bytes(b"\xef\xbb\xbf" + exp.read_bytes())
    rig = tmp_path / "rig.toml"
    rig.write_bytes(b"\xef\xbb\xbf" + b'base = "nasser2000-double-ended"\nname = "bom"\n')
    assert main(["rig", "show", str(rig)]) == 0
    from pzh.io import load_experiment
    from pzh.sweep import load_sweep

    assert load_experiment(exp).freq == 50.0
    sweep = tmp_path / "s.toml"
    sweep.write_bytes(b"\xef\xbb\xbf" + b'method = "grid"\n[parameters]\n"air.pipe_A" = [0.01]\n')
    assert load_sweep(sweep).parameters == {"air.pipe_A": [0.01]}


@pytest.mark.parametrize("stated, says", [
    ('charge = "65 mC"', r'drive\.charge = \'65 mC\' states 65 mC peak to peak, but column '
                         r'\'current_mA\' \(read in \'mA\'\) integrates to 6\.[0-9]+ mC a period.*'
                         r'set drive\.charge = "6\.[0-9]+ mC"'),
    ('level = "1.95 A"', r'drive\.level = \'1\.95 A\' states a square current of 1950 mA '
                         r'amplitude, 32\.5 mC.*set drive\.level = "[0-9.]+ mA"'),
    ('charge = "7.5 mC"', r"p\.toml: the stated drive, 7\.5 mC.*disagree")])
def test_a_stated_drive_that_contradicts_the_current_is_refused(tmp_path, stated, says):
    """A [drive] charge or level far from what the shunt current carries (ten or five times;
    a current in A declared as mA reads the same way) is refused by the experiment file,
    naming its key and the setting the current shows; one closer (15 %) but beyond the
    stated tolerance by the fit: refused with both values, not averaged."""
    from pzh.identify import SpecError, load_spec
    from pzh.synth import SynthSettings, synthesize

    p = synthesize(tmp_path, "p", pattern="one-sided-B", freq=30.0, cycles=3,
                   settings=SynthSettings(rate=5e3, seed=2, current_noise=0.1,
                                          commanded_tolerance=0.02))
    text = p["toml"].read_text()
    assert 'charge = "6.5 mC"' in text
    p["toml"].write_text(text.replace('charge = "6.5 mC"', stated))
    spec = tmp_path / "s.toml"
    spec.write_text('[fit]\nrig = "nasser2000-double-ended"\n[[experiments]]\n'
                    'file = "p.toml"\n[parameters]\n'
                    '"air.cylinder" = { guess = 0.01, min = 1e-5, max = 0.2 }\n')
    with pytest.raises(SpecError, match=says):
        load_spec(spec)


def _command(monkeypatch, func) -> None:
    """Make ``pzh.cli.main`` run ``func`` as the command."""
    import argparse

    import pzh.cli as cli

    class Parser:
        def parse_known_args(self, argv):
            return argparse.Namespace(func=func), []

    monkeypatch.setattr(cli, "build_parser", Parser)


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    _command(monkeypatch, interrupted)
    assert main(["anything"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["pzh: interrupted; nothing written"]


def test_a_fault_of_pzh_keeps_its_traceback(monkeypatch):
    """An exception that is not an input error is not turned into "pzh: error:"."""
    def broken(args):
        return {}["no such key"]

    _command(monkeypatch, broken)
    with pytest.raises(KeyError):
        main(["anything"])


def test_an_output_on_a_symlink_is_written_through_it(tmp_path):
    """``--out`` naming a symbolic link writes the file it points to; the link stays."""
    from pzh.files import write_text

    target = tmp_path / "real.csv"
    target.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"


def test_a_failed_idas_run_is_one_line_without_sundials_text(rig, model, capfd):
    """IDAS prints "At t = ..., mxstep steps taken" on the process's stderr before it raises;
    that text goes into pzh's one line (where the run stopped), not onto the terminal."""
    from pzh.drives import triangular_charge
    from pzh.simulate import SimulationError, SolverOptions, simulate
    from pzh.valves import make_schedule

    drive = triangular_charge(50, 6e-3, cycles=1, points_per_cycle=100)
    with pytest.raises(SimulationError) as info:
        simulate(model, drive, valves=make_schedule("one-sided-B", rig, 50, 0.02),
                 solver=SolverOptions(method="idas", max_num_steps=3))
    captured = capfd.readouterr()
    assert "mxstep" not in captured.err and "At t" not in captured.err
    assert "IDA_TOO_MUCH_WORK" in str(info.value) and "at t = " in str(info.value)
