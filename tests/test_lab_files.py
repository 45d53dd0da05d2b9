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
