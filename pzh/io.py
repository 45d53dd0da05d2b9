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
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pzh import conditioning as cond
from pzh.csvfile import CsvError, CsvFormat, read_columns, sniff, time_quantum
from pzh.errors import InputError
from pzh.recordings import (
    TIME_FROM_WAVEFORM,
    RecordingError,
    check_kind,
    read_mat,
    read_tdms,
    resolve_unit,
    stated_units,
)
from pzh.rig import DEFAULT_RIG, RigError, load_rig, rig_reference
from pzh.schema import ExperimentFile, check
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
SAMPLES_PER_PERIOD = 8
"""The fewest samples a drive period may have on the recorded or resampled time axis: fewer
cannot carry the drive's waveform, and on a recorded axis say a time unit declared wrong."""
MEMORY_BUDGET = 2e9
"""Bytes a conditioning step may allocate for the signals (a resample to 1 GHz is refused
with the size it would need, not a MemoryError)."""


class ExperimentError(InputError):
    """An experiment description or its CSV is not usable; the message says where and how."""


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


def _commanded_drive(table: Any, freq: float | None, src: Path) -> CommandedDrive | None:
    """``[drive] waveform = "square-current", charge = "6.5 mC"`` (or ``level = "195 mA"``,
    the current's amplitude: ``charge = level / (2 f)``), ``tolerance = "2 %"``,
    ``phase = "auto"``, ``time_constant = "0.15 ms"`` or ``bandwidth = "1 kHz"``,
    ``mains = "auto"`` (or ``"50 Hz"``, ``"60 Hz"``, ``"none"``)."""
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
    return CommandedDrive(q, tolerance, phase, tau, mains)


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


def _sample_rate_agrees(t: np.ndarray, meta: dict[str, str], src: Path,
                        recording: Path) -> None:
    """A sample rate the recording's header states (``sample_rate_Hz``) against the one its
    time column gives as declared: more than a factor of 2 apart, the time column's unit is
    wrong (ms declared for s reads 1000x off), and the file is refused."""
    if "sample_rate_Hz" not in meta or t.size < 3:
        return
    try:
        stated = float(meta["sample_rate_Hz"])
    except ValueError:
        return
    rate = 1.0 / float(np.median(np.diff(t)))
    if stated > 0 and np.isfinite(rate) and not 0.5 < rate / stated < 2.0:
        raise ExperimentError(f"{src}: columns.time.unit: the time column reads {rate:.4g} "
                              f"samples a second, the header of {recording.name} says "
                              f"sample_rate_Hz = {meta['sample_rate_Hz']}; fix the time "
                              "column's unit")


def _time_axis_fits(t: np.ndarray, freq: float | None, recording: Path, column: str,
                    unit: Any) -> None:
    """The recorded time axis against the drive's frequency: a record shorter than one drive
    period, or sampled fewer than :data:`SAMPLES_PER_PERIOD` times a period, cannot be what
    was recorded. Either says a time unit declared wrong (ms written under a column declared
    s reads 1000 times slow; a TDMS ``wf_increment`` of 1 s on kHz data) or a record cut
    short; it is refused with what the time axis says, before anything is computed on it."""
    if not freq or t.size < 2:
        return
    duration = float(t[-1] - t[0])
    rate = (t.size - 1) / duration
    if column == TIME_FROM_WAVEFORM:
        what = "the time base (the channels' wf_increment)"
        fix = ("fix the channels' wf_increment (the sample interval in s) or map a time "
               "channel as columns.time")
    else:
        what = f"column {column!r} read in {unit!r}" if unit else f"column {column!r}"
        fix = ("declare the unit the time column is written in (columns.time.unit, e.g. "
               "\"s\" or \"ms\")")
    says = (f"{what} gives {t.size} samples over {duration:.4g} s ({rate:.6g} samples a "
            "second)")
    if rate < SAMPLES_PER_PERIOD * freq:
        raise ExperimentError(
            f"{recording}: {says}, {rate / freq:.3g} a period of the {freq:g} Hz drive "
            f"(experiment.frequency; at least {SAMPLES_PER_PERIOD} needed); {fix}")
    if duration * freq < 1.0:
        raise ExperimentError(
            f"{recording}: {says}: the record holds {duration:.4g} s, less than one period "
            f"({1.0 / freq:.4g} s) of the {freq:g} Hz drive (experiment.frequency); record at "
            f"least one full cycle, or {fix}")


def _resample_fits(n: int, duration: float, freq: float | None, rate: float, requested: Any,
                   step: float, src: Path) -> None:
    """A resample rate that leaves fewer than :data:`SAMPLES_PER_PERIOD` samples a drive
    period (or, without a frequency, fewer than 4 samples) is refused with the lowest usable
    rate."""
    lowest = SAMPLES_PER_PERIOD * freq if freq else 4.0 / duration
    if (freq and rate < lowest) or n < 4:
        per = f"{rate / freq:.3g} samples a period of the {freq:g} Hz drive" if freq else \
            f"{n} samples of the {duration:.4g} s record"
        raise ExperimentError(
            f"{src}: conditioning.resample = {requested!r} gives {per}; give at least "
            f"{lowest:.4g} Hz" + (f" ({SAMPLES_PER_PERIOD} samples a period)" if freq else "")
            + f", e.g. the recording's own rate, \"{1.0 / step:.6g} Hz\"")


def _plausibility(rig: Any, t: np.ndarray, sig: dict[str, np.ndarray],
                  charge: np.ndarray | None, freq: float | None,
                  meta: dict[str, str]) -> list[str]:
    """Warnings (not errors) against the rig (a :class:`pzh.rig.Rig`): a charge swing beyond
    twice what the stack holds at the amplifier's voltage limit (a current in A declared as
    mA, or the reverse), and a declared frequency that the header's ``frequency_Hz`` or the
    drive's own spectrum contradicts."""
    out = []
    stack = rig.stack
    room = stack.max_voltage - stack.min_voltage
    rated = stack.capacitance * room
    if charge is not None and np.ptp(charge) > 2 * rated:
        out.append(f"the charge spans {np.ptp(charge) * 1e3:.4g} mC, {np.ptp(charge) / rated:.3g}"
                   f" times what the stack holds over its {room:g} V range "
                   f"({rated * 1e3:.3g} mC): check the current's or charge's unit")
    elif charge is not None and np.ptp(charge) < rated / 100:
        out.append(f"the charge spans {np.ptp(charge) * 1e3:.4g} mC, under a hundredth of what "
                   f"the stack holds over its {room:g} V range ({rated * 1e3:.3g} mC): check "
                   "the current's or charge's unit (a current in A declared as mA reads 1000x "
                   "small)")
    if freq:
        for key in ("frequency_Hz", "frequency"):
            if key in meta:
                try:
                    f_head = parse_quantity(meta[key] if key == "frequency" else
                                            f"{meta[key]} Hz", "frequency", key)
                except UnitError:
                    continue
                if abs(f_head - freq) > 1e-3 * freq:
                    out.append(f"experiment.frequency = {freq:g} Hz but the file's header says "
                               f"{key}: {meta[key]}")
                break
        ref = next((sig[k] for k in ("current", "charge", "voltage", "displacement")
                    if k in sig), None)
        if ref is not None and t.size >= 16 and np.ptp(t) > 0:
            n = t.size
            tn = (t - t[0]) / np.ptp(t)  # (a least-squares line on raw times may not converge)
            y = ref - np.polyval(np.polyfit(tn, ref, 1), tn)
            spec = np.abs(np.fft.rfft(y * np.hanning(n)))
            f = np.fft.rfftfreq(n, d=(t[-1] - t[0]) / (n - 1))
            # mains pickup on the shunt (50/60 Hz and harmonics) is not the drive: its
            # bands are left out unless the declared frequency is in one
            for fm in (50.0, 60.0):
                for h in (1, 2, 3):
                    band = np.abs(f - h * fm) <= max(0.02 * h * fm, 2 * f[1])
                    if abs(h * fm - freq) > 0.05 * freq:
                        spec[band] = 0.0
            if spec.size > 2:
                peak = f[1 + int(np.argmax(spec[1:]))]
                df = f[1]
                if abs(peak - freq) > max(0.05 * freq, 2 * df):
                    out.append(f"experiment.frequency = {freq:g} Hz but the drive's spectrum "
                               f"peaks at {peak:.3g} Hz: check the declared frequency")
    return out


def _noise(x: np.ndarray) -> float:
    """A robust standard deviation of a signal's sample-to-sample noise (the median absolute
    step, scaled for Gaussian noise; a slope or a rare jump adds little)."""
    if x.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(np.diff(x))) / math.sqrt(2.0))


def travel_bounds(rig: Any) -> tuple[float, float] | None:
    """What a rig's output piston can travel: ``(per_stroke, travel)`` [m]. ``per_stroke``
    is the stack's free stroke over its whole voltage range (``min_voltage`` to
    ``max_voltage``) times the area ratio of the pump piston to the smaller cylinder face,
    the most one push of the pump can move the piston; ``travel`` is the length of the two
    chambers at the cylinder's faces, from one end stop to the other. None for a rig
    without a pump and a cylinder (a rig of lines alone)."""
    from pzh.network import build_network

    net = build_network(rig)
    faces = [k for k in ("cylinder.A", "cylinder.B") if k in net.pistons]
    if "pump" not in net.pistons or not faces:
        return None

    def chamber(face: str) -> float:
        lp = net.lumps[net.nodes[net.pistons[face]].lumps[0]]
        return sum(o.length for o in net.lumps
                   if (o.path, o.component, o.segment) == (lp.path, lp.component, lp.segment))

    st = rig.stack
    stroke = st.free_stroke * (st.max_voltage - st.min_voltage) / st.rated_voltage
    per_stroke = stroke * net.piston_area("pump") / min(net.piston_area(k) for k in faces)
    return per_stroke, sum(chamber(k) for k in faces)


def _displacement_fits(x_raw: np.ndarray, x: np.ndarray, half_range: float | None,
                       half_text: Any, rig: Any, kind: str, freq: float | None,
                       duration: float, recording: Path, column: str, unit: Any) -> None:
    """The displacement against its instrument and the rig. A recorded signal beyond the
    vibrometer's declared half range (by more than 5 % and five times its noise) cannot have
    come from it. A displacement whose peak-to-peak exceeds what the rig's piston can travel
    (:func:`travel_bounds`; an oscillation test: twice one pump stroke; a pumping test:
    twice one stroke a period, at most 1.1 times the cylinder's travel; plus ten times the
    noise) is in another unit than declared (um data declared mm read 1000 times large)."""
    sigma = _noise(x_raw)
    if half_range is not None:
        peak = float(np.max(np.abs(x_raw)))
        if peak > 1.05 * half_range + 5.0 * sigma:
            raise ExperimentError(
                f"{recording}, column {column!r}: the displacement reaches {peak * 1e6:.4g} um, "
                f"beyond conditioning.vibrometer_half_range = {half_text!r} (+-"
                f"{half_range * 1e6:.4g} um; the noise is {sigma * 1e6:.2g} um): a recording "
                "cannot exceed its instrument's range; set the half range the vibrometer was "
                f"set to, or check columns.displacement.unit ({unit!r})")
    bounds = travel_bounds(rig)
    if bounds is None:
        return
    per_stroke, travel = bounds
    span = float(np.ptp(x))
    st = rig.stack
    why_stroke = (f"the stack's {st.free_stroke * 1e6:.4g} um free stroke over its "
                  f"{st.min_voltage:g} to {st.max_voltage:g} V range times the pump-to-cylinder "
                  f"area ratio, {per_stroke * 1e6:.3g} um a stroke")
    if kind == "oscillation":
        limit, why = 2.0 * per_stroke, f"twice {why_stroke}"
    else:
        limit, why = 1.1 * travel, f"1.1 times the cylinder's travel of {travel * 1e3:.4g} mm"
        cycles = math.ceil(duration * freq) + 1 if freq else 0
        if cycles and 2.0 * per_stroke * cycles < limit:
            limit, why = 2.0 * per_stroke * cycles, f"twice {why_stroke}, over {cycles} periods"
    if span > limit + 10.0 * sigma:
        raise ExperimentError(
            f"{recording}, column {column!r}: the displacement spans {span * 1e3:.4g} mm peak "
            f"to peak read in {unit!r}, beyond what rig {rig.name} can travel in this {kind} "
            f"test ({limit * 1e3:.3g} mm: {why}); check columns.displacement.unit (the numbers "
            "may be in um)" + (", or experiment.kind if it is a pumping test"
                               if kind == "oscillation" else ""))


def _valve_state(windows: list[tuple[float, float]], t0: float, t1: float) -> str:
    """What a valve's thresholded command does over a record ``[t0, t1]``: ``"switching"``
    (it opens and closes inside the record, two edges or more; or one edge between states
    it holds for 10 % of the record at least, as in a pumping record of one period), else
    ``"open"`` (open for most of it) or ``"closed"``."""
    edges = sum(a > t0 for a, _ in windows) + sum(b < t1 for _, b in windows)
    held = sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in windows) / (t1 - t0)
    if edges >= 2 or (edges == 1 and 0.1 < held < 0.9):
        return "switching"
    return "open" if held >= 0.5 else "closed"


def _swapped(pattern: Pattern) -> str:
    """The name of a pattern with valves A and B exchanged (offset25-BA: offset25-AB)."""
    n = pattern.name
    if n.startswith("one-sided-"):
        return "one-sided-" + ("B" if n.endswith("A") else "A")
    if n.startswith("duty:"):
        return n.translate(str.maketrans("AB", "BA"))
    if n[-3:] in ("-BA", "-AB"):
        return n[:-3] + ("-AB" if n.endswith("-BA") else "-BA")
    return n


def _push_contrast(windows: dict[str, list[tuple[float, float]]], t: np.ndarray,
                   drive: np.ndarray, period: float) -> float:
    """How much more the drive rises while valve A is open than while B is (the mean change
    of the drive over each valve's windows, A's less B's, over its median peak-to-peak in a
    ``period``): about +1 where A is open while the stack pushes and B while it pulls (an
    offset25-AB pattern), -1 the other way. Noise on a current integrated to charge
    averages out."""
    n = max(1, int((t[-1] - t[0]) / period))
    spans = [np.ptp(drive[(t >= t[0] + k * period) & (t <= t[0] + (k + 1) * period)])
             for k in range(n)]
    span = float(np.median(spans)) or 1.0
    mean = {}
    for v in ("A", "B"):
        rises = [np.interp(min(b, t[-1]), t, drive) - np.interp(max(a, t[0]), t, drive)
                 for a, b in windows.get(v, [])]
        mean[v] = float(np.mean(rises)) / span if rises else 0.0
    return mean["A"] - mean["B"]


def _commands_fit(windows: dict[str, list[tuple[float, float]]], t: np.ndarray, kind: str,
                  pattern: Pattern | None, freq: float | None, drive: np.ndarray | None,
                  x: np.ndarray, columns: dict[str, str], src: Path) -> None:
    """The recorded valve commands (thresholded) against the declared kind and pattern: an
    oscillation test holds the pattern's valve open and the other closed, a pumping test
    switches both, and the valve open while the stack pushes (the drive rising) is the one
    the pattern opens then (B for an -BA pattern). A contradiction is refused with what the
    commands show; valve columns mapped the wrong way round show the pattern with A and B
    exchanged, and where the displacement moves as the declared pattern would, that is
    named as the cause."""
    t0, t1 = float(t[0]), float(t[-1])
    state = {v: _valve_state(windows[v], t0, t1) for v in ("A", "B")}
    col = {v: f"{columns[v]!r} (valve_{v})" for v in ("A", "B")}
    said = {"switching": "switching", "open": "held open", "closed": "held closed"}
    hold = f"{col['A']} {said[state['A']]} and {col['B']} {said[state['B']]}"
    shown = {("open", "closed"): "one-sided-A", ("closed", "open"): "one-sided-B",
             ("switching", "switching"): "pumping"}.get((state["A"], state["B"]))
    check_cols = ("check the valve columns ([columns] valve_A and valve_B) and "
                  "conditioning.open_level and closed_level")
    if kind == "oscillation":
        if shown == "pumping":
            raise ExperimentError(
                f"{src}: experiment.kind = 'oscillation', but the valve commands switch "
                f"({col['A']} {len(windows['A'])} open windows, {col['B']} "
                f"{len(windows['B'])}): a pumping recording; set experiment.kind = \"pumping\" "
                "and its pattern (e.g. \"offset25-BA\")")
        name = pattern.name if pattern is not None else None
        if shown is None:
            raise ExperimentError(
                f"{src}: the valve commands show {hold}"
                + (f", not {name}" if name else "") + ": an oscillation test holds one valve "
                f"open and the other closed; {check_cols}")
        if name is not None and name != shown:
            raise ExperimentError(
                f"{src}: experiment.pattern = {name!r}, but the valve commands show {hold}: "
                f"{shown}; set experiment.pattern = \"{shown}\", or swap the mapping of "
                "valve_A and valve_B in [columns] if the columns are the wrong way round")
        return
    if shown != "pumping":
        raise ExperimentError(
            f"{src}: experiment.kind = 'pumping', but the valve commands show {hold}"
            + (f" ({shown})" if shown else "") + ": a pumping test switches both valves every "
            "period; set experiment.kind = \"oscillation\""
            + (f" and pattern = \"{shown}\"" if shown else "") + f", or {check_cols}")
    if pattern is None or drive is None or not freq:
        return
    period = np.linspace(0.0, 1.0, 2001)
    ideal = cond.triangle(period)
    declared = _push_contrast({v: list(w) for v, w in pattern.windows.items()}, period, ideal,
                              1.0)
    recorded = _push_contrast(windows, t, drive, 1.0 / freq)
    # (commands shifted against the drive by less than half a period weaken the contrast;
    # the pattern with A and B exchanged reverses it)
    if abs(declared) < 0.2 or recorded / declared > -0.65:
        return
    other = _swapped(pattern)
    pushing = "A" if recorded > 0 else "B"
    moved = float(x[-1] - x[0])
    as_declared = abs(moved) > 5.0 * _noise(x) and (moved > 0) == (pattern.direction == "BA")
    swap = (f"swap the mapping: valve_A = {{ column = \"{columns['B']}\" }} and valve_B = "
            f"{{ column = \"{columns['A']}\" }}")
    head = (f"{src}: experiment.pattern = {pattern.name!r}, but the valve commands open "
            f"{col[pushing]} while the stack pushes (the drive rising): {other}")
    if as_declared:
        raise ExperimentError(f"{head}, while the displacement moves as {pattern.name} does: "
                              f"the valve columns are swapped; {swap}")
    raise ExperimentError(f"{head}, and the displacement moves as {other} does; set "
                          f"experiment.pattern = \"{other}\" (or, if the columns are the "
                          f"wrong way round, {swap})")


def _rig_agrees(meta: dict[str, str], rig_ref: str, rig_name: str, src: Path,
                recording: Path) -> None:
    """The rig a recording's metadata names (``rig``: a CSV's ``# rig:`` line, a TDMS or
    MAT property) against ``experiment.rig`` (``rig_name``: the loaded rig's name). Two
    different built-in rigs are a contradiction and refused; a rig file whose name (or file
    name) is not the stated one is warned of, as the file may be derived from it."""
    from pzh.rig import builtin_rigs

    stated = str(meta.get("rig", "")).strip()
    if not stated:
        return
    builtin = builtin_rigs()
    if rig_ref in builtin:
        if stated == rig_ref:
            return
        if stated in builtin:
            raise ExperimentError(
                f"{src}: experiment.rig = {rig_ref!r}, but the header of {recording.name} "
                f"says rig: {stated}; set experiment.rig = \"{stated}\" if the recording was "
                "made on it, or correct the file's header")
    elif stated in (rig_name, Path(rig_ref).stem, Path(rig_ref).name):
        return
    warnings.warn(f"{src}: experiment.rig = {rig_ref!r}, but the header of {recording.name} "
                  f"says rig: {stated}; check that the recording was made on this rig",
                  stacklevel=3)


def _pattern(name: Any, kind: str, src: Path) -> Pattern | None:
    """``experiment.pattern``, checked against the test's kind."""
    if name is None:
        return None
    try:
        pat = parse_pattern(str(name))
    except PatternError as exc:
        raise ExperimentError(f"{src}: experiment.pattern = {name!r}: {exc}") from None
    if kind == "pumping" and not pat.is_pumping:
        raise ExperimentError(f"{src}: experiment.pattern = {name!r} holds a valve open; a "
                              "pumping test has a pumping pattern (offset25, onset50, their "
                              "-AB forms or duty:...)")
    if kind == "oscillation" and pat.is_pumping:
        raise ExperimentError(f"{src}: experiment.pattern = {name!r} switches the valves; an "
                              "oscillation test is one-sided-A or one-sided-B")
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


def load_experiment(path: str | Path) -> Experiment:
    """Read an experiment description and its CSV, validate, condition and report.

    Fails before anything is simulated, naming the key, line or column at fault.
    """
    src = Path(path)
    spec = read_toml(src, ExperimentError, "experiment description (TOML)")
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
    if ("csv" in exp) == ("file" in exp):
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
        try:  # the file's stated unit where none is declared; both: they must agree
            unit = resolve_unit(recording, str(m["column"]), m.get("unit"), stated.get(role),
                                dim, f"columns.{role}.unit")
        except RecordingError as exc:
            raise ExperimentError(str(exc)) from None
        factor = _unit_factor(unit, dim, f"columns.{role}.unit", src)
        roles[role] = (str(m["column"]), factor, dim, bound)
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
    _rig_agrees(meta, rig, rig_obj.name, src, csv)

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
        if nan.any():
            if gaps == "error":
                i = int(np.flatnonzero(nan)[0])
                raise ExperimentError(
                    f"{csv}, data row {i + 1}, column {roles[role][0]!r}: missing value (NaN "
                    f"or empty), {int(nan.sum())} in all; fill it or set conditioning.gaps = "
                    "\"interpolate\"")
            ok = ~nan
            if ok.sum() < 2:
                raise ExperimentError(f"{csv}, column {roles[role][0]!r}: fewer than two values")
            sig[role] = np.interp(t, t[ok], v[ok])
            report.append(f"{role}: {int(nan.sum())} missing value(s) interpolated")
    for role, v in sig.items():
        bound = roles[role][3]
        big = np.abs(v) > bound
        if big.any():
            i = int(np.flatnonzero(big)[0])
            raise ExperimentError(
                f"{csv}, data row {i + 1}, column {roles[role][0]!r}: {data[roles[role][0]][i]!r}"
                f" is implausible for {role} (|value| > {bound:g} in SI); check the unit "
                f"({cols[role].get('unit')!r}) and the export")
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
    _sample_rate_agrees(t, meta, src, recording)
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
    _time_axis_fits(t, freq, csv, roles["time"][0], cols.get("time", {}).get("unit"))
    if rate_req is not None:
        rate = _q(rate_req, "frequency", "conditioning.resample", src, positive=True)
        need = 8.0 * (t[-1] - t[0]) * rate * (len(sig) + 2)
        if need > MEMORY_BUDGET:
            raise ExperimentError(
                f"{src}: conditioning.resample = {rate_req!r} needs {need / 1e9:.3g} GB for "
                f"{t[-1] - t[0]:.4g} s of {len(sig)} columns (the budget is "
                f"{MEMORY_BUDGET / 1e9:g} GB); give the DAQ's rate, e.g. \"{1 / med:.4g} Hz\"")
        n_new = int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1
        _resample_fits(n_new, float(t[-1] - t[0]), freq, rate, rate_req, med, src)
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
        for v in ("A", "B"):
            try:
                cond.check_command_levels(sig[f"valve_{v}"], hi, lo,
                                          f"{csv}, column {roles[f'valve_{v}'][0]!r}")
            except cond.ConditioningError as exc:
                raise ExperimentError(str(exc)) from None
            windows[v] = schedule_from_commands(t, sig[f"valve_{v}"], hi, lo, deb)
            if kind == "oscillation":  # one-sided: a valve open at the start was open before
                windows[v] = [(-np.inf if a <= t[0] else a, b) for a, b in windows[v]]
        _commands_fit(windows, t, kind, pattern, freq, charge if charge is not None else voltage,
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
    _displacement_fits(sig["displacement"], x_unwrapped, hr, conf.get("vibrometer_half_range"),
                       rig_obj, kind, freq, float(t[-1] - t[0]), csv, roles["displacement"][0],
                       cols["displacement"].get("unit"))
    pressures = {k[len(PRESSURE_PREFIX):]: v for k, v in sig.items()
                 if k.startswith(PRESSURE_PREFIX)}
    commanded = _commanded_drive(spec.get("drive"), freq, src)
    if commanded is not None and commanded.charge_pp is not None:
        report.append(f"amplifier set to a square current of {commanded.charge_pp * 1e3:.4g} "
                      f"mC p-p +- {commanded.tolerance * 100:.3g} % (phase: "
                      f"{commanded.phase})")
    check(ExperimentFile, spec, str(src), ExperimentError)
    warns = _plausibility(rig_obj, t, sig, charge, freq, meta)
    report.extend(f"warning: {w}" for w in warns)
    return Experiment(
        warnings=warns,
        commanded=commanded,
        name=str(exp.get("name", src.stem)), source=src, csv=csv,
        rig=rig, kind=kind, freq=freq,
        pattern=exp.get("pattern"), t=t, displacement=x, charge=charge, voltage=voltage,
        raw={k: v for k, v in sig.items()}, pressures=pressures, valve_windows=windows,
        metadata=meta, report=report, sha256=sha,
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
