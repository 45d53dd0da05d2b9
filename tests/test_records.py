"""A fit's records are plain typed data: no dict in their types, the layout of result.json
kept through them, and one summary that pzh fit prints and the report opens with."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from pathlib import Path

from pzh.cli import main
from pzh.identify.fit import FitResult
from pzh.identify.records import (
    ExperimentRecord,
    FitSummary,
    ProfileRecord,
    SummaryRecord,
    ValidationRecord,
    to_json,
    validation_from_json,
)
from pzh.predict import OperatingPoint
from pzh.synth import SynthSettings, synthesize

ROOT = Path(__file__).resolve().parents[1]


def _dicts(tp: object, seen: set[object]) -> list[str]:
    """Where a type holds a dict: itself, its arguments, a dataclass's fields (recursively)."""
    origin = typing.get_origin(tp)
    if tp is dict or origin is dict:
        return [str(tp)]
    out = []
    for arg in typing.get_args(tp):
        out += _dicts(arg, seen)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp) and tp not in seen:
        seen.add(tp)
        hints = typing.get_type_hints(tp)
        for f in dataclasses.fields(tp):
            out += [f"{tp.__name__}.{f.name}: {d}" for d in _dicts(hints[f.name], seen)]
    if isinstance(tp, types.UnionType):
        for arg in tp.__args__:
            out += _dicts(arg, seen)
    return out


def test_the_record_fields_of_a_fit_and_an_operating_point_hold_no_dict():
    hints = typing.get_type_hints(FitResult)
    found = []
    for name in ("experiments", "validation", "summaries", "traces", "profile"):
        found += [f"FitResult.{name}: {d}" for d in _dicts(hints[name], set())]
    found += _dicts(OperatingPoint, set())
    assert not found, found
    assert _dicts(dict[str, float], set())  # the walk sees a dict where there is one


def _kept(row: object, written: object, where: str) -> None:
    """Every value of ``row`` is in ``written`` as it was (a null may be left out, and a
    result written before a field existed gains it at its default)."""
    if isinstance(row, dict):
        assert isinstance(written, dict), where
        for k, v in row.items():
            if v is not None:
                assert k in written, f"{where}.{k}"
                _kept(v, written[k], f"{where}.{k}")
    else:
        assert written == row, where


def test_result_json_reads_back_into_records_and_writes_the_same_rows():
    """Every committed fit result: each row read into its record and written again keeps
    every value of the row (the file's layout is the records'), and reading that again gives
    the same record."""
    for path in sorted((ROOT / "identification" / "results").rglob("*result.json")):
        doc = json.loads(path.read_text())
        for reader, rows in ((ExperimentRecord.from_json, doc["experiments"]),
                             (validation_from_json, doc.get("validation", [])),
                             (SummaryRecord.from_json, doc.get("summaries", []))):
            for row in rows:
                rec = reader(row)
                _kept(row, to_json(rec), f"{path.name}: {row['name']}")
                assert reader(to_json(rec)) == rec, path
        for name, row in (doc.get("profile") or {}).items():
            _kept(row, to_json(ProfileRecord.from_json(name, row)), f"{path.name}: {name}")
        summary = FitSummary.from_json(doc)
        assert summary.names == tuple(doc["parameters"])
        assert all(isinstance(v, ValidationRecord) for v in summary.validation
                   if "rms_um" in v.__dict__)


def test_pzh_fit_prints_the_summary_that_the_report_opens_with(tmp_path, capsys):
    """A small fit with a held-out test: what pzh fit prints at its end is
    FitResult.summary(), which the report shows too, both rebuilt from result.json."""
    for name, pattern in (("o30", "one-sided-B"), ("v30", "one-sided-A")):
        synthesize(tmp_path, name, pattern=pattern, freq=30.0, cycles=3,
                   settings=SynthSettings(rate=6e3, seed=4))
    spec = tmp_path / "spec.toml"
    spec.write_text("""
[fit]
name = "small"
[[experiments]]
file = "o30.toml"
points_per_cycle = 30
[[validation]]
file = "v30.toml"
points_per_cycle = 30
[parameters]
"fluid.viscosity" = { guess = 0.2, min = 0.01, max = 2.0 }
[solver]
max_nfev = 3
""")
    out = tmp_path / "res"
    assert main(["fit", str(spec), "--quiet", "--jobs", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    summary = FitSummary.from_json(json.loads((out / "result.json").read_text())).text()
    assert summary in printed
    assert summary in (out / "report.md").read_text()
    assert "validation (simulated with the fitted parameters" in summary
    assert "fluid.viscosity" in summary.splitlines()[2]
