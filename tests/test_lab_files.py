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


def test_implausible_against_the_rig_is_a_warning(tmp_path):
    """A current in mA declared as A: a charge 1000 times what the stack holds; a declared
    frequency the header and the current's spectrum contradict."""
    (tmp_path / "f.csv").write_bytes(BASE.with_suffix(".csv").read_bytes())
    f = _description(tmp_path, "f.csv")
    text = f.read_text()
    f.write_text(text.replace('column = "current_mA", unit = "mA"',
                              'column = "current_mA", unit = "A"'))
    e = load_experiment(f)
    assert any("times what the stack holds" in w and "unit" in w for w in e.warnings)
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
    assert "--freq: 'nan': give a frequency > 0 in Hz" in capsys.readouterr().err


def test_folders_where_files_belong_and_unwritable_outputs_are_one_line(tmp_path, capsys):
    """--rig FOLDER, inspect FOLDER, --out into a file's place: refused before any work,
    one line each, exit code 2."""
    (tmp_path / "afile").write_text("x")
    cases = [
        (["rig", "show", "--rig", str(tmp_path)], "is a folder; give a rig TOML file"),
        (["inspect", str(tmp_path)], "is a folder; give the experiment description"),
        (["simulate", "--cycles", "1", "--out", str(tmp_path / "afile" / "x.csv")],
         "cannot write in"),
        (["simulate", "--cycles", "1", "--plot", str(tmp_path)], "--plot " + str(tmp_path)),
    ]
    for args, want in cases:
        rc, err = _main_line(args, capsys)
        assert rc == 2 and want in err and err.count("\n") == 1, (args, err)


def test_an_integrator_failure_is_one_line(monkeypatch, tmp_path, capsys):
    import pzh.simulate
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
