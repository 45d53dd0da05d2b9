"""Lab measurements: experiment descriptions, safe CSV import, conditioned experiments.

An *experiment description* (TOML) names a CSV, maps its columns to roles with their units,
and says which rig and which test it is::

    [experiment]
    name = "offset25-BA-3Hz"
    csv = "offset25-BA-3Hz.csv"          # relative to this file
    rig = "nasser2000-double-ended"
    kind = "pumping"                     # or "oscillation"
    pattern = "offset25"                 # optional (the valve commands are used if given)
    frequency = "3 Hz"

    [columns]                            # role = { column = "...", unit = "..." }
    time = { column = "time_s", unit = "s" }
    current = { column = "current_mA", unit = "mA" }   # or charge
    voltage = { column = "stack_V", unit = "V" }       # optional: the stack voltage
    valve_A = { column = "valve_A_V", unit = "V" }
    valve_B = { column = "valve_B_V", unit = "V" }
    displacement = { column = "x_um", unit = "um" }

    [conditioning]                       # every step optional, each reported
    vibrometer_half_range = "2500 um"
    lowpass = "500 Hz"
    resample = "2 kHz"
    gaps = "error"                       # or "interpolate"

    [csv]                                # optional: found from the file where not given
    encoding = "utf-8"                   # utf-8 (with or without BOM), utf-16, latin-1
    delimiter = ";"                      # ",", ";" or "\t"
    decimal = ","                        # "." or ","

    [drive]                              # optional: what is known of the amplifier
    waveform = "square-current"          # a current amplifier with a square command
    charge = "6.5 mC"                    # peak to peak (or level = "195 mA"); optional
    tolerance = "2 %"                    # the setting's accuracy (one standard deviation)
    phase = "auto"                       # "auto", "current" or "valves"
    time_constant = "0.15 ms"            # the amplifier's lag (or bandwidth = "1 kHz")
    mains = "auto"                       # pickup on the shunt: "50 Hz", "60 Hz", "none"

A fit combines a stated setting with the estimate from the recorded current
(:func:`pzh.amplifier.estimate_square_drive`) by inverse variance
(``drive = "commanded"``, the default where ``[drive]`` states a charge or level).

Every error names the file, the line or column, and the fix. A CSV may start with a block of
metadata lines beginning with ``#`` (``# key: value`` or ``# key = value``).
"""

from __future__ import annotations

import hashlib
import io as _io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pzh import conditioning as cond
from pzh import consistency
from pzh.csvfile import CsvError, CsvFormat, read_columns, sniff, time_quantum
from pzh.errors import ExperimentError
from pzh.recordings import (
    FORMAT_OF,
    TIME_FROM_WAVEFORM,
    RecordingError,
    check_kind,
    identify,
    mat_group_refusal,
    read_mat,
    read_tdms,
    resolve_unit,
    stated_units,
)
from pzh.rig import DEFAULT_RIG, RigError, load_rig, rig_reference
from pzh.schema import ExperimentFile, check
from pzh.steady import is_steady_value
from pzh.tomlfile import read_toml
from pzh.units import UnitError, parse_quantity
from pzh.valves import Pattern, PatternError, parse_pattern, schedule_from_commands

ROLES = {  # role: (dimension, required, plausible absolute bound in SI)
    "time": ("time", True, 1e6),
    "current": ("current", False, 1e3),
    "charge": ("charge", False, 1.0),
    "voltage": ("voltage", False, 1e5),
    "valve_A": ("voltage", False, 1e4),
    "valve_B": ("voltage", False, 1e4),
    "displacement": ("length", True, 1.0),
}
PRESSURE_PREFIX = "pressure_"  # pressure_<node> roles, dimension pressure
VIBROMETER_MAX = 0.1
"""[m] The largest ``conditioning.vibrometer_half_range`` accepted: a displacement decoder's
range is some mm (2.5 mm for the bundled tests), a rig's piston travels some tens of mm."""
MEMORY_BUDGET = 2e9
"""Bytes a conditioning step may allocate for the signals (a resample to 1 GHz is refused
with the size it would need, not a MemoryError)."""




@dataclass(frozen=True)
class CommandedDrive:
    """What is known of the amplifier (the experiment file's ``[drive]``): the square-wave
    current it was set to, whose triangular charge has ``charge_pp`` [C] peak to peak, known
    to ``tolerance`` (relative standard deviation; None: not stated, the level comes from the
    current alone); where the drive's phase comes from (``"auto"``: the valve commands of a
    pumping test that records them, else the current; ``"current"``; ``"valves"``); the
    amplifier's first-order ``time_constant`` [s] where stated (from its datasheet's
    bandwidth: ``tau = 1 / (2 pi f_c)``); the ``mains`` frequency [Hz] of the pickup on the
    shunt (None: none; ``"auto"``: found, 50 or 60 Hz)."""

    charge_pp: float | None = None
    tolerance: float = 0.02
    phase: str = "auto"
    time_constant: float | None = None
    mains: float | str | None = "auto"
    key: str = "drive.charge"
    """The key the setting is stated under (``drive.charge`` or ``drive.level``), for
    messages about it."""


def _commanded_drive(table: Any, freq: float | None, src: Path, kind: str = "pumping",
                     commands: bool = True, pattern: Pattern | None = None
                     ) -> CommandedDrive | None:
    """``[drive] waveform = "square-current", charge = "6.5 mC"`` (or ``level = "195 mA"``,
    the current's amplitude: ``charge = level / (2 f)``), ``tolerance = "2 %"``,
    ``phase = "auto"``, ``time_constant = "0.15 ms"`` or ``bandwidth = "1 kHz"``,
    ``mains = "auto"`` (or ``"50 Hz"``, ``"60 Hz"``, ``"none"``). ``phase = "valves"``
    needs a pumping test (``kind``) whose valve ``commands`` are recorded and whose
    ``pattern`` is declared."""
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ExperimentError(f"{src}: [drive] must be a table, e.g. [drive] waveform = "
                              "\"square-current\", charge = \"6.5 mC\", tolerance = \"2 %\"")
    if table.get("waveform", "square-current") != "square-current":
        raise ExperimentError(f"{src}: drive.waveform = {table['waveform']!r}; use "
                              "\"square-current\" (a current amplifier with a square command), "
                              "the one waveform pzh knows")
    if "charge" in table and "level" in table:
        raise ExperimentError(f"{src}: [drive] gives both charge and level; give one "
                              "(charge peak-to-peak, e.g. \"6.5 mC\", or level, the current's "
                              "amplitude, e.g. \"195 mA\")")
    q = None
    if "charge" in table:
        q = _q(table["charge"], "charge", "drive.charge", src)
    elif "level" in table:
        if not freq:
            raise ExperimentError(f"{src}: drive.level needs experiment.frequency")
        q = _q(table["level"], "current", "drive.level", src) / (2.0 * freq)
    if q is not None and not (math.isfinite(q) and q > 0):
        raise ExperimentError(f"{src}: the drive's charge must be > 0")
    if "tolerance" in table and q is None:
        raise ExperimentError(f"{src}: drive.tolerance is the accuracy of a stated charge or "
                              "level; state one (e.g. charge = \"6.5 mC\") or drop it")
    tol = str(table.get("tolerance", "2 %")).strip()
    try:
        tolerance = float(tol[:-1]) / 100 if tol.endswith("%") else float(tol)
    except ValueError:
        raise ExperimentError(f"{src}: drive.tolerance = {tol!r}; write e.g. \"2 %\" or "
                              "0.02") from None
    if not 0 < tolerance < 0.5:
        raise ExperimentError(f"{src}: drive.tolerance must lie in (0, 50 %), e.g. \"2 %\"")
    phase = str(table.get("phase", "auto"))
    if phase not in ("auto", "current", "valves"):
        raise ExperimentError(f"{src}: drive.phase = {phase!r}; use \"auto\" (the valve "
                              "commands where a pumping test records them), \"current\" (the "
                              "phase fitted to the recorded current) or \"valves\"")
    if phase == "valves":
        options = ("drop drive.phase (the default, \"auto\", takes the phase from the "
                   "current here) or set drive.phase = \"current\"")
        head = f"{src}: drive.phase = \"valves\" in {src.name} needs"
        if kind != "pumping":
            raise ExperimentError(f"{head} the valve commands of a pumping test (their edges "
                                  "give the drive's phase); an oscillation (one-sided) test "
                                  f"holds its valves: {options}")
        if not commands or pattern is None:
            need = ("the valve commands recorded (columns.valve_A and valve_B); map them"
                    if not commands else "experiment.pattern (the windows the commands "
                    "follow); declare it")
            raise ExperimentError(f"{head} {need}, or {options}")
    if "time_constant" in table and "bandwidth" in table:
        raise ExperimentError(f"{src}: [drive] gives both time_constant and bandwidth; give "
                              "one (tau = 1 / (2 pi f_c))")
    tau = None
    if "time_constant" in table:
        tau = _q(table["time_constant"], "time", "drive.time_constant", src)
        if not (math.isfinite(tau) and tau >= 0):
            raise ExperimentError(f"{src}: drive.time_constant must be >= 0 s, e.g. "
                                  "\"0.15 ms\"")
    elif "bandwidth" in table:
        fc = _q(table["bandwidth"], "frequency", "drive.bandwidth", src)
        if not (math.isfinite(fc) and fc > 0):
            raise ExperimentError(f"{src}: drive.bandwidth must be > 0 Hz, e.g. \"1 kHz\"")
        tau = 1.0 / (2.0 * math.pi * fc)
    if tau is not None and freq and tau > 0.1 / freq:
        key = "time_constant" if "time_constant" in table else "bandwidth"
        raise ExperimentError(f"{src}: drive.{key}: a time constant of {tau * 1e3:.3g} ms is "
                              f"beyond a tenth of the {freq:g} Hz period: the amplifier is no "
                              "longer a square-current source there; map the stack voltage "
                              "and fit with drive = \"voltage\"")
    mains: float | str | None = "auto"
    if "mains" in table:
        raw = table["mains"]
        if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
            raise ExperimentError(f"{src}: drive.mains = {raw!r}; write \"auto\", \"none\", "
                                  "\"50 Hz\" or \"60 Hz\"")
        text = str(raw).strip().lower()
        if text == "none":
            mains = None
        elif text != "auto":
            mains = _q(str(raw), "frequency", "drive.mains", src)
            if not (abs(mains - 50.0) <= 1.0 or abs(mains - 60.0) <= 1.2):  # 2 % off at most
                raise ExperimentError(f"{src}: drive.mains = {text!r} is not a mains frequency; "
                                      "write \"50 Hz\", \"60 Hz\", \"auto\" or \"none\"")
    return CommandedDrive(q, tolerance, phase, tau, mains,
                          "drive.level" if "level" in table else "drive.charge")


@dataclass
class Experiment:
    """A measured (or synthetic) test, conditioned and ready to compare with the model.

    Signals in SI units on a uniform grid ``t`` [s]: ``charge`` [C] (or ``voltage`` [V]),
    ``displacement`` [m], ``valve_windows`` per valve (absolute command windows).
    """

    name: str
    source: Path
    csv: Path
    rig: str
    kind: str
    freq: float | None
    pattern: str | None
    t: np.ndarray
    displacement: np.ndarray
    charge: np.ndarray | None = None
    voltage: np.ndarray | None = None
    raw: dict[str, np.ndarray] = field(default_factory=dict)
    pressures: dict[str, np.ndarray] = field(default_factory=dict)
    valve_windows: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    report: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    """What is doubtful against the rig (a charge beyond the stack's, a frequency that the
    signals or the header contradict): said, not refused."""
    sha256: str = ""
    commanded: CommandedDrive | None = None
    steady: bool | str = "auto"
    """Recorded in steady operation (True), from rest (False), or decided from the recording
    (``"auto"``): :mod:`pzh.steady`."""
    start_position: float = 0.0
    """The output piston's position at the first sample [m], from the rig's reference."""

    @property
    def rate(self) -> float:
        return 1.0 / float(self.t[1] - self.t[0])

    @property
    def xc_um(self) -> np.ndarray:
        return self.displacement * 1e6

    @property
    def fixed_openings(self) -> dict[str, float] | None:
        """Valve openings of a test recorded without command columns: valve A open for a
        ``*-A`` pattern, else valve B (None when the commands were recorded)."""
        if self.valve_windows:
            return None
        return {"A": 1.0, "B": 0.0} if (self.pattern or "").endswith("-A") else \
            {"A": 0.0, "B": 1.0}


# ------------------------------------------------------------------------------- CSV


def read_csv_columns(path: str | Path, columns: list[str], fmt: CsvFormat | None = None
                     ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read the named columns of a CSV as float64, refusing anything doubtful
    (:func:`pzh.csvfile.read_columns`); returns the columns and the header's metadata."""
    try:
        data, fmt = read_columns(path, columns, fmt)
    except CsvError as exc:
        raise ExperimentError(str(exc)) from None
    return data, fmt.metadata


# ------------------------------------------------------------------------ description


def _pattern(name: Any, kind: str, src: Path) -> Pattern | None:
    """``experiment.pattern``, checked against the test's kind."""
    if name is None:
        return None
    try:
        pat = parse_pattern(str(name))
    except PatternError as exc:
        raise ExperimentError(f"{src}: experiment.pattern = {name!r}: {exc}") from None
    if kind == "pumping" and not pat.is_pumping:
        raise ExperimentError(f"{src}: experiment.kind = 'pumping', but experiment.pattern = "
                              f"{name!r} holds a valve open: set experiment.kind = "
                              "\"oscillation\" for a one-sided test, or a pumping pattern "
                              "(offset25-BA, onset50-BA, their -AB forms or duty:...)")
    if kind == "oscillation" and pat.is_pumping:
        raise ExperimentError(f"{src}: experiment.kind = 'oscillation', but experiment.pattern "
                              f"= {name!r} switches the valves: set experiment.kind = "
                              "\"pumping\" for a pumping test, or a one-sided pattern "
                              "(experiment.pattern = \"one-sided-A\" or \"one-sided-B\")")
    return pat


def _q(value: Any, dim: str, key: str, src: Path, positive: bool = False) -> float:
    """A quantity of the description (finite; with ``positive`` above zero)."""
    try:
        v = parse_quantity(value, dim, key)
    except UnitError as exc:
        raise ExperimentError(f"{src}: {exc}") from None
    if not np.isfinite(v) or (positive and not v > 0):
        raise ExperimentError(f"{src}: {key} = {value!r}: must be "
                              + ("> 0" if positive else "finite") + f", e.g. "
                              f"\"{EXAMPLE_VALUE.get(key.split('.')[-1], '1')}\"")
    return v


EXAMPLE_VALUE = {"resample": "10 kHz", "lowpass": "500 Hz", "vibrometer_half_range": "2500 um",
                 "debounce": "2 ms", "frequency": "50 Hz"}


EXAMPLE_UNIT = {"time": "s", "current": "mA", "charge": "mC", "voltage": "V", "length": "um",
                "pressure": "MPa"}


def _unit_factor(unit: Any, dim: str, key: str, src: Path) -> float:
    if not isinstance(unit, str) or not unit.strip():
        raise ExperimentError(f"{src}: {key}: give the column's unit as a string, e.g. "
                              f"unit = \"{EXAMPLE_UNIT[dim]}\"")
    return _q(f"1 {unit}", dim, key, src)


RECORDING_SUFFIXES = {".csv": "a CSV recording", ".tdms": "a TDMS recording",
                      ".mat": "a MAT recording"}
RIG_TABLES = ("base", "fluid", "stack", "mechanics", "cylinder", "load", "friction", "valves",
              "reservoirs", "paths")
"""A rig file's top-level keys (:class:`pzh.rig.Rig`, and ``base`` of a derived rig)."""


def _read_description(src: Path) -> dict[str, Any]:
    """The experiment description's TOML. A recording given in its place (by its suffix, or
    a file that is not TOML and reads as a CSV, a TDMS or a MAT file) and a rig file (rig
    tables, no ``[experiment]``) are refused as what they are."""
    if src.suffix.lower() in RECORDING_SUFFIXES and src.is_file():
        raise _a_recording(src, RECORDING_SUFFIXES[src.suffix.lower()])
    try:
        spec = read_toml(src, ExperimentError, "experiment description (TOML)")
    except ExperimentError:
        what = _recording_content(src) if src.is_file() else None
        if what:
            raise _a_recording(src, what) from None
        raise
    rig = [k for k in RIG_TABLES if k in spec]
    if rig and "experiment" not in spec:
        tables = ", ".join(f"[{k}]" if isinstance(spec[k], dict) else k for k in rig)
        raise ExperimentError(
            f"{src}: a rig file ({tables}), not an experiment description; give the "
            "experiment's .toml, which names its recording (experiment.csv or "
            "experiment.file) and its rig with experiment.rig = \"FILE\" (a rig file, "
            "relative to the description, or a built-in rig's name); see docs/lab-files.md")
    return spec


def _a_recording(src: Path, what: str) -> ExperimentError:
    """The refusal of a recording given where its experiment description belongs."""
    beside = _description_beside(src)
    named = (f" ({beside} beside it)" if beside is not None else
             " (it names the recording in experiment.csv or experiment.file, maps its "
             "columns and names the rig)")
    return ExperimentError(f"{src}: {what}, not its experiment description; give the .toml "
                           f"that describes it{named}; see docs/lab-files.md")


def _description_beside(src: Path) -> Path | None:
    """The .toml of the recording's stem beside it, else one beside it that names the
    recording (``csv = "NAME"`` or ``file = "NAME"``), or None."""
    same = src.with_suffix(".toml")
    if same != src and same.is_file():
        return same
    try:
        others = sorted(src.parent.glob("*.toml"))[:200]
        for f in others:
            if f != src and f.stat().st_size < 1 << 20:
                text = f.read_text(errors="replace")
                if "[experiment]" in text and f'"{src.name}"' in text:
                    return f
    except OSError:
        pass
    return None


def _recording_content(src: Path) -> str | None:
    """``"a CSV recording"`` (or TDMS, MAT) where the file's first bytes read as one, else
    None. A CSV: at least two lines (after any ``#`` lines) with the same number, one or
    more, of one delimiter, the first no TOML key or table."""
    try:
        kind, _ = identify(src)
        if FORMAT_OF.get(kind):
            return RECORDING_SUFFIXES["." + FORMAT_OF[kind]]
        with src.open("rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return None
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        text = head.decode("utf-16", errors="replace")
    else:
        text = head.decode("utf-8-sig", errors="replace")
    lines = [line for line in text.splitlines()[:200]
             if line.strip() and not line.lstrip().startswith("#")][:6]
    if len(lines) < 2 or "=" in lines[0] or lines[0].lstrip().startswith("["):
        return None
    if len(lines) > 2:
        lines = lines[:-1]  # (the last may be cut by the sample)
    for sep in (",", ";", "\t"):
        n = lines[0].count(sep)
        if n and all(line.count(sep) == n for line in lines):
            return "a CSV recording"
    return None


def load_experiment(path: str | Path) -> Experiment:
    """Read an experiment description and its CSV, validate, condition and report.

    Fails before anything is simulated, naming the key, line or column at fault.
    """
    src = Path(path)
    spec = _read_description(src)
    table = spec.get("experiment")
    steady = table.get("steady", "auto") if isinstance(table, dict) else "auto"
    if not is_steady_value(steady):
        raise ExperimentError(f"{src}: experiment.steady = {steady!r}; use true (recorded in "
                              "steady operation), false (from rest), \"auto\" or "
                              "\"every-cycle\" (steady, simulated cycle by cycle)")
    check(ExperimentFile, spec, str(src), ExperimentError)
    csv_keys = spec.get("csv", {})
    if not isinstance(csv_keys, dict):
        raise ExperimentError(f"{src}: [csv] takes encoding, delimiter and decimal, e.g. "
                              "[csv] delimiter = \";\" decimal = \",\"")
    exp = spec.get("experiment")
    if not isinstance(exp, dict):
        raise ExperimentError(f"{src}: missing [experiment] table (name, csv, rig, kind)")
    if "kind" not in exp:
        raise ExperimentError(f"{src}: experiment.kind is required")
    if "csv" in exp and "file" in exp:
        raise ExperimentError(f"{src}: experiment.csv = {exp['csv']!r} and experiment.file = "
                              f"{exp['file']!r} both name a recording; give only one of them "
                              "(csv for a CSV, file for a .csv, .tdms or .mat recording)")
    if "csv" not in exp and "file" not in exp:
        raise ExperimentError(f"{src}: experiment.csv (a CSV) or experiment.file (a .csv, "
                              ".tdms or .mat recording) is required, one of them")
    key = "file" if "file" in exp else "csv"
    try:
        recording = (src.parent / str(exp.get("file", exp.get("csv")))).resolve()
    except (RuntimeError, OSError) as exc:  # a symbolic link that loops
        raise ExperimentError(f"{src}: experiment.{key}: {exc}; give the recording's file "
                              "itself") from None
    source_kind = {".tdms": "tdms", ".mat": "mat"}.get(recording.suffix.lower(), "csv")
    if recording.is_file():  # the first bytes say what it is; the suffix may not overrule them
        try:
            check_kind(recording, source_kind)
        except RecordingError as exc:
            raise ExperimentError(str(exc)) from None
    kind = exp["kind"]
    if kind not in ("oscillation", "pumping"):
        raise ExperimentError(f"{src}: experiment.kind = {kind!r}; use 'oscillation' or "
                              "'pumping'")
    freq = _q(exp["frequency"], "frequency", "experiment.frequency", src) \
        if "frequency" in exp else None
    if freq is not None and not freq > 0:
        raise ExperimentError(f"{src}: experiment.frequency must be > 0 Hz")
    steady = exp.get("steady", "auto")  # its value checked before the schema, above
    if steady in (True, "every-cycle") and not freq:
        raise ExperimentError(f"{src}: experiment.steady = true needs experiment.frequency "
                              "(the period repeated)")
    start = _q(exp["start_position"], "length", "experiment.start_position", src) \
        if "start_position" in exp else 0.0
    cols = spec.get("columns")
    if not isinstance(cols, dict):
        raise ExperimentError(f"{src}: missing [columns] table mapping roles to CSV columns")
    mapped = {role: (str(m["column"]), m.get("group")) for role, m in cols.items()
              if isinstance(m, dict) and "column" in m}
    try:
        stated = stated_units(recording, source_kind, mapped) if recording.is_file() else {}
    except RecordingError as exc:
        raise ExperimentError(str(exc)) from None
    roles: dict[str, tuple[str, float, str, float]] = {}
    units: dict[str, Any] = {}  # each role's unit as read (declared, or the file's)
    for role, m in cols.items():
        if role.startswith(PRESSURE_PREFIX):
            dim, bound = "pressure", 1e9
        elif role in ROLES:
            dim, _, bound = ROLES[role]
        else:
            raise ExperimentError(f"{src}: columns.{role}: unknown role; roles are "
                                  f"{sorted(ROLES)} and pressure_<node>")
        if not isinstance(m, dict) or "column" not in m:
            raise ExperimentError(f"{src}: columns.{role}: write {{ column = \"name\", "
                                  "unit = \"...\" }")
        if source_kind == "mat" and "group" in m:
            raise ExperimentError(mat_group_refusal(src, recording, role, m["group"]))
        try:  # the file's stated unit where none is declared; both: they must agree
            unit = resolve_unit(recording, str(m["column"]), m.get("unit"), stated.get(role),
                                dim, f"columns.{role}.unit")
        except RecordingError as exc:
            raise ExperimentError(str(exc)) from None
        factor = _unit_factor(unit, dim, f"columns.{role}.unit", src)
        roles[role] = (str(m["column"]), factor, dim, bound)
        units[role] = unit
    for role, (_, req, _) in ROLES.items():
        if req and role not in roles and not (role == "time" and source_kind == "tdms"):
            raise ExperimentError(f"{src}: columns.{role} is required")
    drives = [r for r in ("current", "charge") if r in roles]
    if len(drives) > 1 or not (drives or "voltage" in roles):
        found = drives + (["voltage"] if "voltage" in roles else [])
        raise ExperimentError(f"{src}: map one of columns.current and columns.charge, and "
                              f"columns.voltage (the stack voltage) beside it or alone "
                              f"(found {found or 'none'})")
    valves = {"valve_A", "valve_B"} & set(roles)
    if len(valves) == 1:
        have = valves.pop()
        other = "valve_B" if have == "valve_A" else "valve_A"
        raise ExperimentError(f"{src}: columns.{have} is mapped but not columns.{other}: map "
                              "both valve commands (valve_A and valve_B), or neither (then "
                              "experiment.pattern gives the valves)")
    if kind == "pumping" and not ({"valve_A", "valve_B"} <= set(roles)) and "pattern" not in exp:
        raise ExperimentError(f"{src}: a pumping test needs columns.valve_A and valve_B "
                              "(command voltages) or experiment.pattern")
    pattern = _pattern(exp.get("pattern"), kind, src)
    try:
        rig = rig_reference(exp.get("rig", DEFAULT_RIG), src)
    except RigError as exc:
        raise ExperimentError(f"{src}: experiment.rig: {exc}") from None

    conf = spec.get("conditioning", {})

    csv = recording
    names = [c for c, *_ in roles.values()]
    if len(set(names)) != len(names):
        seen: dict[str, str] = {}
        for role, (c, *_) in roles.items():
            if c in seen:
                raise ExperimentError(
                    f"{src}: columns.{seen[c]} and columns.{role} both map to column {c!r}; "
                    "each role needs its own column: check the [columns] table against the "
                    "recording's header")
            seen[c] = role
        raise ExperimentError(f"{src}: two roles map to the same CSV column; each role needs "
                              "its own column")
    key = "file" if "file" in exp else "csv"
    if not csv.is_file():
        what = "is a folder" if csv.is_dir() else "no such file"
        raise ExperimentError(f"{src}: experiment.{key}: {csv}: {what}; give the "
                              "recording's file name, relative to this description's folder")
    fmt = None
    if source_kind == "csv":
        try:
            fmt = sniff(csv, **{k: str(v) for k, v in csv_keys.items()})
        except CsvError as exc:
            raise ExperimentError(str(exc)) from None
        data, meta = read_csv_columns(csv, names, fmt)
        how = fmt.describe()
    else:
        data, meta = _read_recording(csv, source_kind, roles, cols)
        how = {"tdms": "LabVIEW TDMS", "mat": "MATLAB MAT"}[source_kind]
        if "time" not in roles:
            roles["time"] = (TIME_FROM_WAVEFORM, 1.0, "time", ROLES["time"][2])
            how += ", time from the displacement channel's wf_increment"
    sha = _sha256(csv)
    report: list[str] = [f"read {len(next(iter(data.values())))} rows of {csv.name} "
                         f"(sha256 {sha[:12]}; {how}), header metadata: "
                         f"{len(meta)} entries"]
    sig = {role: data[col] * factor for role, (col, factor, _, _) in roles.items()}
    try:
        rig_obj = load_rig(rig)
    except RigError as exc:
        raise ExperimentError(f"{src}: experiment.rig: {exc}") from None
    consistency.rig_agrees(meta, rig, rig_obj.name, src, csv)

    # gaps
    gaps = conf.get("gaps", "error")
    if gaps not in ("error", "interpolate"):
        raise ExperimentError(f"{src}: conditioning.gaps = {gaps!r}; use 'error' or "
                              "'interpolate'")
    t = sig["time"]
    if np.isnan(t).any():
        i = int(np.flatnonzero(np.isnan(t))[0])
        raise ExperimentError(f"{csv}, data row {i + 1}, column {roles['time'][0]!r}: time is "
                              "missing; time may have no gaps")
    for role, v in sig.items():
        nan = np.isnan(v)
        if nan.any() and nan.sum() > v.size - 2:  # nothing to fill from, whatever the gaps
            n = v.size - int(nan.sum())
            raise ExperimentError(
                f"{csv}, column {roles[role][0]!r} (columns.{role}): "
                + ("holds no numbers" if n == 0 else "holds one number") + f" ({v.size} rows, "
                + ("all" if n == 0 else "the others") + " missing); check the export, or the "
                "column mapping in [columns] against the recording's header")
        if nan.any():
            if gaps == "error":
                i = int(np.flatnonzero(nan)[0])
                raise ExperimentError(
                    f"{csv}, data row {i + 1}, column {roles[role][0]!r}: missing value (NaN "
                    f"or empty), {int(nan.sum())} in all; fill it or set conditioning.gaps = "
                    "\"interpolate\"")
            ok = ~nan
            sig[role] = np.interp(t, t[ok], v[ok])
            report.append(f"{role}: {int(nan.sum())} missing value(s) interpolated")
    for role, v in sig.items():
        bound = roles[role][3]
        big = np.abs(v) > bound
        if big.any():
            i = int(np.flatnonzero(big)[0])
            raise ExperimentError(
                f"{csv}, data row {i + 1}, column {roles[role][0]!r}: "
                f"{float(data[roles[role][0]][i]):.6g} is implausible for {role} (|value| > "
                f"{bound:g} in SI); check columns.{role}.unit ({units[role]!r}) and the export")
    if t.size < 4:
        raise ExperimentError(f"{csv}: only {t.size} rows; a trace needs at least 4 samples")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise ExperimentError(f"{csv}, data row {i + 2}, column {roles['time'][0]!r}: time "
                              f"does not increase ({t[i]:.9g} then {t[i + 1]:.9g} s); sort the "
                              "file or remove repeated rows")
    rate_req = conf.get("resample")
    med = float(np.median(dt))
    if med < 1e-9:
        raise ExperimentError(f"{csv}, column {roles['time'][0]!r}: a sample every {med:.3g} s "
                              "(faster than 1 GHz); check the time column's unit")
    consistency.sample_rate_agrees(t, meta, src, recording, roles["time"][0],
                                   (units.get("time"), roles["time"][1]))
    # a uniform grid printed with few digits varies its steps by up to two print quanta
    # from their median
    quantum = time_quantum(csv, roles["time"][0], fmt) * roles["time"][1] if fmt else 0.0
    # (where the print resolves the step to a tenth: coarser stamps say too little)
    nonuniform = np.abs(dt - med).max() > max(1e-3 * med,
                                              2.01 * quantum if quantum < 0.1 * med else 0.0)
    holes = np.flatnonzero(dt > 1.5 * med)
    if holes.size and rate_req is not None:
        if gaps != "interpolate":
            i = int(holes[0])
            raise ExperimentError(
                f"{csv}, data row {i + 2}: {holes.size} gap(s) in time, the first "
                f"{dt[i] * 1e3:.4g} ms at {t[i]:.6g} s ({dt[i] / med:.0f} samples); resample "
                "would interpolate over it: set conditioning.gaps = \"interpolate\" to "
                "accept that (each gap is reported), or cut the record")
        for i in holes:
            report.append(f"gap of {dt[i] * 1e3:.4g} ms ({dt[i] / med - 1:.0f} samples) "
                          f"at {t[i]:.6g} s interpolated")
    if rate_req is None and nonuniform:
        raise ExperimentError(f"{csv}: time is not uniformly sampled (steps from {dt.min():.3g} "
                              f"to {dt.max():.3g} s); set conditioning.resample = \"10 kHz\" "
                              "(or the DAQ's rate)")
    consistency.time_axis_fits(t, freq, csv, roles["time"][0], cols.get("time", {}).get("unit"))
    if rate_req is not None:
        rate = _q(rate_req, "frequency", "conditioning.resample", src, positive=True)
        need = 8.0 * (t[-1] - t[0]) * rate * (len(sig) + 2)
        if need > MEMORY_BUDGET:
            raise ExperimentError(
                f"{src}: conditioning.resample = {rate_req!r} needs {need / 1e9:.3g} GB for "
                f"{t[-1] - t[0]:.4g} s of {len(sig)} columns (the budget is "
                f"{MEMORY_BUDGET / 1e9:g} GB); give the DAQ's rate, e.g. \"{1 / med:.4g} Hz\"")
        n_new = int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1
        consistency.resample_fits(n_new, float(t[-1] - t[0]), freq, rate, rate_req, med, src)
        t, sig2 = cond.resample(t, {k: v for k, v in sig.items() if k != "time"}, rate)
        sig = {"time": t, **sig2}
        report.append(f"resampled to {rate:g} Hz (linear interpolation)")
    else:
        # snap to the exact uniform grid the DAQ meant (removes float round-off in the file)
        t = t[0] + np.arange(t.size) * (t[-1] - t[0]) / (t.size - 1)
        sig["time"] = t
    rate = 1.0 / (t[1] - t[0])

    x = sig["displacement"]
    hr = None
    if "vibrometer_half_range" in conf:
        hr = _q(conf["vibrometer_half_range"], "length", "conditioning.vibrometer_half_range",
                src, positive=True)
        if hr > VIBROMETER_MAX:
            raise ExperimentError(
                f"{src}: conditioning.vibrometer_half_range = {conf['vibrometer_half_range']!r}"
                f" is beyond any vibrometer's range (+-{VIBROMETER_MAX * 1e3:g} mm at most; "
                "the rig's piston travels some tens of mm); give the half range the "
                "vibrometer was set to, e.g. \"2500 um\"")
        x, n = cond.unwrap_range(x, hr)
        report.append(f"vibrometer wrap of +-{hr * 1e6:g} um undone at {n} jump(s)")
    x_unwrapped = x
    if "lowpass" in conf:
        fc = _q(conf["lowpass"], "frequency", "conditioning.lowpass", src, positive=True)
        try:
            x = cond.zero_phase_lowpass(x, rate, fc, freq)
        except ValueError as exc:
            raise ExperimentError(f"{src}: conditioning.lowpass: {exc}") from None
        report.append(f"displacement low-passed at {fc:g} Hz (Butterworth 4, zero phase)")
    x = x - x[0]
    report.append("displacement referred to its first sample (x_c = 0 at t = 0)")

    charge = voltage = None
    if "current" in sig:
        charge, rep = cond.charge_from_current(t, sig["current"], freq,
                                               conf.get("remove_offset", True),
                                               conf.get("remove_drift", True))
        report += rep
    elif "charge" in sig:
        charge = sig["charge"] - sig["charge"].min()
        report.append("charge used as measured, shifted so its minimum is 0")
    if "voltage" in sig:
        voltage = sig["voltage"]
        report.append("stack voltage recorded" + (" beside the drive" if charge is not None
                                                  else "; it is the drive"))

    windows: dict[str, list[tuple[float, float]]] = {}
    if "valve_A" in sig and "valve_B" in sig:
        lo = _q(conf.get("closed_level", "-1.5 V"), "voltage", "conditioning.closed_level", src)
        hi = _q(conf.get("open_level", "6 V"), "voltage", "conditioning.open_level", src)
        deb = _q(conf.get("debounce", "2 ms"), "time", "conditioning.debounce", src)
        if not (math.isfinite(deb) and deb >= 0):
            raise ExperimentError(f"{src}: conditioning.debounce = {conf['debounce']!r}: give a "
                                  "time >= 0, e.g. \"2 ms\"")
        consistency.debounce_fits(deb, conf.get("debounce"), pattern, kind, freq, src)
        for v in ("A", "B"):
            try:
                cond.check_command_levels(sig[f"valve_{v}"], hi, lo,
                                          f"{csv}, column {roles[f'valve_{v}'][0]!r}")
            except cond.ConditioningError as exc:
                raise ExperimentError(str(exc)) from None
            windows[v] = schedule_from_commands(t, sig[f"valve_{v}"], hi, lo, deb)
            if kind == "oscillation":  # one-sided: a valve open at the start was open before
                windows[v] = [(-np.inf if a <= t[0] else a, b) for a, b in windows[v]]
        consistency.commands_fit(windows, t, kind, pattern, freq,
                                 charge if charge is not None else voltage,
                                 x, {v: roles[f"valve_{v}"][0] for v in ("A", "B")}, src)
        report.append(f"valve commands thresholded ({hi:g} V open, {lo:g} V closed, "
                      f"debounce {deb * 1e3:g} ms): A {len(windows['A'])} and B "
                      f"{len(windows['B'])} open window(s)")
    elif kind == "pumping":  # the declared pattern, from the record's first sample
        if freq is None:
            raise ExperimentError(f"{src}: a pumping test without valve-command columns needs "
                                  "experiment.frequency (the period of its pattern)")
        windows = {v: [(a + t[0], b + t[0]) for a, b in w]
                   for v, w in pattern.command_windows(freq, float(t[-1] - t[0])).items()}
        report.append(f"valve commands not recorded: {pattern.name} at {freq:g} Hz from "
                      "experiment.pattern, the first sample taken as the start of a drive "
                      "period (the stack's push)")
    # (after the commands: the rig's travel in a test depends on its kind)
    consistency.displacement_fits(sig["displacement"], x_unwrapped, hr,
                                  conf.get("vibrometer_half_range"), rig_obj, kind, freq,
                                  float(t[-1] - t[0]), csv, roles["displacement"][0],
                                  cols["displacement"].get("unit"))
    drive_role = next((r for r in ("current", "charge", "voltage") if r in sig), None)
    if drive_role is not None:
        q = charge if charge is not None else voltage * rig_obj.stack.capacitance
        consistency.drive_moves_displacement(
            t, x_unwrapped, q, rig_obj, kind, freq, csv,
            (drive_role, roles[drive_role][0], units[drive_role]),
            (roles["displacement"][0], units["displacement"]))
    bounds = consistency.travel_bounds(rig_obj) if start else None
    if bounds and abs(start) >= bounds[1] / 2:
        raise ExperimentError(f"{src}: experiment.start_position = {exp['start_position']!r} "
                              f"is beyond the cylinder's end stops (+-{bounds[1] / 2 * 1e3:.3g} "
                              "mm from the rig's reference); give the piston's position at "
                              "the first sample")
    pressures = {k[len(PRESSURE_PREFIX):]: v for k, v in sig.items()
                 if k.startswith(PRESSURE_PREFIX)}
    commanded = _commanded_drive(spec.get("drive"), freq, src, kind,
                                 {"valve_A", "valve_B"} <= set(sig), pattern)
    if commanded is not None and commanded.charge_pp is not None and charge is not None:
        consistency.stated_drive_fits(commanded.charge_pp, commanded.key,
                                      spec["drive"][commanded.key.split(".")[1]], t, charge,
                                      freq, src, (drive_role, roles[drive_role][0],
                                                  units[drive_role]))
    if commanded is not None and commanded.charge_pp is not None:
        report.append(f"amplifier set to a square current of {commanded.charge_pp * 1e3:.4g} "
                      f"mC p-p +- {commanded.tolerance * 100:.3g} % (phase: "
                      f"{commanded.phase})")
    check(ExperimentFile, spec, str(src), ExperimentError)
    warns = consistency.plausibility_warnings(rig_obj, t, sig, charge, freq, meta)
    report.extend(f"warning: {w}" for w in warns)
    return Experiment(
        warnings=warns,
        commanded=commanded,
        name=str(exp.get("name", src.stem)), source=src, csv=csv,
        rig=rig, kind=kind, freq=freq,
        pattern=exp.get("pattern"), t=t, displacement=x, charge=charge, voltage=voltage,
        raw={k: v for k, v in sig.items()}, pressures=pressures, valve_windows=windows,
        metadata=meta, report=report, sha256=sha, steady=steady, start_position=start,
    )


def experiment_csv_text(columns: dict[str, np.ndarray], metadata: dict[str, str] | None = None,
                        float_format: str = "%.7g") -> str:
    """CSV text with an optional '#' metadata block (what :func:`load_experiment` reads)."""
    buf = _io.StringIO()
    for k, v in (metadata or {}).items():
        buf.write(f"# {k}: {v}\n")
    pd.DataFrame(columns).to_csv(buf, index=False, float_format=float_format)
    return buf.getvalue()


def _read_recording(path: Path, source_kind: str, roles: dict, cols: dict
                    ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The mapped channels (TDMS) or variables (MAT) by column name, and the metadata."""
    if not path.is_file():
        raise ExperimentError(f"{path}: no such file; check 'file' in the experiment "
                              "description (it is relative to the description's folder)")
    logic = [roles[r][0] for r in ("valve_A", "valve_B") if r in roles]  # may be true/false
    try:
        if source_kind == "tdms":
            mapping = {col: (col, cols[role].get("group")) for role, (col, *_) in roles.items()}
            time_from = None if "time" in roles else roles["displacement"][0]
            return read_tdms(path, mapping, time_from, logic)
        return read_mat(path, [col for col, *_ in roles.values()], logic)
    except RecordingError as exc:
        raise ExperimentError(str(exc)) from None


def _sha256(path: Path) -> str:
    """The file's SHA-256, read 16 MB at a time."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 24), b""):
            h.update(block)
    return h.hexdigest()
