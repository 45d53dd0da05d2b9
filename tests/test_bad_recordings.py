"""Generated bad recordings: each is refused in one line, exit code 2, naming its place and a
fix (the contract of ``tests/badinput.py``).

Every case is a bundled good recording (the CSV of measurements/formats and pumping tests
of measurements/caseII, offset25 and onset50, written again as CSV, TDMS or MAT) with one
thing changed the way a lab gets it wrong: a resample rate too low for the drive, one valve
column mapped, a record shorter than a period, a time axis in another unit than declared, a
displacement in another unit or beyond the vibrometer's range, valve commands that
contradict the declared kind or pattern (windows of another pattern, a drive at another
frequency, or a mapping the wrong way round), a header naming another rig, channels at
different rates, logical data for a measured signal, a unit that is not text, a recording
named for another format, a column with no numbers, a header's sample rate the time column
contradicts, both experiment.csv and experiment.file; and in the description's place a
recording (given to pzh inspect or a fit spec) or a rig file. Beside them, the same changes
reversed (or made consistently) load.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from badinput import Case, assert_refused

from pzh.io import experiment_csv_text, load_experiment
from pzh.recordings import write_mat, write_tdms

ROOT = Path(__file__).resolve().parents[1]
OSC = ROOT / "measurements" / "formats" / "csv" / "osc-B-50Hz"
PUMP = ROOT / "measurements" / "caseII" / "offset25-BA-3Hz"
ONSET = ROOT / "measurements" / "caseII" / "onset50-BA-3Hz"
UNITS = {"time_s": "s", "current_mA": "mA", "valve_A_V": "V", "valve_B_V": "V", "x_um": "um"}
FORMATS = ("csv", "tdms", "mat")
AS_RECORDED = {"pump": "offset25-BA", "onset": "onset50-BA"}  # the pumping bases' patterns


def _read(base: Path) -> tuple[dict[str, np.ndarray], dict[str, str], str]:
    """A bundled CSV recording: its columns, its ``#`` metadata and its description."""
    text = base.with_suffix(".csv").read_text()
    meta = {}
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        k, _, v = line[1:].partition(":")
        meta[k.strip()] = v.strip()
    df = pd.read_csv(base.with_suffix(".csv"), comment="#")
    return {c: df[c].to_numpy(float) for c in df.columns}, meta, \
        base.with_suffix(".toml").read_text()


class Recording:
    """A recording to write in a format: columns, metadata, description (its CSV form)."""

    def __init__(self, base: Path) -> None:
        self.cols, self.meta, self.toml = _read(base)
        self.name = base.name

    def copy(self) -> Recording:
        out = object.__new__(Recording)
        out.cols = {k: v.copy() for k, v in self.cols.items()}
        out.meta, out.toml, out.name = dict(self.meta), self.toml, self.name
        return out

    def write(self, folder: Path, fmt: str, suffix: str | None = None,
              wf_time: float | None = None, units: dict[str, str] | None = None) -> Path:
        """The recording as ``fmt`` in ``folder`` (named with ``suffix``, by default the
        format's); with ``wf_time`` a TDMS file's time base is that wf_increment and the
        description maps no time channel. Returns the description."""
        folder.mkdir(parents=True, exist_ok=True)
        suffix = suffix if suffix is not None else f".{fmt}"
        data = folder / f"{self.name}{suffix}"
        toml = self.toml.replace(f'csv = "{self.name}.csv"', f'file = "{data.name}"')
        if fmt == "csv":
            data.write_text(experiment_csv_text(self.cols, self.meta, "%.10g"))
        elif fmt == "tdms":
            cols = dict(self.cols)
            if wf_time is not None:
                cols.pop("time_s")
                toml = "\n".join(line for line in toml.splitlines()
                                 if not line.startswith("time ="))
            rate = 1.0 / (wf_time or float(np.median(np.diff(self.cols["time_s"]))))
            write_tdms(data, cols, {**UNITS, **(units or {})}, rate, self.meta)
        else:
            write_mat(data, self.cols, self.meta)
        f = folder / f"{self.name}.toml"
        f.write_text(toml)
        return f


def _case(entry: str, toml: Path, *names: str) -> Case:
    return Case(entry, ("inspect", str(toml), "--plot", str(toml.with_suffix(".png"))),
                (toml.name, *names))


def _swap_mapping(toml: str) -> str:
    return toml.replace('"valve_A_V"', '"@"').replace('"valve_B_V"', '"valve_A_V"') \
        .replace('"@"', '"valve_B_V"')


@pytest.fixture(scope="module")
def bases() -> dict[str, Recording]:
    return {"osc": Recording(OSC), "pump": Recording(PUMP), "onset": Recording(ONSET)}


# ------------------------------------------------------------------------------ the cases


def _time_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    out = []
    k = 0

    def add(rec: Recording, fmt: str, *names: str, **kw) -> None:
        nonlocal k
        k += 1
        out.append(_case(f"time axis {fmt}", rec.write(tmp / f"t{k}", fmt, **kw),
                         rec.name + (".csv" if fmt == "csv" else f".{fmt}"), *names))

    for fmt in FORMATS:
        # 1. a resample rate too low for the drive
        for kind, rates in (("osc", ("1 Hz", "100 Hz", "390 Hz")), ("pump", ("1 Hz", "20 Hz"))):
            for rate in rates:
                r = b[kind].copy()
                r.toml += f'resample = "{rate}"\n'
                add(r, fmt, "conditioning.resample")
        # 3. less than one period of the drive
        for kind, rows in (("osc", (11, 50, 150)), ("pump", (11, 300))):
            for n in rows:
                r = b[kind].copy()
                r.cols = {c: v[:n] for c, v in r.cols.items()}
                add(r, fmt)
        # 4. a time axis in another unit than declared (the header's rate left out)
        if fmt != "tdms":
            for scale, unit in ((1e3, "s"), (1.0, "ms"), (1.0, "us"), (1.0, "min")):
                r = b["osc"].copy()
                r.meta.pop("sample_rate_Hz")
                r.cols["time_s"] = r.cols["time_s"] * scale
                r.toml = r.toml.replace('time_s", unit = "s"', f'time_s", unit = "{unit}"')
                add(r, fmt, "columns.time")
    for wf in (1.0, 0.1, 1e-7, 1e-8):  # a TDMS wf_increment of another unit
        for kind in ("osc", "pump"):
            r = b[kind].copy()
            r.meta.pop("sample_rate_Hz")
            add(r, "tdms", "wf_increment", wf_time=wf)
    return out


def _adder(out: list[Case], tmp: Path, entry: str, prefix: str):
    """``add(rec, fmt, *names)``: the recording written to its own numbered folder and its
    case appended to ``out``."""
    count = [0]

    def add(rec: Recording, fmt: str, *names: str) -> None:
        count[0] += 1
        out.append(_case(f"{entry} {fmt}", rec.write(tmp / f"{prefix}{count[0]}", fmt),
                         *names))
    return add


def _folders(tmp: Path, prefix: str):
    """``folder()``: a new numbered folder under ``tmp`` at each call."""
    count = [0]

    def folder() -> Path:
        count[0] += 1
        d = tmp / f"{prefix}{count[0]}"
        d.mkdir()
        return d
    return folder


def _valve_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    out: list[Case] = []
    add = _adder(out, tmp, "valves", "v")

    for fmt in FORMATS:
        # 2. one valve column mapped
        for kind in ("osc", "pump"):
            for v in ("A", "B"):
                r = b[kind].copy()
                r.toml = r.toml.replace(f'valve_{v} = {{ column = "valve_{v}_V", unit = "V" }}\n',
                                        "")
                add(r, fmt, f"valve_{v}")
        # 7. the commands against a one-sided pattern
        osc = b["osc"]
        r = osc.copy()
        r.toml = r.toml.replace('"one-sided-B"', '"one-sided-A"')
        add(r, fmt, "experiment.pattern")
        r = osc.copy()
        r.cols["valve_A_V"] = r.cols["valve_B_V"].copy()  # both open
        add(r, fmt, "valve_A_V")
        r = osc.copy()
        r.cols["valve_B_V"] = r.cols["valve_A_V"].copy()  # both closed
        add(r, fmt, "valve_A_V")
        r = osc.copy()
        t = r.cols["time_s"]
        r.cols["valve_A_V"] = np.where((t * 20) % 1 < 0.5, 6.0, -1.5)  # A switching, B open
        add(r, fmt, "valve_A_V")
        # 8. valve columns mapped the wrong way round
        for kind in ("osc", "pump"):
            r = b[kind].copy()
            r.toml = _swap_mapping(r.toml)
            add(r, fmt, "valve_A", "swap")
        r = b["pump"].copy()  # an -AB test mapped the wrong way round
        r.cols["valve_A_V"], r.cols["valve_B_V"] = r.cols["valve_B_V"], r.cols["valve_A_V"]
        r.cols["x_um"] = -r.cols["x_um"]
        r.toml = _swap_mapping(r.toml.replace('"offset25-BA"', '"offset25-AB"'))
        add(r, fmt, "valve_A", "swap")
        r = b["pump"].copy()  # the pattern declared the wrong way round
        r.toml = r.toml.replace('"offset25-BA"', '"offset25-AB"')
        add(r, fmt, "experiment.pattern")
        # 8b. windows of another pattern in the same direction (or at another frequency)
        for kind, declared in (("onset", "offset25-BA"), ("onset", "offset25-AB"),
                               ("pump", "onset50-BA"), ("pump", "duty:B=0.1-0.45,A=0.6-0.95"),
                               ("pump", "duty:B=0.2-0.3,A=0.7-0.95")):
            r = b[kind].copy()
            r.toml = r.toml.replace(f'"{AS_RECORDED[kind]}"', f'"{declared}"')
            assert declared in r.toml
            add(r, fmt, "experiment.pattern")
        for declared in ("4 Hz", "3 rpm", "180 rad/s"):  # (180 rpm is 3 Hz, 3 rpm 0.05 Hz)
            r = b["pump"].copy()
            r.toml = r.toml.replace('frequency = "3 Hz"', f'frequency = "{declared}"')
            add(r, fmt, "experiment.frequency")
        # 8c. a debounce that drops the commands' windows as chatter
        for kind, debounce in (("pump", "100 ms"), ("pump", "2 s"), ("onset", "100 ms"),
                               ("osc", "20 ms")):
            r = b[kind].copy()
            r.toml += f'debounce = "{debounce}"\n'
            add(r, fmt, "conditioning.debounce")
        # 9. the kind against the valves' activity
        for pat in ("one-sided-B", "one-sided-A"):
            r = b["pump"].copy()
            r.toml = r.toml.replace('"pumping"', '"oscillation"').replace('"offset25-BA"',
                                                                          f'"{pat}"')
            add(r, fmt, "experiment.kind")
        r = b["osc"].copy()
        r.toml = r.toml.replace('"oscillation"', '"pumping"').replace('"one-sided-B"',
                                                                     '"offset25-BA"')
        add(r, fmt, "experiment.kind")
        # the kind against the declared pattern
        r = b["pump"].copy()
        r.toml = r.toml.replace('"pumping"', '"oscillation"')
        add(r, fmt, "experiment.kind")
        r = b["osc"].copy()
        r.toml = r.toml.replace('"oscillation"', '"pumping"')
        add(r, fmt, "experiment.kind")
    return out


def _displacement_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    out = []
    k = 0

    def add(rec: Recording, fmt: str, *names: str) -> None:
        nonlocal k
        k += 1
        out.append(_case(f"displacement {fmt}", rec.write(tmp / f"x{k}", fmt, units={
            "x_um": ""}), "x_um", *names))  # (a TDMS unit stated would be refused beside it)

    for fmt in FORMATS:
        # 5. um data declared mm: beyond the rig's travel (and the vibrometer's range)
        for kind in ("osc", "pump"):
            for half in ("", '"2500 um"', '"100 mm"'):
                r = b[kind].copy()
                r.toml = r.toml.replace('column = "x_um", unit = "um"',
                                        'column = "x_um", unit = "mm"')
                r.toml = r.toml.replace('vibrometer_half_range = "2500 um"',
                                        f"vibrometer_half_range = {half}" if half else "")
                add(r, fmt, "columns.displacement.unit")
        # 5b. a unit 1000x off against the drive: the charge beside the piston's motion
        for kind in ("osc", "pump"):
            r = b[kind].copy()  # um data declared nm (the pumping test still spans 0.2 um)
            r.toml = r.toml.replace('unit = "um" }', 'unit = "nm" }').replace(
                '"2500 um"', '"2500 nm"')
            add(r, fmt, "columns.displacement.unit")
            for unit in ("uA", "A", "kA", "nA"):  # mA data declared another current unit
                r = b[kind].copy()
                r.toml = r.toml.replace('unit = "mA"', f'unit = "{unit}"')
                k += 1
                out.append(_case(f"displacement {fmt}", r.write(tmp / f"x{k}", fmt, units={
                    "current_mA": ""}), "columns.current.unit"))
        # 6. a signal beyond the vibrometer's declared range
        for kind, halves in (("osc", ("1 um", "5 um", "20 um", "1 km", "0 um")),
                             ("pump", ("50 um", "0.2 m", "-5 um"))):
            for half in halves:
                r = b[kind].copy()
                r.toml = r.toml.replace('"2500 um"', f'"{half}"')
                add(r, fmt, "vibrometer_half_range")
    return out


def _drive_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    out: list[Case] = []
    add = _adder(out, tmp, "drive", "d")

    for fmt in FORMATS:
        # 13. a [drive] setting far from what the recorded current carries
        for kind in ("osc", "pump"):
            for key, value in (("level", "195 mA"), ("charge", "65 mC"), ("level", "40 uA")):
                r = b[kind].copy()
                r.toml += f'\n[drive]\n{key} = "{value}"\n'
                add(r, fmt, f"drive.{key}")
        # 14. the phase from the valves where no valve switches, or none is recorded
        r = b["osc"].copy()
        r.toml += '\n[drive]\nphase = "valves"\n'
        add(r, fmt, "drive.phase")
        r = b["pump"].copy()
        r.toml = "\n".join(line for line in r.toml.splitlines()
                           if not line.startswith("valve_")) + '\n[drive]\nphase = "valves"\n'
        add(r, fmt, "drive.phase")
        r = b["pump"].copy()
        r.toml = r.toml.replace('pattern = "offset25-BA"\n', "") + \
            '\n[drive]\nphase = "valves"\n'
        add(r, fmt, "drive.phase")
    return out


def _file_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter
    from scipy.io import savemat

    out = []
    folder = _folders(tmp, "f")

    # 10. a header naming another rig than experiment.rig
    for fmt in FORMATS:
        for kind, (stated, declared) in (("osc", ("nasser2000-single-ended", None)),
                                         ("pump", (None, "nasser2000-single-ended"))):
            r = b[kind].copy()
            if stated:
                r.meta["rig"] = stated
            if declared:
                r.toml = r.toml.replace('rig = "nasser2000-double-ended"', f'rig = "{declared}"')
            out.append(_case(f"files rig {fmt}", r.write(folder(), fmt), "experiment.rig"))
    # 11. TDMS channels at different rates
    osc = b["osc"]
    for factor, channel in ((2.0, "current_mA"), (10.0, "valve_B_V"), (0.5, "x_um"),
                            (1.001, "current_mA")):
        d = folder()
        f = osc.write(d, "tdms", wf_time=1e-4)
        with TdmsWriter(d / f"{osc.name}.tdms") as w:
            objs = [RootObject(properties=dict(osc.meta)), GroupObject("DAQ")]
            for name, v in osc.cols.items():
                if name != "time_s":
                    objs.append(ChannelObject("DAQ", name, v, properties={
                        "unit_string": UNITS[name],
                        "wf_increment": 1e-4 * (factor if name == channel else 1.0)}))
            w.write_segment(objs)
        out.append(_case("files", f, "wf_increment"))
    # logical data for a measured signal (MAT and TDMS)
    for fmt in ("mat", "tdms"):
        for name in ("x_um", "current_mA"):
            d = folder()
            r = osc.copy()
            f = r.write(d, fmt)
            cols = {c: (v > np.median(v)) if c == name else v for c, v in r.cols.items()}
            if fmt == "mat":
                savemat(d / f"{r.name}.mat", {c: np.asarray(v).reshape(-1, 1)
                                              for c, v in cols.items()}, format="5")
            else:
                with TdmsWriter(d / f"{r.name}.tdms") as w:
                    w.write_segment([RootObject(), GroupObject("DAQ")] + [
                        ChannelObject("DAQ", c, np.asarray(v), properties={
                            "wf_increment": 1e-4}) for c, v in cols.items()])
            out.append(_case("files", f, name))
    # a MAT unit variable that is not text
    for value in (3.0, 1, np.array([1.0, 2.0])):
        d = folder()
        f = osc.write(d, "mat")
        savemat(d / f"{osc.name}.mat", {**{c: v.reshape(-1, 1) for c, v in osc.cols.items()},
                                        "x_um_unit": value}, format="5")
        out.append(_case("files", f, "x_um_unit"))
    # 15. a CSV header written with another separator than its data rows
    for kind in ("osc", "pump"):
        for head, rows in ((";", ","), (",", ";"), ("\t", ",")):
            d = folder()
            r = b[kind].copy()
            f = r.write(d, "csv")
            csv = d / f"{r.name}.csv"
            lines = csv.read_text().splitlines()
            i = next(k for k, line in enumerate(lines) if not line.startswith("#"))
            lines[i] = lines[i].replace(",", head)
            lines[i + 1:] = [line.replace(",", rows) for line in lines[i + 1:]]
            csv.write_text("\n".join(lines) + "\n")
            out.append(_case("files", f, csv.name))
    # 12. a TDMS or MAT file under another suffix
    for fmt, suffix in (("tdms", ".dat"), ("tdms", ".txt"), ("tdms", ".csv"), ("tdms", ""),
                        ("mat", ".dat"), ("mat", ".csv"), ("mat", ".tdms"), ("tdms", ".mat")):
        d = folder()
        real = osc.write(d, fmt)
        toml = real.read_text().replace(f"{osc.name}.{fmt}", f"{osc.name}{suffix}")
        if suffix in ("", ".dat", ".txt", ".csv"):
            toml = toml.replace(f'file = "{osc.name}{suffix}"', f'csv = "{osc.name}{suffix}"')
        (d / f"{osc.name}.{fmt}").rename(d / f"{osc.name}{suffix}")
        real.write_text(toml)
        out.append(_case("files", real, f"{osc.name}{suffix}"))
    return out


def _description_cases(tmp: Path, b: dict[str, Recording]) -> list[Case]:
    """What is given as the experiment description, and what it names: a recording in its
    place (by pzh inspect and by a fit spec), a rig file in its place, both experiment.csv
    and experiment.file; a column with no numbers; a header's rate against the time column."""
    out: list[Case] = []
    add = _adder(out, tmp, "files", "e")
    osc = b["osc"]
    folder = _folders(tmp, "g")

    for fmt in FORMATS:
        # a recording given where its description belongs: with its .toml beside, or alone
        d = folder()
        f = osc.write(d, fmt)
        out.append(_case("files recording", d / f"{osc.name}.{fmt}", f.name))
        d = folder()
        f = osc.write(d, fmt)
        f.unlink()
        out.append(_case("files recording", d / f"{osc.name}.{fmt}", ".toml"))
        # both experiment.csv and experiment.file
        d = folder()
        f = osc.write(d, fmt)
        f.write_text(f.read_text().replace("[experiment]\n",
                                           f'[experiment]\ncsv = "{osc.name}.csv"\n'))
        out.append(_case("files csv and file", f, "experiment.file"))
        # a column that holds no numbers, whatever conditioning.gaps says
        for column in ("valve_A_V", "x_um", "current_mA"):
            for gaps in ("interpolate", "error"):
                r = osc.copy()
                r.cols[column] = np.full_like(r.cols[column], np.nan)
                r.toml += f'gaps = "{gaps}"\n'
                add(r, fmt, column)
        r = osc.copy()  # one number left
        r.cols["x_um"] = np.where(np.arange(r.cols["x_um"].size) == 7, 1.0, np.nan)
        r.toml += 'gaps = "interpolate"\n'
        add(r, fmt, "x_um")
        # a header's sample rate the time column contradicts (either may be wrong)
        for stated in ("1000", "10", "1e7", "1 kHz", "fast"):  # a unit read as one
            r = osc.copy()
            r.meta["sample_rate_Hz"] = stated
            add(r, fmt, "sample_rate_Hz")
    # group (a TDMS key) in a MAT mapping: its variables are top level
    r = osc.copy()
    r.toml = r.toml.replace('"x_um", unit = "um"', '"x_um", unit = "um", group = "data"')
    add(r, "mat", "columns.displacement.group", "TDMS")
    # a LabVIEW measurement file: its header block before the column names
    d = folder()
    f = osc.write(d, "csv")
    data = d / f"{osc.name}.csv"
    data.write_text("LabVIEW Measurement\t\nWriter_Version\t2\nReader_Version\t2\n"
                    "Separator\tTab\n***End_of_Header***\t\n" + data.read_text())
    out.append(_case("files labview", f, data.name, "End_of_Header", "No headers"))
    # a recording's content under a name that is not a recording's (no .toml of its stem)
    for fmt, suffix in (("csv", ".txt"), ("csv", ".toml"), ("tdms", ".dat"), ("mat", ".dat")):
        d = folder()
        f = osc.write(d, fmt)
        f.unlink()
        data = d / f"{osc.name}.{fmt}"
        given = data.rename(d / f"run{suffix}")
        out.append(_case("files recording", given, given.name))
    # the same by a fit spec's [[experiments]] file
    for fmt in FORMATS:
        d = folder()
        osc.write(d, fmt)
        spec = d / "spec.toml"
        spec.write_text(f'[fit]\nname = "mini"\nrig = "nasser2000-double-ended"\n'
                        f'[[experiments]]\nfile = "{osc.name}.{fmt}"\n'
                        '[parameters]\n"air.pipe_B" = { guess = 0.009, min = 1e-6, max = 0.2 }\n')
        out.append(Case("files fit", ("fit", str(spec), "--jobs", "1", "--quiet", "--out",
                                      str(d / "out")), (f"{osc.name}.toml",)))
    # a rig file given where the description belongs (built-in, derived, one table)
    rig = ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml"
    for text in (rig.read_text(), 'base = "nasser2000-double-ended"\nname = "bench"\n',
                 '[fluid]\nviscosity = "0.03 Pa*s"\n'):
        f = folder() / "bench.toml"
        f.write_text(text)
        out.append(_case("files rig file", f, "experiment.rig"))
    return out


@pytest.fixture(scope="module")
def cases(tmp_path_factory, bases) -> list[Case]:
    t = tmp_path_factory.mktemp("badrec")
    out = []
    for name, make in (("time", _time_cases), ("valves", _valve_cases),
                       ("x", _displacement_cases), ("drive", _drive_cases),
                       ("files", _file_cases), ("described", _description_cases)):
        (t / name).mkdir()
        out += make(t / name, bases)
    return out


def test_every_bad_recording_is_refused_in_one_line(cases, capsys):
    """Every case: exit code 2, one line on stderr naming the file or key and the fix."""
    per_entry: dict[str, int] = {}
    for case in cases:
        per_entry[case.entry.split()[0]] = per_entry.get(case.entry.split()[0], 0) + 1
    assert len(cases) >= 60, len(cases)
    assert min(per_entry.values()) >= 10, per_entry
    assert_refused(cases, capsys)


# ----------------------------------------------------------- the same changes, reversed


def _good(tmp: Path, bases: dict[str, Recording]) -> list[tuple[str, Path]]:
    """Recordings with each change made consistently (or undone): all must load."""
    out = []

    def add(label: str, rec: Recording, fmt: str, **kw) -> None:
        out.append((label, rec.write(tmp / f"g{len(out)}", fmt, **kw)))

    for fmt in FORMATS:
        for kind in ("osc", "pump"):
            add(f"{kind} as it is", bases[kind].copy(), fmt)
        r = bases["osc"].copy()
        r.toml += 'resample = "400 Hz"\n'  # the lowest rate usable at 50 Hz
        add("resampled at 8 samples a period", r, fmt)
        r = bases["osc"].copy()
        r.cols = {c: v[:201] for c, v in r.cols.items()}  # one period and a sample
        add("one period", r, fmt)
        r = bases["osc"].copy()
        r.meta.pop("sample_rate_Hz")
        r.cols["time_s"] = r.cols["time_s"] * 1e3
        r.toml = r.toml.replace('time_s", unit = "s"', 'time_s", unit = "ms"')
        add("ms declared for ms", r, fmt, units={"time_s": "ms"})
        for kind in ("osc", "pump"):
            r = bases[kind].copy()
            r.cols["x_um"] = r.cols["x_um"] / 1e3
            r.toml = r.toml.replace('unit = "um" }', 'unit = "mm" }').replace(
                '"2500 um"', '"2.5 mm"')
            add(f"{kind} mm declared for mm", r, fmt, units={"x_um": "mm"})
        for kind in ("osc", "pump"):  # the drive and the motion a fiftieth: a small signal
            r = bases[kind].copy()
            r.cols["current_mA"] = r.cols["current_mA"] / 50
            r.cols["x_um"] = r.cols["x_um"] / 50
            add(f"{kind} at a fiftieth of the drive", r, fmt)
            r = bases[kind].copy()
            r.cols["current_mA"] = r.cols["current_mA"] * 1e3
            r.toml = r.toml.replace('unit = "mA"', 'unit = "uA"')
            add(f"{kind} uA declared for uA", r, fmt, units={"current_mA": "uA"})
        r = bases["osc"].copy()
        r.toml = r.toml.replace('"2500 um"', '"40 um"')  # just above the signal
        add("half range above the signal", r, fmt)
        for kind in ("osc", "pump"):
            r = bases[kind].copy()  # columns swapped and the mapping swapped back
            r.cols["valve_A_V"], r.cols["valve_B_V"] = r.cols["valve_B_V"], r.cols["valve_A_V"]
            r.toml = _swap_mapping(r.toml)
            add(f"{kind} swapped twice", r, fmt)
        r = bases["pump"].copy()  # an -AB test as an -AB test
        r.cols["valve_A_V"], r.cols["valve_B_V"] = r.cols["valve_B_V"], r.cols["valve_A_V"]
        r.cols["x_um"] = -r.cols["x_um"]
        r.toml = r.toml.replace('"offset25-BA"', '"offset25-AB"')
        add("offset25-AB", r, fmt)
        r = bases["osc"].copy()
        r.cols["valve_A_V"], r.cols["valve_B_V"] = r.cols["valve_B_V"], r.cols["valve_A_V"]
        r.toml = r.toml.replace('"one-sided-B"', '"one-sided-A"')
        add("one-sided-A", r, fmt)
        add("onset50-BA", bases["onset"].copy(), fmt)
        r = bases["pump"].copy()  # a debounce under half the quarter-period windows
        r.toml += 'debounce = "40 ms"\n'
        add("a debounce of 40 ms at 3 Hz", r, fmt)
        r = bases["pump"].copy()  # 3 Hz in turns a minute, a low-pass at 500 Hz
        r.toml = r.toml.replace('frequency = "3 Hz"', 'frequency = "180 rpm"') \
            + 'lowpass = "30000 rev/min"\n'
        add("3 Hz written as 180 rpm", r, fmt)
        r = bases["pump"].copy()  # offset25-BA written as its windows
        r.toml = r.toml.replace('"offset25-BA"', '"duty:B=0.2-0.45,A=0.7-0.95"')
        add("offset25-BA as duty windows", r, fmt)
        for kind in ("pump", "onset"):  # TTL commands, noisier than a DAQ's
            r = bases[kind].copy()
            rng = np.random.default_rng(7)
            for v in ("valve_A_V", "valve_B_V"):
                r.cols[v] = np.where(r.cols[v] > 2.25, 5.0, 0.0) + rng.normal(0, 0.2,
                                                                            r.cols[v].size)
            add(f"{kind} with TTL commands", r, fmt)
        r = bases["pump"].copy()
        r.meta["rig"] = "nasser2000-single-ended"
        r.toml = r.toml.replace('rig = "nasser2000-double-ended"',
                                'rig = "nasser2000-single-ended"')
        add("the header's rig", r, fmt)
        for kind in ("osc", "pump"):  # no valve columns: the pattern gives the valves
            r = bases[kind].copy()
            r.toml = "\n".join(line for line in r.toml.splitlines()
                               if not line.startswith("valve_"))
            add(f"{kind} without valve columns", r, fmt)
    for kind in ("osc", "pump"):
        add(f"{kind} TDMS time from wf_increment", bases[kind].copy(), "tdms",
            wf_time=float(np.median(np.diff(bases[kind].cols["time_s"]))))
    r = bases["osc"].copy()
    d = tmp / "logic"
    f = r.write(d, "mat")  # logical valve commands with their levels declared
    from scipy.io import savemat

    savemat(d / f"{r.name}.mat", {**{c: v.reshape(-1, 1) for c, v in r.cols.items()
                                     if not c.startswith("valve")},
                                  "valve_A_V": (r.cols["valve_A_V"] > 2).reshape(-1, 1),
                                  "valve_B_V": (r.cols["valve_B_V"] > 2).reshape(-1, 1),
                                  "x_um_unit": "um"}, format="5")
    f.write_text(f.read_text() + 'open_level = "1 V"\nclosed_level = "0 V"\n')
    out.append(("logical valve commands", f))
    d = tmp / "dat"
    f = r.write(d, "csv")
    (d / f"{r.name}.csv").rename(d / f"{r.name}.dat")  # a CSV named .dat is a CSV
    f.write_text(f.read_text().replace(f"{r.name}.csv", f"{r.name}.dat"))
    out.append(("a CSV named .dat", f))
    return out


@pytest.mark.parametrize("change, says", [
    ("recording", "osc-B-50Hz.csv: a CSV recording, not its experiment description; give the "
                  ".toml that describes it ("),
    ("rig", 'a rig file ([fluid], [stack], [mechanics], [cylinder], [valves], paths), not an '
            'experiment description; give the experiment\'s .toml, which names its recording '
            '(experiment.csv or experiment.file) and its rig with experiment.rig = "FILE"'),
    ("both", "both name a recording; give only one of them"),
    ("no numbers", "column 'valve_A_V' (columns.valve_A): holds no numbers (1001 rows, all "
                   "missing); check the export, or the column mapping in [columns]"),
    ("header rate", "gives 10000 samples a second, the header of osc-B-50Hz.csv says "
                    "sample_rate_Hz = 1000; if the header is wrong, set its sample_rate_Hz to "
                    "10000; if the unit is, declare the unit the time column is written in as "
                    "columns.time.unit (a unit of 10 s"),
    ("header rate ms", 'sample_rate_Hz = 1e7; if the header is wrong, set its sample_rate_Hz '
                       'to 10000; if the unit is, declare columns.time.unit = "ms"'),
])
def test_what_is_given_is_named_with_its_fix(tmp_path, bases, change, says):
    """A recording or a rig file given as the experiment description, both experiment.csv
    and experiment.file, a column with no numbers under conditioning.gaps = "interpolate",
    a header's sample rate the time column contradicts: each is said as what it is, with
    the fix (for the rate, both: the header's rate and the time column's unit)."""
    from pzh.errors import ExperimentError

    r = bases["osc"].copy()
    if change == "no numbers":
        r.cols["valve_A_V"] = np.full_like(r.cols["valve_A_V"], np.nan)
        r.toml += 'gaps = "interpolate"\n'
    elif change.startswith("header rate"):
        r.meta["sample_rate_Hz"] = "1e7" if change.endswith("ms") else "1000"
    f = r.write(tmp_path, "csv")
    if change == "recording":
        f = f.with_suffix(".csv")
    elif change == "rig":
        f.write_text((ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml").read_text())
    elif change == "both":
        f.write_text(f.read_text().replace("[experiment]\n",
                                           f'[experiment]\ncsv = "{r.name}.csv"\n'))
    with pytest.raises(ExperimentError) as exc:
        load_experiment(f)
    assert says in str(exc.value), str(exc.value)


def test_the_changes_reversed_load(tmp_path, bases):
    """Each check can fail: the good recording with the same change made consistently (a
    unit declared as written, a pattern as the commands show, a rate of 8 samples a period,
    a record of one period) loads in every format."""
    bad = []
    for label, f in _good(tmp_path, bases):
        try:
            load_experiment(f)
        except Exception as exc:  # noqa: BLE001 (collected, to name every one)
            bad.append(f"{label} ({f.parent.name}/{f.name}): {exc}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("kind, declared, says", [
    ("onset", "offset25-BA", 'open 50 % of each period and \'valve_A_V\' (valve_A) 50 %, A '
                             'opening 0.50 of a period after B: onset50-BA; set '
                             'experiment.pattern = "onset50-BA"'),
    ("pump", "onset50-BA", 'open 25 % of each period and \'valve_A_V\' (valve_A) 25 %, A '
                           'opening 0.50 of a period after B: offset25-BA; set '
                           'experiment.pattern = "offset25-BA"'),
    ("pump", "duty:B=0.2-0.3,A=0.7-0.95", 'set experiment.pattern = "offset25-BA"'),
    ("pump", "offset25-BA", None),
    ("onset", "onset50-BA", None),
])
def test_commands_of_another_pattern_are_named(tmp_path, bases, kind, declared, says):
    """Recorded commands whose windows are another pattern's than the declared one, in the
    same direction, are refused with the pattern they follow; at the declared one they load."""
    from pzh.errors import ExperimentError

    r = bases[kind].copy()
    r.toml = r.toml.replace(f'"{AS_RECORDED[kind]}"', f'"{declared}"')
    f = r.write(tmp_path, "csv")
    if says is None:
        assert load_experiment(f).kind == "pumping"
        return
    with pytest.raises(ExperimentError) as exc:
        load_experiment(f)
    assert f"experiment.pattern = {declared!r}" in str(exc.value) and says in str(exc.value)


def test_commands_at_another_frequency_are_named(tmp_path, bases):
    """Commands that repeat at 3 Hz in a test declared at 4 Hz name the frequency they show."""
    from pzh.errors import ExperimentError

    r = bases["pump"].copy()
    r.toml = r.toml.replace('frequency = "3 Hz"', 'frequency = "4 Hz"')
    with pytest.raises(ExperimentError, match=r'experiment\.frequency = 4 Hz, but the valve '
                                              r'commands repeat every 0\.3333 s \(3 Hz\); set '
                                              r'experiment\.frequency = "3 Hz"'):
        load_experiment(r.write(tmp_path, "csv"))


def test_a_rig_file_named_otherwise_than_the_header_is_a_warning(tmp_path, bases, capsys):
    """A rig file (possibly derived from the header's rig) is warned of in one line, not
    refused."""
    from pzh.cli import main

    rig = tmp_path / "bench.toml"
    rig.write_text('base = "nasser2000-double-ended"\nname = "bench"\n')
    r = bases["osc"].copy()
    r.toml = r.toml.replace('rig = "nasser2000-double-ended"', 'rig = "../bench.toml"')
    f = r.write(tmp_path / "rec", "csv")
    with pytest.warns(UserWarning) as said:
        assert main(["inspect", str(f), "--plot", str(tmp_path / "p.png")]) == 0
    rigs = [str(w.message) for w in said if "says rig:" in str(w.message)]
    assert len(rigs) == 1 and "rig: nasser2000-double-ended" in rigs[0], rigs
    assert "\n" not in rigs[0] and "error" not in capsys.readouterr().err


def test_every_bundled_experiment_description_loads():
    """The good data stay good: every experiment description under measurements/ loads."""
    files = sorted(p for p in (ROOT / "measurements").rglob("*.toml")
                   if "[experiment]" in p.read_text())
    assert len(files) > 100
    bad = []
    for f in files:
        try:
            load_experiment(f)
        except Exception as exc:  # noqa: BLE001
            bad.append(f"{f.relative_to(ROOT)}: {exc}")
    assert not bad, "\n".join(bad)


def test_a_record_of_exactly_one_period_loads(tmp_path):
    """One period sampled at a rate that does not divide it (3 Hz at 10 kHz: N samples span
    N - 1 intervals, a fraction of a sample short of the period) is one period, not less."""
    from pzh.synth import SynthSettings, synthesize

    p = synthesize(tmp_path, "one", pattern="offset25-BA", freq=3.0, cycles=1,
                   amplitude=6.0e-3, transition_time=0.03,
                   settings=SynthSettings(rate=1e4, seed=1, current_noise=0.45))
    e = load_experiment(p["toml"])
    assert (e.t[-1] - e.t[0]) * 3.0 < 1.0 < (e.t[-1] - e.t[0] + 2 / e.rate) * 3.0


@pytest.mark.parametrize("pattern, freq, cycles", [
    ("one-sided-B", 50.0, 2), ("one-sided-B", 50.0, 3), ("one-sided-A", 200.0, 5),
    ("offset25-BA", 9.0, 2)])
def test_a_short_valid_record_says_nothing_of_its_frequency(tmp_path, capsys, pattern, freq,
                                                            cycles):
    """A valid record of a few cycles inspects with exit 0 and no word against its declared
    frequency: on it the mains bands, two bins of a coarse resolution wide, reach over the
    drive's own frequency (60 Hz over 50 Hz), and the spectrum's peak elsewhere is a
    harmonic of the square current, not a contradiction."""
    from pzh.cli import main
    from pzh.synth import synthesize

    p = synthesize(tmp_path, "short", pattern=pattern, freq=freq, cycles=cycles)
    assert main(["inspect", str(p["toml"]), "--plot", str(tmp_path / "p.png")]) == 0
    assert "spectrum" not in capsys.readouterr().out
    assert not [w for w in load_experiment(p["toml"]).warnings if "spectrum" in w]


@pytest.mark.parametrize("declared", ["10 Hz", "20 Hz", "45 Hz", "90 Hz"])
def test_a_frequency_the_drive_contradicts_is_said(tmp_path, declared):
    """A record of ten cycles (the 30 Hz oscillation test) declared at another frequency,
    below, between or at a harmonic of the drive's: the spectrum's peak at 30 Hz is said."""
    r = Recording(ROOT / "measurements" / "caseII" / "osc-B-30Hz")
    r.meta.pop("frequency_Hz", None)
    r.toml = r.toml.replace('frequency = "30 Hz"', f'frequency = "{declared}"')
    e = load_experiment(r.write(tmp_path, "csv"))
    said = [w for w in e.warnings if "spectrum" in w]
    assert len(said) == 1 and "peaks at 30 Hz" in said[0], e.warnings
