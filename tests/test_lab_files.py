"""Lab files as they come: encodings, delimiters and decimal commas, ragged lines, time stamps
printed with few digits, gaps, and conditioning that would not fit in memory. Each case is
one bundled recording written again the way another tool writes it; the exact refusal, or
the same signals as the original, is asserted."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pzh.io import ExperimentError, load_experiment

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "measurements" / "caseII" / "osc-B-30Hz"
COLUMNS = "time_s,current_mA,valve_A_V,valve_B_V,x_um"


def _description(tmp_path: Path, csv_name: str, extra: str = "") -> Path:
    text = BASE.with_suffix(".toml").read_text().replace('csv = "osc-B-30Hz.csv"',
                                                          f'csv = "{csv_name}"')
    f = tmp_path / (Path(csv_name).stem + ".toml")
    f.write_text(text + extra)
    return f


def _rows() -> pd.DataFrame:
    return pd.read_csv(BASE.with_suffix(".csv"), comment="#")


@pytest.fixture(scope="module")
def original():
    return load_experiment(BASE.with_suffix(".toml"))


def _same(e, original):
    assert e.t.size == original.t.size
    np.testing.assert_allclose(e.xc_um, original.xc_um, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.charge, original.charge, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("encoding", ["utf-8-sig", "utf-16", "latin-1"])
def test_encodings_are_found_and_said(tmp_path, original, encoding):
    """A byte-order mark (UTF-8 or UTF-16) and a latin-1 header (x_µm, as Windows exports
    write it) read as the UTF-8 original does, and the report names the encoding."""
    df = _rows()
    name = "x_µm" if encoding == "latin-1" else "x_um"
    df = df.rename(columns={"x_um": name})
    (tmp_path / "f.csv").write_bytes(df.to_csv(index=False).encode(encoding))
    extra = ""
    f = _description(tmp_path, "f.csv", extra)
    if encoding == "latin-1":
        f.write_text(f.read_text().replace('column = "x_um"', 'column = "x_µm"'),
                     encoding="utf-8")
    e = load_experiment(f)
    _same(e, original)
    want = {"utf-8-sig": "utf-8-sig", "utf-16": "utf-16", "latin-1": "latin-1"}[encoding]
    assert f"encoding {want}" in e.report[0]


@pytest.mark.parametrize(("sep", "decimal", "word"), [(";", ",", "semicolon"),
                                                      ("\t", ".", "tab")])
def test_european_and_tab_separated_exports(tmp_path, original, sep, decimal, word):
    """A spreadsheet's semicolons with decimal commas, and tab-separated text, are found
    from the header and the numbers; the report says which."""
    _rows().to_csv(tmp_path / "f.csv", index=False, sep=sep, decimal=decimal)
    e = load_experiment(_description(tmp_path, "f.csv"))
    _same(e, original)
    assert f"delimiter {word}" in e.report[0] and f"decimal '{decimal}'" in e.report[0]


def test_stated_format_wins_and_a_wrong_one_is_named(tmp_path):
    """[csv] states what the file is; stated wrongly, the refusal shows the file's single
    column and the delimiter it was read with."""
    _rows().to_csv(tmp_path / "f.csv", index=False, sep=";", decimal=",")
    with pytest.raises(ExperimentError) as err:
        load_experiment(_description(tmp_path, "f.csv", '\n[csv]\ndelimiter = ","\n'))
    msg = str(err.value)
    assert "not found" in msg and "delimiter comma (stated)" in msg and "time_s;" in msg


def test_a_row_with_an_extra_field_is_refused_by_its_line(tmp_path):
    lines = BASE.with_suffix(".csv").read_text().splitlines()
    k = 6 + 40  # the 40th data row (6 metadata lines, the header)
    lines[k] += ",5"
    (tmp_path / "f.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ExperimentError) as err:
        load_experiment(_description(tmp_path, "f.csv"))
    assert f"f.csv, line {k + 1}: 6 fields where the header has 5" in str(err.value)


def test_a_short_row_is_refused_by_its_line(tmp_path):
    lines = BASE.with_suffix(".csv").read_text().splitlines()
    k = 6 + 100
    lines[k] = lines[k].rsplit(",", 1)[0]
    (tmp_path / "f.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ExperimentError) as err:
        load_experiment(_description(tmp_path, "f.csv"))
    assert f"f.csv, line {k + 1}: 4 fields where the header has 5" in str(err.value)


def test_uniform_time_printed_with_ten_digits_is_uniform(tmp_path, original):
    """A 10 kHz clock started at 120 s and printed %.10g steps between 9.99e-05 and
    1.001e-04 s: uniform within the print's resolution (1e-7 s), accepted."""
    df = _rows()
    df["time_s"] = 120.0 + df["time_s"]
    (tmp_path / "f.csv").write_text(df.to_csv(index=False, float_format="%.10g"))
    e = load_experiment(_description(tmp_path, "f.csv"))
    assert e.t.size == original.t.size
    assert abs(e.rate - original.rate) < 1e-3 * original.rate


def test_a_gap_is_not_resampled_over_in_silence(tmp_path):
    """Following the non-uniform error's advice (resample) on a record with a 10 ms hole:
    refused with the gap's size and place; with gaps = "interpolate" every gap is reported."""
    df = _rows()
    df = df[(df.time_s < 0.1) | (df.time_s > 0.11)]
    hole = df.time_s[df.time_s > 0.11].iloc[0] - df.time_s[df.time_s < 0.1].iloc[-1]
    gap = f"{hole * 1e3:.4g} ms"
    df.to_csv(tmp_path / "f.csv", index=False)
    f = _description(tmp_path, "f.csv", "")
    f.write_text(f.read_text().replace('[conditioning]\n', '[conditioning]\nresample = "10 kHz"\n'))
    with pytest.raises(ExperimentError) as err:
        load_experiment(f)
    msg = str(err.value)
    assert "1 gap(s) in time" in msg and gap in msg and 'gaps = "interpolate"' in msg
    f.write_text(f.read_text().replace('resample = "10 kHz"\n',
                                       'resample = "10 kHz"\ngaps = "interpolate"\n'))
    e = load_experiment(f)
    assert any(line.startswith(f"gap of {gap}") and "at 0.0999" in line for line in e.report)


def test_a_resample_beyond_the_memory_budget_is_refused_with_its_size(tmp_path):
    f = _description(tmp_path, "osc-B-30Hz.csv")
    (tmp_path / "osc-B-30Hz.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f.write_text(f.read_text().replace('[conditioning]\n', '[conditioning]\nresample = "1 GHz"\n'))
    with pytest.raises(ExperimentError) as err:
        load_experiment(f)
    msg = str(err.value)
    duration = _rows().time_s.iloc[-1]
    need = float(msg.split(" needs ")[1].split(" GB")[0])
    assert need >= duration * 1e9 * 8 * 5 / 1e9  # at least five float64 columns at 1 GHz
    assert "budget is 2 GB" in msg and "1.002e+04 Hz" in msg


# ----------------------------------------------------------- LabVIEW and MATLAB files


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """One short recording written as CSV, TDMS and MAT by pzh synth (one seed)."""
    from pzh.synth import SynthSettings, synthesize

    out = tmp_path_factory.mktemp("formats")
    s = SynthSettings(rate=5e3, seed=3)
    for fmt in ("csv", "tdms", "mat"):
        synthesize(out / fmt, "rec", pattern="offset25", freq=5.0, cycles=2, settings=s,
                   file_format=fmt)
    return out


@pytest.mark.parametrize("fmt", ["tdms", "mat"])
def test_tdms_and_mat_recordings_read_as_the_csv_does(synthetic, fmt):
    """The same recording as LabVIEW TDMS (time from the channels' wf_increment) and as a
    MATLAB v5 file: the signals the CSV gives, to the CSV's eight printed digits."""
    csv = load_experiment(synthetic / "csv" / "rec.toml")
    e = load_experiment(synthetic / fmt / "rec.toml")
    assert e.csv.suffix == f".{fmt}" and e.t.size == csv.t.size
    np.testing.assert_allclose(e.t, csv.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.xc_um, csv.xc_um, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(e.charge, csv.charge, rtol=1e-6, atol=1e-9)
    assert e.valve_windows["B"] and all(
        abs(a - b) < 1e-9 for (a, _), (b, _) in zip(e.valve_windows["B"],
                                                    csv.valve_windows["B"], strict=True))
    assert e.metadata["pattern"] == "offset25"
    word = {"tdms": "LabVIEW TDMS", "mat": "MATLAB MAT"}[fmt]
    assert word in e.report[0]


def test_a_mat_v73_file_is_read_through_hdf5(tmp_path, synthetic):
    """MATLAB's -v7.3 files are HDF5 with a 512-byte header: read by h5py, same signals."""
    import h5py
    import scipy.io

    doc = scipy.io.loadmat(synthetic / "mat" / "rec.mat")
    f = tmp_path / "rec.mat"
    with h5py.File(f, "w", userblock_size=512) as h:
        for k, v in doc.items():
            if not k.startswith("__") and np.asarray(v).dtype.kind == "f":
                h[k] = np.asarray(v).T  # MATLAB stores column-major
    with f.open("r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, written by a test".ljust(116, b" "))
    (tmp_path / "rec.toml").write_text((synthetic / "mat" / "rec.toml").read_text())
    e = load_experiment(tmp_path / "rec.toml")
    ref = load_experiment(synthetic / "mat" / "rec.toml")
    np.testing.assert_array_equal(e.xc_um, ref.xc_um)


def test_a_tdms_channel_that_is_not_there_is_named_with_the_ones_that_are(tmp_path, synthetic):
    text = (synthetic / "tdms" / "rec.toml").read_text().replace('column = "x_um"',
                                                                 'column = "x_mm"')
    (tmp_path / "rec.toml").write_text(text)
    (tmp_path / "rec.tdms").write_bytes((synthetic / "tdms" / "rec.tdms").read_bytes())
    with pytest.raises(ExperimentError) as err:
        load_experiment(tmp_path / "rec.toml")
    msg = str(err.value)
    assert "no channel 'x_mm'" in msg and "DAQ/x_um" in msg and "fix [columns]" in msg


# ------------------------------------------------------------ what a file names


def test_a_rig_file_is_the_one_beside_the_experiment(tmp_path, monkeypatch):
    """rig = "my-rig.toml" is the file next to the experiment description, wherever pzh runs
    from; another my-rig.toml in the current folder is not used."""
    from pzh.rig import load_rig

    base = Path(__file__).resolve().parents[1] / "pzh" / "rigs" / "nasser2000-double-ended.toml"
    data = tmp_path / "data"
    data.mkdir()
    (data / "my-rig.toml").write_text(base.read_text())
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "my-rig.toml").write_text(base.read_text().replace(
        'viscosity = "0.38 Pa*s"', 'viscosity = "0.02 Pa*s"'))
    (data / "osc-B-30Hz.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f = _description(data, "osc-B-30Hz.csv")
    f.write_text(f.read_text().replace('rig = "nasser2000-double-ended"',
                                       'rig = "my-rig.toml"'))
    monkeypatch.chdir(elsewhere)
    e = load_experiment(f)
    assert Path(e.rig) == (data / "my-rig.toml").resolve()
    assert load_rig(e.rig).fluid.viscosity != load_rig("my-rig.toml").fluid.viscosity
    f.write_text(f.read_text().replace('rig = "my-rig.toml"', 'rig = "nasser2000-double"'))
    with pytest.raises(ExperimentError, match="experiment.rig: unknown rig 'nasser2000-double'"):
        load_experiment(f)


def test_one_rig_named_two_ways_is_one_rig_and_two_rigs_under_one_name_are_two(tmp_path):
    """The fit's rig and an experiment's are compared by their content, not the string."""
    from pzh.identify import SpecError, load_spec

    base = Path(__file__).resolve().parents[1] / "pzh" / "rigs" / "nasser2000-double-ended.toml"
    (tmp_path / "rigs").mkdir()
    (tmp_path / "rigs" / "r.toml").write_text(base.read_text())
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "osc-B-30Hz.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f = _description(tmp_path / "data", "osc-B-30Hz.csv")
    f.write_text(f.read_text().replace('rig = "nasser2000-double-ended"',
                                       'rig = "../rigs/r.toml"'))
    spec = tmp_path / "fit.toml"
    spec.write_text('[fit]\nrig = "rigs/r.toml"\n[[experiments]]\nfile = "data/osc-B-30Hz.toml"\n'
                    '[parameters]\n"air.pipe_B" = { guess = 0.01, min = 1e-6, max = 0.2 }\n')
    assert Path(load_spec(spec).rig) == (tmp_path / "rigs" / "r.toml").resolve()
    spec.write_text(spec.read_text().replace('rig = "rigs/r.toml"',
                                             'rig = "nasser2000-double-ended"'))
    load_spec(spec)  # the built-in rig, as a file elsewhere: the same content
    (tmp_path / "rigs" / "r.toml").write_text(base.read_text().replace(
        'viscosity = "0.38 Pa*s"', 'viscosity = "0.02 Pa*s"'))
    with pytest.raises(SpecError, match="one fit is one rig"):
        load_spec(spec)


def test_a_pumping_test_without_commands_runs_its_declared_pattern(tmp_path):
    """No valve-command columns: the windows come from experiment.pattern at the declared
    frequency (offset25-BA opens B over 0.2-0.45 of each period); an unknown pattern and
    a one-sided pattern on a pumping test are refused."""
    src = ROOT / "measurements" / "caseII" / "offset25-BA-3Hz"
    (tmp_path / "p.csv").write_bytes(src.with_suffix(".csv").read_bytes())
    text = src.with_suffix(".toml").read_text().replace('csv = "offset25-BA-3Hz.csv"',
                                                        'csv = "p.csv"')
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("valve_"))
    f = tmp_path / "p.toml"
    f.write_text(text)
    e = load_experiment(f)
    T = 1 / 3.0
    assert [(round(a / T, 6), round(b / T, 6)) for a, b in e.valve_windows["B"][:2]] == \
        [(0.2, 0.45), (1.2, 1.45)]
    assert e.fixed_openings is None
    assert any("valve commands not recorded: offset25" in line for line in e.report)
    for pattern, match in (("offset99", "unknown pattern"), ("one-sided-B", "holds a valve")):
        f.write_text(text.replace('pattern = "offset25-BA"', f'pattern = "{pattern}"'))
        with pytest.raises(ExperimentError, match=match):
            load_experiment(f)


@pytest.mark.parametrize(("table", "entry", "where"), [
    ("columns", 'time = { column = "time_s", unit = "s", scale = 2 }',
     "columns.time.scale: unknown key; allowed here: column, unit, group"),
    ("conditioning", 'lowpas = "500 Hz"', "conditioning.lowpas: unknown key"),
])
def test_unknown_keys_in_an_experiment_file_are_refused(tmp_path, table, entry, where):
    (tmp_path / "f.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f = _description(tmp_path, "f.csv")
    text = f.read_text()
    if table == "columns":
        text = text.replace('time = { column = "time_s", unit = "s" }', entry)
    else:
        text = text.replace("[conditioning]\n", f"[conditioning]\n{entry}\n")
    f.write_text(text)
    with pytest.raises(ExperimentError) as err:
        load_experiment(f)
    assert where in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(("table", "entry", "where"), [
    ("solver", "max_nfv = 10", "solver.max_nfv: unknown key; allowed here: max_nfev"),
    ("fit", 'nmae = "x"', "fit.nmae: unknown key; allowed here: name, rig"),
])
def test_unknown_keys_in_a_fit_spec_are_refused(tmp_path, table, entry, where):
    from pzh.identify import SpecError, load_spec

    text = (ROOT / "identification" / "caseII.toml").read_text()
    text = text.replace("../measurements", str(ROOT / "measurements"))
    text = text.replace(f"[{table}]\n", f"[{table}]\n{entry}\n") if f"[{table}]\n" in text \
        else text + f"\n[{table}]\n{entry}\n"
    f = tmp_path / "spec.toml"
    f.write_text(text)
    with pytest.raises(SpecError) as err:
        load_spec(f)
    assert where in str(err.value)


def test_a_rig_that_leaves_a_cylinder_port_unconnected_is_refused():
    """Path B ending at a new junction instead of cylinder.B: the piston would not move."""
    from pzh.rig import RigError

    base = ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml"
    text = base.read_text().replace('to = "cylinder.B"', 'to = "junction2"')
    with pytest.raises(RigError) as err:
        load_rig_text(text)
    assert "no path reaches 'cylinder.B'" in str(err.value)


def load_rig_text(text: str):
    import tempfile

    from pzh.rig import load_rig

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "r.toml"
        f.write_text(text)
        return load_rig(f)


def test_a_junction_with_one_connection_is_refused():
    """Path A ending at a misspelt junction: the name joins nothing."""
    from pzh.rig import RigError

    base = ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml"
    text = base.read_text().replace('from = "cylinder.A"\nto = "junction"',
                                    'from = "cylinder.A"\nto = "junction_a"')
    assert "junction_a" in text
    with pytest.raises(RigError) as err:
        load_rig_text(text)
    assert "paths.A: junction 'junction_a' has one connection" in str(err.value)


def test_implausible_against_the_rig_is_refused_or_warned(tmp_path):
    """A current in mA declared as A (a charge 1000 times what the stack holds) is refused,
    naming the unit that fits; a declared frequency the header and the current's spectrum
    contradict is a warning."""

    (tmp_path / "f.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f = _description(tmp_path, "f.csv")
    text = f.read_text()
    f.write_text(text.replace('column = "current_mA", unit = "mA"',
                              'column = "current_mA", unit = "A"'))
    with pytest.raises(ExperimentError, match=r'set columns\.current\.unit = "mA"'):
        load_experiment(f)
    f.write_text(text.replace('frequency = "30 Hz"', 'frequency = "20 Hz"'))
    e = load_experiment(f)
    assert any("header says frequency_Hz: 30" in w for w in e.warnings)
    assert any("spectrum peaks at 30" in w for w in e.warnings)
    assert not load_experiment(BASE.with_suffix(".toml")).warnings


# ------------------------------------------------------------- the command line


def _main_line(args, capsys):
    from pzh.cli import main

    rc = main(args)
    err = capsys.readouterr().err
    return rc, err


def test_a_non_finite_frequency_is_refused_at_the_flag(capsys):
    from pzh.cli import main

    with pytest.raises(SystemExit) as ex:
        main(["simulate", "--freq", "nan"])
    assert ex.value.code == 2
    assert "--freq: 'nan': give a drive frequency from 0.001 to 100000 Hz" in \
        capsys.readouterr().err


def test_folders_where_files_belong_and_unwritable_outputs_are_one_line(tmp_path, capsys):
    """--rig FOLDER, inspect FOLDER, --out into a file's place: refused before any work,
    one line each, exit code 2."""
    (tmp_path / "afile").write_text("x")
    cases = [
        (["rig", "show", "--rig", str(tmp_path)], "is a folder; give a rig TOML file"),
        (["inspect", str(tmp_path)], "is a folder; give the experiment description"),
        (["simulate", "--cycles", "1", "--out", str(tmp_path / "afile" / "x.csv")],
         "afile is a file, not a folder"),
        (["simulate", "--cycles", "1", "--plot", str(tmp_path)], "--plot " + str(tmp_path)),
    ]
    for args, want in cases:
        rc, err = _main_line(args, capsys)
        assert rc == 2 and want in err and err.count("\n") == 1, (args, err)


def test_an_integrator_failure_is_one_line(monkeypatch, tmp_path, capsys):
    import pzh.simulate
    import pzh.twostage  # noqa: F401 - imported before the patch: it binds simulate at import
    from pzh.simulate import SimulationError

    def fail(*args, **kwargs):
        raise SimulationError("IDAS failed at t = 0.1 s (convergence test failed "
                              "repeatedly); try a smaller max_step")

    monkeypatch.setattr(pzh.simulate, "simulate", fail)
    rc, err = _main_line(["simulate", "--cycles", "1", "--out", str(tmp_path / "s.csv"),
                          "--plot", str(tmp_path / "s.png")], capsys)
    assert rc == 2 and err.startswith("pzh: error: IDAS failed") and err.count("\n") == 1


def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    """Ctrl-C while a figure is written: the old file stays whole, no temporary remains."""
    from pzh.files import write_atomic

    f = tmp_path / "plot.png"
    f.write_bytes(b"old figure")

    def half_then_interrupt(p):
        p.write_bytes(b"half a fig")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(f, half_then_interrupt)
    assert f.read_bytes() == b"old figure"
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]


def test_the_bundled_recording_in_every_format_holds_one_signal():
    """measurements/formats: one seed written as CSV, TDMS and MAT reads as one recording."""
    folder = ROOT / "measurements" / "formats"
    ref = load_experiment(folder / "csv" / "osc-B-50Hz.toml")
    for fmt in ("tdms", "mat"):
        e = load_experiment(folder / fmt / "osc-B-50Hz.toml")
        assert e.csv.suffix == f".{fmt}" and not e.warnings
        np.testing.assert_allclose(e.xc_um, ref.xc_um, rtol=1e-7, atol=1e-6)
        np.testing.assert_allclose(e.charge, ref.charge, rtol=1e-6, atol=1e-9)


# -------------------------------------------- files cut short, foreign, contradictory

FORMATS = ROOT / "measurements" / "formats"


def _inspect_one_line(toml: Path, capsys) -> str:
    """``pzh inspect`` on a bad file: exit code 2 and one line naming the file."""
    from pzh.cli import main

    rc = main(["inspect", str(toml)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("pzh: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def _recording(tmp_path: Path, fmt: str, data: bytes, name: str = "rec.csv",
               key: str | None = None) -> Path:
    """The bundled osc-B-50Hz description of ``fmt`` pointing at ``data`` saved as
    ``name`` (under experiment.csv or experiment.file, as ``key`` says)."""
    text = (FORMATS / fmt / "osc-B-50Hz.toml").read_text()
    key = key or ("csv" if fmt == "csv" else "file")
    text = text.replace(f'csv = "osc-B-50Hz.{fmt}"', f'{key} = "{name}"')
    text = text.replace(f'file = "osc-B-50Hz.{fmt}"', f'{key} = "{name}"')
    (tmp_path / name).write_bytes(data)
    f = tmp_path / "rec.toml"
    f.write_text(text)
    return f


TDMS_BYTES = (FORMATS / "tdms" / "osc-B-50Hz.tdms").read_bytes()
MAT_BYTES = (FORMATS / "mat" / "osc-B-50Hz.mat").read_bytes()
CSV_BYTES = (FORMATS / "csv" / "osc-B-50Hz.csv").read_bytes()


@pytest.mark.parametrize("n", [3, 20, 28, 500, 5000, 20000, len(TDMS_BYTES) - 1])
def test_a_tdms_file_cut_short_is_refused_as_truncated(tmp_path, capsys, n):
    """Cut anywhere (in the lead-in, the metadata or the data), a TDMS file is truncated,
    with the bytes it has and those its segment declares; never "map channels of one
    acquisition" or "the file has []"."""
    err = _inspect_one_line(_recording(tmp_path, "tdms", TDMS_BYTES[:n], "rec.tdms"), capsys)
    assert str(tmp_path / "rec.tdms") in err and "TDMS file truncated" in err
    assert "copy the recording again" in err and "[columns]" not in err
    if n >= 28:
        assert f"it has {n} of the {len(TDMS_BYTES)} bytes" in err


@pytest.mark.parametrize("n", [10, 100, 130, 1000, 20000, len(MAT_BYTES) - 1])
def test_a_mat_file_cut_short_is_refused_as_truncated(tmp_path, capsys, n):
    err = _inspect_one_line(_recording(tmp_path, "mat", MAT_BYTES[:n], "rec.mat"), capsys)
    assert str(tmp_path / "rec.mat") in err and "MAT file truncated" in err
    assert "copy the recording again" in err


def test_a_mat_file_of_its_header_only_holds_no_variables(tmp_path, capsys):
    err = _inspect_one_line(_recording(tmp_path, "mat", MAT_BYTES[:128], "rec.mat"), capsys)
    assert "holds no variables (128 bytes)" in err


def _mat73(path: Path) -> bytes:
    import h5py
    import scipy.io

    doc = scipy.io.loadmat(FORMATS / "mat" / "osc-B-50Hz.mat")
    with h5py.File(path, "w", userblock_size=512) as h:
        for k, v in doc.items():
            if not k.startswith("__") and np.asarray(v).dtype.kind == "f":
                h[k] = np.asarray(v).T
    with path.open("r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, written by a test".ljust(116, b" "))
    return path.read_bytes()


@pytest.mark.parametrize("n", [100, 2000, 30000])
def test_a_mat_v73_file_cut_short_is_refused_as_truncated(tmp_path, capsys, n):
    whole = _mat73(tmp_path / "whole.mat")
    err = _inspect_one_line(_recording(tmp_path, "mat", whole[:n], "rec.mat"), capsys)
    assert "MAT v7.3 file truncated" in err and "copy the recording again" in err
    if n > 1000:
        assert f"it has {n} of the {len(whole)} bytes" in err


@pytest.mark.parametrize("n", [500, 20000, CSV_BYTES.rstrip().rindex(b",")])
def test_a_csv_cut_inside_a_line_is_refused_as_truncated(tmp_path, capsys, n):
    """Cut before a line's last field (a cut inside the last number leaves a number: that
    cannot be seen)."""
    data = CSV_BYTES[:n]
    line = data.count(b"\n") + 1
    err = _inspect_one_line(_recording(tmp_path, "csv", data), capsys)
    assert f"rec.csv, line {line}: the file ends inside this line" in err
    assert "truncated" in err and "copy it again" in err


def test_a_csv_cut_inside_its_metadata_has_no_header(tmp_path, capsys):
    err = _inspect_one_line(_recording(tmp_path, "csv", CSV_BYTES[:90]), capsys)
    assert "no header line" in err and "truncated?" in err


def _xlsx() -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("[Content_Types].xml", "<Types/>")
        z.writestr("xl/workbook.xml", "<workbook/>")
        z.writestr("xl/worksheets/sheet1.xml", "<worksheet/>")
    return buf.getvalue()


def _hdf5(tmp_path: Path) -> bytes:
    import h5py

    with h5py.File(tmp_path / "plain.h5", "w") as h:
        h["x_um"] = np.arange(100.0)
    return (tmp_path / "plain.h5").read_bytes()


@pytest.mark.parametrize(("fmt", "name", "content", "want"), [
    ("csv", "rec.xlsx", "xlsx", "an Excel workbook (.xlsx), not a CSV; export the sheet as CSV"),
    ("csv", "rec.csv", "xlsx", "an Excel workbook (.xlsx), not a CSV; export the sheet as CSV"),
    ("csv", "rec.xls", "xls", "an Excel 97-2003 workbook (.xls, an OLE2 file), not a CSV; "
                              "export the sheet as CSV"),
    ("csv", "rec.h5", "hdf5", "an HDF5 file, not a CSV; it is not a MAT file either"),
    ("mat", "rec.mat", "hdf5", "an HDF5 file that is not a MAT file"),
    ("csv", "rec.csv", "tdms", "a LabVIEW TDMS file, not a CSV; rename it to rec.tdms"),
    ("csv", "rec.csv", "mat", "a MATLAB MAT file, not a CSV; rename it to rec.mat"),
    ("tdms", "rec.tdms", "mat", "a MATLAB MAT file, not a TDMS file; rename it to rec.mat"),
    ("tdms", "rec.tdms", "csv", "a text file, not a TDMS file; name it in experiment.csv"),
    ("mat", "rec.mat", "csv", "a text file that is not a MAT file"),
    ("csv", "rec.csv", "binary", "a binary file (NUL or control bytes in its first 4096 "
                                 "bytes), not a CSV"),
    ("csv", "rec.csv", "gzip", "a gzip-compressed file, not a CSV; decompress it"),
    ("csv", "rec.csv", "empty", "the file is empty"),
    ("tdms", "rec.tdms", "empty", "an empty file (0 bytes), not a TDMS file"),
    ("mat", "rec.mat", "empty", "an empty file (0 bytes), not a MAT file"),
])
def test_a_file_of_another_format_is_named_for_what_it_is(tmp_path, capsys, fmt, name,
                                                         content, want):
    """What the first bytes say the file is, and what to do: never "columns not found"
    with binary garbage as the header, nor an IndexError."""
    import gzip

    data = {"xlsx": _xlsx, "xls": lambda: b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1" + bytes(2048),
            "hdf5": lambda: _hdf5(tmp_path), "tdms": lambda: TDMS_BYTES,
            "mat": lambda: MAT_BYTES, "csv": lambda: CSV_BYTES,
            "binary": lambda: bytes(range(256)) * 20, "gzip": lambda: gzip.compress(CSV_BYTES),
            "empty": lambda: b""}[content]()
    key = "csv" if fmt == "csv" else "file"
    err = _inspect_one_line(_recording(tmp_path, fmt, data, name, key), capsys)
    assert f"{tmp_path / name}: " in err and want in err


def test_a_header_longer_than_the_first_sample_is_read(tmp_path):
    """A header of 8000 channels (about 170 kB, past the 64 kB first read): the format is
    found from the whole header line and the mapped columns read as the original's."""
    df = pd.read_csv(FORMATS / "csv" / "osc-B-50Hz.csv", comment="#")
    extra = pd.DataFrame(0.0, index=df.index, columns=[f"spare_channel_{i:05d}"
                                                       for i in range(8000)])
    wide = pd.concat([df, extra], axis=1).iloc[:400]
    f = _recording(tmp_path, "csv", wide.to_csv(index=False).encode())
    assert len((tmp_path / "rec.csv").read_bytes().split(b"\n")[0]) > 1 << 17
    e = load_experiment(f)
    assert e.t.size == 400 and "delimiter comma" in e.report[0]


def test_a_header_without_a_line_end_is_refused_with_the_limit(tmp_path, capsys, monkeypatch):
    import pzh.csvfile

    monkeypatch.setattr(pzh.csvfile, "MAX_SAMPLE", 1 << 18)
    err = _inspect_one_line(_recording(tmp_path, "csv", b"time_s," * 60000), capsys)
    assert "rec.csv: no header line within the first 0.25 MiB (line 1 has no line end " \
        "there)" in err


@pytest.mark.parametrize("encoding", ["utf-16-le", "utf-16-be"])
def test_utf16_without_a_byte_order_mark_is_found(tmp_path, original, encoding):
    (tmp_path / "f.csv").write_bytes(_rows().to_csv(index=False).encode(encoding))
    e = load_experiment(_description(tmp_path, "f.csv"))
    _same(e, original)
    assert f"encoding {encoding}" in e.report[0]


def test_a_byte_order_mark_under_a_stated_utf8_is_dropped(tmp_path, original):
    (tmp_path / "f.csv").write_bytes(_rows().to_csv(index=False).encode("utf-8-sig"))
    e = load_experiment(_description(tmp_path, "f.csv", '\n[csv]\nencoding = "utf-8"\n'))
    _same(e, original)


@pytest.mark.parametrize(("data", "stated", "column", "want"), [
    ("utf-16", "latin-1", "x_um",
     "csv.encoding = 'latin-1' but the file is UTF-16; drop csv.encoding"),
    ("utf-16", "utf-8", "x_um", "csv.encoding = 'utf-8' but the file is UTF-16"),
    ("utf-8", "utf-16", "x_um", "csv.encoding = 'utf-16' but the file is not UTF-16"),
    ("utf-8", "latin-1", "x_µm",
     "the header reads as UTF-8 ('x_µm'): set csv.encoding = \"utf-8\" or drop it"),
    ("latin-1", "utf-8", "x_µm", "f.csv, line 1: byte 40 is not utf-8 (invalid start byte); "
                                 "set csv.encoding"),
])
def test_a_stated_encoding_the_file_contradicts_is_one_line(tmp_path, capsys, data, stated,
                                                            column, want):
    df = _rows().rename(columns={"x_um": column})
    (tmp_path / "f.csv").write_bytes(df.to_csv(index=False).encode(data))
    f = _description(tmp_path, "f.csv", f'\n[csv]\nencoding = "{stated}"\n')
    f.write_text(f.read_text().replace('column = "x_um"', f'column = "{column}"'),
                 encoding="utf-8")
    err = _inspect_one_line(f, capsys)
    assert str(tmp_path / "f.csv") in err and want in err


# units the file states, and valve commands the declared levels cannot decide



def _tdms_with_units(tmp_path: Path, units: dict[str, str], declared: str | None,
                     x_scale: float = 1.0) -> Path:
    """The bundled TDMS recording written again with ``units`` as its channels'
    unit_string (its displacement multiplied by ``x_scale``), and its description with
    ``declared`` as the displacement's unit."""
    from nptdms import TdmsFile

    from pzh.recordings import write_tdms

    src = TdmsFile.read(FORMATS / "tdms" / "osc-B-50Hz.tdms")
    group = src.groups()[0]
    cols = {c.name: c[:] * (x_scale if c.name == "x_um" else 1.0) for c in group.channels()}
    have = {c.name: c.properties["unit_string"] for c in group.channels()}
    rate = 1.0 / group.channels()[0].properties["wf_increment"]
    write_tdms(tmp_path / "rec.tdms", cols, {**have, **units}, rate,
               {k: str(v) for k, v in src.properties.items()}, group=group.name)
    text = (FORMATS / "tdms" / "osc-B-50Hz.toml").read_text().replace(
        'file = "osc-B-50Hz.tdms"', 'file = "rec.tdms"')
    unit = "" if declared is None else f', unit = "{declared}"'
    text = text.replace('displacement = { column = "x_um", unit = "um" }',
                        f'displacement = {{ column = "x_um"{unit} }}')
    (tmp_path / "rec.toml").write_text(text)
    return tmp_path / "rec.toml"


def test_the_units_a_file_states_are_found_and_checked(tmp_path):
    from pzh.recordings import RecordingError, resolve_unit, stated_units

    f = _tdms_with_units(tmp_path, {"x_um": "mm", "current_mA": "Amps"}, "um")
    stated = stated_units(tmp_path / "rec.tdms", "tdms",
                          {"displacement": ("x_um", None), "current": ("current_mA", "DAQ")})
    assert stated == {"displacement": "mm", "current": "Amps"}
    key = "columns.displacement.unit"
    assert resolve_unit(f, "x_um", None, "mm", "length", key) == "mm"
    assert resolve_unit(f, "x_um", "µm", "um", "length", key) == "µm"
    assert resolve_unit(f, "i", None, "Amps", "current", "columns.current.unit") == "A"
    assert resolve_unit(f, "x_um", "um", "Custom scale", "length", key) == "um"
    for declared, unit, want in (("um", "mm", "a factor 1000); set columns.displacement.unit "
                                  "= \"mm\" (the file's), or drop it"),
                                 ("um", "Volts", "'Volts', not a length"),
                                 (None, "Custom scale", "which pzh does not know")):
        with pytest.raises(RecordingError) as err:
            resolve_unit(f, "x_um", declared, unit, "length", key)
        assert want in str(err.value) and "\n" not in str(err.value)
    assert stated_units(tmp_path / "no.tdms", "tdms", {"d": ("x_um", None)}) == {}
    from pzh.recordings import unit_in_name
    assert [unit_in_name(n) for n in ("x [mm]", "I (mA)", "x_um")] == ["mm", "mA", None]


def test_a_tdms_unit_that_contradicts_the_declared_one_is_refused(tmp_path, capsys):
    """unit_string "mm" on a channel declared "um": one of them is 1000 times off."""
    err = _inspect_one_line(_tdms_with_units(tmp_path, {"x_um": "mm"}, "um"), capsys)
    assert "column 'x_um': the file states its unit as 'mm' but columns.displacement.unit" \
        in err and "set columns.displacement.unit = \"mm\"" in err


def test_a_tdms_unit_is_used_where_none_is_declared(tmp_path):
    ref = load_experiment(FORMATS / "tdms" / "osc-B-50Hz.toml")
    # the numbers written in nm: read as the file's unit says, not as the column's name
    e = load_experiment(_tdms_with_units(tmp_path / "", {"x_um": "nm"}, None, x_scale=1e3))
    np.testing.assert_allclose(e.xc_um, ref.xc_um, rtol=1e-12)
    e = load_experiment(_tdms_with_units(tmp_path, {}, None))  # the file's "um"
    np.testing.assert_allclose(e.xc_um, ref.xc_um, rtol=1e-12)


def test_a_csv_column_named_with_its_unit_is_checked_against_the_declared(tmp_path, capsys):
    (tmp_path / "f.csv").write_text(_rows().rename(columns={"x_um": "x [mm]"})
                                    .to_csv(index=False))
    f = _description(tmp_path, "f.csv")
    f.write_text(f.read_text().replace('column = "x_um"', 'column = "x [mm]"'))
    err = _inspect_one_line(f, capsys)
    assert "column 'x [mm]': the file states its unit as 'mm'" in err


def test_valve_command_levels_the_thresholds_cannot_decide_are_refused():
    from pzh.conditioning import ConditioningError, check_command_levels

    square = np.r_[np.zeros(500), np.ones(500)]
    assert check_command_levels(6 * square - 1.5 * (1 - square), 6.0, -1.5, "c") == (-1.5, 6.0)
    assert check_command_levels(5 * square, 6.0, -1.5, "c") == (0.0, 5.0)  # TTL: decided
    assert check_command_levels(np.zeros(10), 6.0, -1.5, "c") == (0.0, 0.0)  # held closed
    cases = [(square, "switches between 0 V and 1 V", "never opens",
              'open_level = "1 V" and closed_level = "0 V"'),
             (np.ones(1000), "stays at 1 V", "closed throughout", 'open_level = "1 V"'),
             (2 + 4 * square, "switches between 2 V and 6 V", "never closes once open",
              'closed_level = "2 V"')]
    for c, seen, then, fix in cases:
        with pytest.raises(ConditioningError) as err:
            check_command_levels(c, 6.0, -1.5, "f.csv, column 'valve_B_V'")
        msg = str(err.value)
        assert msg.startswith("f.csv, column 'valve_B_V': ") and seen in msg and then in msg
        assert "closed_level = -1.5 V and open_level = 6 V" in msg and fix in msg
    with pytest.raises(ConditioningError, match="is not above closed_level"):
        check_command_levels(square, 0.0, 1.0, "c")


def _logic_commands(tmp_path: Path, extra: str = "") -> Path:
    df = _rows()
    for v in ("valve_A_V", "valve_B_V"):
        df[v] = (df[v] > 2.25).astype(float)  # 0/1 where the original is -1.5/6 V
    df.to_csv(tmp_path / "f.csv", index=False, float_format="%.8g")
    f = _description(tmp_path, "f.csv")
    f.write_text(f.read_text().replace("[conditioning]\n", f"[conditioning]\n{extra}"))
    return f


def test_logic_valve_commands_against_the_default_levels_are_refused(tmp_path, capsys):
    """0/1 commands with the default 6 V / -1.5 V: valve B of this one-sided test would
    never open (and the simulated displacement stay at zero); refused by the column."""
    err = _inspect_one_line(_logic_commands(tmp_path), capsys)
    assert "f.csv, column 'valve_B_V': the valve command stays at 1 V" in err
    assert "closed_level = -1.5 V and open_level = 6 V" in err
    assert 'open_level = "1 V", closed_level = "0 V"' in err


def test_logic_valve_commands_with_their_levels_declared_read_as_the_original(tmp_path,
                                                                             original):
    e = load_experiment(_logic_commands(tmp_path, 'open_level = "1 V"\nclosed_level = "0 V"\n'))
    assert e.valve_windows == original.valve_windows


@pytest.mark.parametrize("fmt", ["csv", "tdms", "mat"])
def test_the_bundled_recordings_inspect_cleanly(capsys, fmt):
    from pzh.cli import main

    assert main(["inspect", str(FORMATS / fmt / "osc-B-50Hz.toml")]) == 0
    assert "error" not in capsys.readouterr().err
