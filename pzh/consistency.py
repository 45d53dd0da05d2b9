"""A recording checked against its description, before anything is computed on it.

What a file says about itself must agree with what its experiment description declares, and
both with the drive and the rig: the sample rate its header states against its time column,
the time axis against the drive's period, a resample rate against the drive, the
displacement against the vibrometer's range and the travel the rig's piston can make, the
valve commands against the declared kind and pattern (the windows of each valve in a period,
which valve opens while the stack pushes, a swapped mapping named as such), the
rig its header names against ``experiment.rig``. A contradiction is refused in one line
naming the file, the key and the fix (:class:`pzh.errors.ExperimentError`); a doubt is a
warning. :func:`pzh.io.load_experiment` calls each check where its inputs are known; the
margins are in docs/lab-files.md.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from pzh import conditioning as cond
from pzh.errors import ExperimentError
from pzh.recordings import TIME_FROM_WAVEFORM
from pzh.units import UnitError, parse_quantity
from pzh.valves import Pattern, parse_pattern

FLAT_DISPLACEMENT = 0.1e-6
"""[m] A recorded displacement with a smaller peak-to-peak is refused as flat: the smallest
drive a test uses moves the piston some micrometres (thesis fig. 5.3-5.5: tens of um)."""
SAMPLES_PER_PERIOD = 8
"""The fewest samples a drive period may have on the recorded or resampled time axis: fewer
cannot carry the drive's waveform, and on a recorded axis say a time unit declared wrong."""
EDGE_SAMPLES = 3
EDGE_FRACTION = 0.03
"""The recorded valve commands of a pumping test follow the declared pattern where, at the
best common shift, they disagree with it for at most ``EDGE_SAMPLES`` samples plus
``EDGE_FRACTION`` of a period per edge of the pattern (a period's mean; :func:`pattern_misfit`):
the sampling and a debounce move an edge by a sample or two; offset25's windows are a
quarter period shorter than onset50's, half a period of disagreement over both valves."""
CHARGE_BEYOND = 20.0
"""A drive's charge swing (a period's median peak-to-peak) more than this many times what
the stack holds over its voltage range is refused: a 1000x unit slip (mA data declared A)
gives a thousand, the bundled recordings at most 1.25, and between 2 and this a warning
says to check the unit."""
REACH_MARGIN = 10.0
"""A displacement spanning more than this many times what the recorded charge can move the
piston (:func:`drive_reach`) is refused: the bundled recordings span a third of it at
most, a current in uA declared for mA data (or um data declared mm) a hundred times it or
more."""
MOVE_FLOOR = 3e-3
"""A displacement under this fraction of the recorded charge's free stroke at the piston
(:func:`drive_reach`) is refused: the bundled recordings move 0.18 of it at the least (a
stiff load pumped at 8 Hz), um data declared nm 0.001 at the most."""
UNIT_LADDER = {"current": ("pA", "nA", "uA", "mA", "A", "kA"),
               "charge": ("pC", "nC", "uC", "mC", "C"),
               "voltage": ("uV", "mV", "V", "kV"),
               "length": ("pm", "nm", "um", "mm", "m", "km")}
"""The units a 1000x slip of a declared one is named in (``uA`` for ``mA`` data: ``mA``)."""
KNOWN_PUMPING = ("offset25-BA", "offset25-AB", "onset50-BA", "onset50-AB")
"""The pumping patterns by name (``pzh.valves.PATTERNS``), which recorded commands are
matched against to say what they show."""


def sample_rate_agrees(t: np.ndarray, meta: dict[str, str], src: Path,
                       recording: Path, column: str = "",
                       unit: tuple[Any, float] | None = None) -> None:
    """A sample rate the recording's header states (``sample_rate_Hz``) against the one its
    time column gives as declared (``unit``: the time column's unit and its factor to s):
    more than a factor of 2 apart, either the time column's unit is wrong (ms declared for s
    reads 1000x off) or the header's rate is, and the file is refused with both fixes: the
    time unit that gives the header's rate, and the rate the time column shows."""
    key = next((k for k in ("sample_rate_Hz", "sample_rate") if k in meta), None)
    if key is None or t.size < 3:
        return
    where = "metadata" if recording.suffix.lower() in (".tdms", ".mat") else "header"
    value = str(meta[key]).strip()
    try:
        stated = float(value)  # a bare number is in Hz
    except ValueError:
        try:
            stated = parse_quantity(value, "frequency", key)
        except UnitError as exc:
            raise ExperimentError(
                f"{recording}: {where} {key} = {value!r} cannot be read as a sample rate "
                f"({exc}); write it as a number in Hz (e.g. {key}: 10000) or with a frequency "
                "unit (e.g. 10 kHz), or remove it") from None
    if not math.isfinite(stated) or stated <= 0:
        raise ExperimentError(f"{recording}: {where} {key} = {value!r} is not a positive "
                              f"sample rate; write the rate in Hz (e.g. {key}: 10000) or "
                              "remove it")
    rate = 1.0 / float(np.median(np.diff(t)))
    if stated > 0 and np.isfinite(rate) and not 0.5 < rate / stated < 2.0:
        if column == TIME_FROM_WAVEFORM:
            raise ExperimentError(f"{recording}: the channels' wf_increment gives {rate:.4g} "
                                  f"samples a second, the file's {key} says "
                                  f"{value}; fix the channels' wf_increment "
                                  "(the sample interval in s) or map a time channel as "
                                  "columns.time")
        name, factor = unit if unit is not None else (None, 1.0)
        read = f" read in {name!r}" if isinstance(name, str) and name.strip() else ""
        need = factor * rate / stated  # [s] the unit that gives the header's rate
        match = next((u for u, f in TIME_UNITS.items()
                      if f != factor and 0.5 < need / f < 2.0), None)
        unit_fix = (f"declare columns.time.unit = \"{match}\" if the column is written in "
                    f"{match} (it then reads {rate * factor / TIME_UNITS[match]:.6g} samples a "
                    "second)" if match else
                    "declare the unit the time column is written in as columns.time.unit "
                    f"(a unit of {need:.4g} s would give {stated:.6g} samples a second; no "
                    f"common one does)")
        raise ExperimentError(f"{src}: columns.time.unit: the time column{read} gives "
                              f"{rate:.6g} samples a second, the {where} of {recording.name} "
                              f"says {key} = {value}; if the "
                              f"{where} is wrong, set its {key} to {rate:.6g}; if "
                              f"the unit is, {unit_fix}")


TIME_UNITS = {"ns": 1e-9, "us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}
"""[s] The time units a time column is commonly written in, for the fix of a rate the
header contradicts."""


def time_axis_fits(t: np.ndarray, freq: float | None, recording: Path, column: str,
                    unit: Any) -> None:
    """The recorded time axis against the drive's frequency: a record shorter than one drive
    period (by more than a sample and a half: N samples of one period span N - 1
    intervals), or sampled fewer than :data:`SAMPLES_PER_PERIOD` times a period, cannot be what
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
    if (duration + 1.5 * duration / (t.size - 1)) * freq < 1.0:  # a sample's slack and a half
        raise ExperimentError(
            f"{recording}: {says}: the record holds {duration:.4g} s, less than one period "
            f"({1.0 / freq:.4g} s) of the {freq:g} Hz drive (experiment.frequency); record at "
            f"least one full cycle, or {fix}")


def resample_fits(n: int, duration: float, freq: float | None, rate: float, requested: Any,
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


SPECTRUM_LINE = 10.0
SPECTRUM_SHARE = 0.5
"""The drive's spectrum contradicts the declared frequency where its peak, outside the
declared frequency's bins (5 % of it, or two bins of the record's resolution), is a line
(at least ``SPECTRUM_LINE`` times the spectrum's median, its noise) and the declared
frequency carries under ``SPECTRUM_SHARE`` of it (a square current's 3rd harmonic carries
a third of its fundamental): a drive lost in noise, or a peak at a harmonic beside the
fundamental, says nothing against it."""


def plausibility_warnings(rig: Any, t: np.ndarray, sig: dict[str, np.ndarray],
                  charge: np.ndarray | None, freq: float | None,
                  meta: dict[str, str]) -> list[str]:
    """Warnings (not errors) against the rig (a :class:`pzh.rig.Rig`): a charge swing in a
    period (:func:`_period_span`) beyond twice what the stack holds at the amplifier's
    voltage limit (up to :data:`CHARGE_BEYOND` times, beyond which
    :func:`drive_moves_displacement` refuses it), and a declared frequency that the
    header's ``frequency_Hz`` or the drive's own spectrum contradicts
    (:data:`SPECTRUM_SHARE`)."""
    out = []
    stack = rig.stack
    room = stack.max_voltage - stack.min_voltage
    rated = stack.capacitance * room
    swing = _period_span(t, charge, freq) if charge is not None else 0.0
    if swing > 2 * rated:  # (a period's: a charge that drifts over the record is not off)
        out.append(f"the charge swings {swing * 1e3:.4g} mC a period, {swing / rated:.3g} "
                   f"times what the stack holds over its {room:g} V range "
                   f"({rated * 1e3:.3g} mC): check the current's or charge's unit")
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
            df = f[1]
            near = np.abs(f - freq) <= max(0.05 * freq, 2 * df)  # the resolution's reach
            # mains pickup on the shunt (50/60 Hz and harmonics) is not the drive: its
            # bands are left out unless the declared frequency is in one, and never over
            # the declared frequency's own bins (a band two bins wide on a record of a few
            # cycles reaches from 60 Hz over a drive at 50 Hz)
            for fm in (50.0, 60.0):
                for h in (1, 2, 3):
                    band = np.abs(f - h * fm) <= max(0.02 * h * fm, 2 * df)
                    if abs(h * fm - freq) > 0.05 * freq:
                        spec[band & ~near] = 0.0
            if spec.size > 2:
                i = 1 + int(np.argmax(spec[1:]))
                line = spec[i] >= SPECTRUM_LINE * float(np.median(spec[1:]))
                declared = float(spec[near].max()) if near.any() else 0.0
                if not near[i] and line and declared < SPECTRUM_SHARE * spec[i]:
                    out.append(f"experiment.frequency = {freq:g} Hz but the drive's spectrum "
                               f"peaks at {f[i]:.3g} Hz: check the declared frequency")
    return out


def _period_span(t: np.ndarray, y: np.ndarray, freq: float | None) -> float:
    """A signal's peak-to-peak in a drive period: the median over the record's whole
    periods (the record's own where it holds none, or without a frequency)."""
    cyc = cond._cycle_slices(t, freq) if freq and (t[-1] - t[0]) * freq >= 1.0 else []
    spans = [float(np.ptp(y[c])) for c in cyc if c.stop - c.start > 1]
    return float(np.median(spans)) if spans else float(np.ptp(y))


def drive_reach(t: np.ndarray, x: np.ndarray, q: np.ndarray, rig: Any, kind: str,
                freq: float | None) -> tuple[float, float, float, float] | None:
    """What a recorded drive can move the piston: ``(q_pp, free, reach, moved)``. ``q_pp``
    [C] is the charge's peak-to-peak in a period (:func:`_period_span`); ``free`` [m] the
    stroke that charge gives the piston with the fluid rigid (the stack's free stroke per
    coulomb, ``free_stroke / (capacitance * rated_voltage)``, times the area ratio of
    :func:`travel_bounds`); ``reach`` [m] the most the piston can travel in the record
    (``2 free``, and for a pumping test ``2 free`` a period, over the record's periods and
    one more); ``moved`` the displacement's share of ``free``: its span (a pumping test's
    over its periods) or its peak-to-peak in a period, the larger. None for a rig without a
    pump and a cylinder, or a drive that does not move."""
    bounds = travel_bounds(rig)
    q_pp = _period_span(t, q, freq)
    if bounds is None or not q_pp > 0:
        return None
    st = rig.stack
    free = bounds[0] * q_pp / (st.capacitance * (st.max_voltage - st.min_voltage))
    duration = float(t[-1] - t[0])
    span = float(np.ptp(x))
    if kind == "oscillation":
        reach, per = 2.0 * free, span
    elif freq:
        reach = 2.0 * free * (math.ceil(duration * freq) + 1)
        per = span / max(1.0, duration * freq)
    else:
        reach, per = math.inf, span
    return q_pp, free, reach, max(per, _period_span(t, x, freq)) / free


def _unit_times(unit: Any, dim: str, factor: float) -> str | None:
    """The unit of :data:`UNIT_LADDER` ``factor`` times ``unit`` (``"uA"``, 1000: ``"mA"``)."""
    try:
        target = parse_quantity(f"1 {unit}", dim) * factor
    except UnitError:
        return None
    return next((u for u in UNIT_LADDER[dim]
                 if math.isclose(parse_quantity(f"1 {u}", dim), target, rel_tol=1e-9)), None)


def _slip(ratio: float) -> float:
    """The power of 1000 nearest a ratio, at least 1000 (the likely unit slip)."""
    return 1000.0 ** max(1, round(math.log(ratio) / math.log(1000.0)))


def drive_moves_displacement(t: np.ndarray, x: np.ndarray, q: np.ndarray, rig: Any,
                             kind: str, freq: float | None, recording: Path,
                             drive: tuple[str, str, Any], displacement: tuple[str, Any]
                             ) -> None:
    """The recorded drive (``q``, the charge: integrated from the current, as recorded, or
    the stack voltage times its capacitance) against the stack and the displacement, each
    signal read in its declared unit. ``drive`` is ``(role, column, unit)``,
    ``displacement`` ``(column, unit)``. Refused, naming the column, its unit key and the
    unit 1000 times off that fits:

    - a charge swing beyond :data:`CHARGE_BEYOND` times what the stack holds over its
      voltage range (mA data declared A);
    - a displacement beyond :data:`REACH_MARGIN` times what that charge can move the piston
      (:func:`drive_reach`): the drive's unit is too small where its charge is under a
      hundredth of the stack's (uA declared for mA data), else the displacement's too large;
    - a displacement under :data:`MOVE_FLOOR` of the charge's free stroke at the piston
      (um data declared nm)."""
    got = drive_reach(t, x, q, rig, kind, freq)
    if got is None:
        return
    q_pp, free, reach, moved = got
    role, column, unit = drive
    dim = "voltage" if role == "voltage" else role
    st = rig.stack
    room = st.max_voltage - st.min_voltage
    rated = st.capacitance * room
    span = float(np.ptp(x))
    x_col, x_unit = displacement
    holds = f"the stack holds over its {room:g} V range ({rated * 1e3:.3g} mC)"
    swing = (f"column {column!r} read in {unit!r} gives a charge of {q_pp * 1e3:.4g} mC "
             "peak to peak a period" + (" (times the stack's capacitance)"
                                        if role == "voltage" else ""))
    what = {"current": "current", "charge": "charge", "voltage": "stack voltage"}[role]

    def fix(name: str, u: Any, d: str, factor: float, key: str) -> str:
        right = _unit_times(u, d, factor)
        if right:
            return f"the {name} is likely in {right}: set {key} = \"{right}\""
        return (f"the {name} is likely in a unit {factor:g} times {u!r}: fix {key}")

    if q_pp > CHARGE_BEYOND * rated:
        raise ExperimentError(
            f"{recording}: {swing}, {q_pp / rated:.3g} times what {holds}; "
            + fix(what, unit, dim, 1.0 / _slip(q_pp / rated), f"columns.{role}.unit"))
    moves = (f"the displacement (column {x_col!r} read in {x_unit!r}) spans "
             f"{span * 1e6:.4g} um")
    rigid = (f"{free * 1e6:.3g} um a stroke with the fluid rigid: the stack's free stroke "
             "for that charge times the pump-to-cylinder area ratio")
    if span > REACH_MARGIN * reach:
        if q_pp < rated / 100:
            raise ExperimentError(
                f"{recording}: {swing}, 1/{rated / q_pp:.4g} of what {holds}, yet {moves}, "
                f"{span / reach:.3g} times the most that charge can move the piston in this "
                f"record ({reach * 1e6:.3g} um; {rigid}); "
                + fix(what, unit, dim, _slip(rated / q_pp), f"columns.{role}.unit"))
        raise ExperimentError(
            f"{recording}: {moves}, {span / reach:.3g} times the most the recorded charge can "
            f"move the piston in this record ({reach * 1e6:.3g} um; {rigid}; {swing}); "
            + fix("displacement", x_unit, "length", 1.0 / _slip(span / reach / 0.3),
                  "columns.displacement.unit"))
    if moved < MOVE_FLOOR:
        raise ExperimentError(
            f"{recording}: {moves}, {moved:.2g} of what the recorded charge moves the piston "
            f"({rigid}; {swing}), where a driven piston moves a tenth of it or more; "
            + fix("displacement", x_unit, "length", _slip(0.3 / moved),
                  "columns.displacement.unit"))


STATED_DRIVE_FACTOR = 1.5
"""A ``[drive]`` charge or level more than this factor from the recorded charge's
peak-to-peak in a period is refused as a wrong setting (or a wrong current unit). An
amplifier's lag within its accepted bound (a tenth of the period) rounds the triangle's
corners by 12 % at most; the fit weighs closer disagreements against the stated tolerance
(``pzh.identify.spec.resolve_drive``)."""


def stated_drive_fits(charge_pp: float, key: str, text: Any, t: np.ndarray, q: np.ndarray,
                      freq: float | None, src: Path, drive: tuple[str, str, Any]) -> None:
    """A ``[drive]`` setting (``charge_pp`` [C] peak to peak, stated as ``key`` =
    ``text``) against the charge the recording gives (``q``, integrated from the current or
    recorded; ``drive`` is its ``(role, column, unit)``): more than
    :data:`STATED_DRIVE_FACTOR` apart, one of them is wrong, and the file is refused naming
    the key, both values and the setting the recording shows."""
    q_pp = _period_span(t, q, freq)
    if not q_pp > 0 or 1.0 / STATED_DRIVE_FACTOR <= charge_pp / q_pp <= STATED_DRIVE_FACTOR:
        return
    role, column, unit = drive
    if key == "drive.level" and freq:
        stated = f"a square current of {charge_pp * 2.0 * freq * 1e3:.4g} mA amplitude, " \
                 f"{charge_pp * 1e3:.4g} mC peak to peak at {freq:g} Hz (level / (2 f))"
        shown = f"{key} = \"{q_pp * 2.0 * freq * 1e3:.3g} mA\""
    else:
        stated = f"{charge_pp * 1e3:.4g} mC peak to peak"
        shown = f"{key} = \"{q_pp * 1e3:.3g} mC\""
    how = "integrates to" if role == "current" else "spans"
    raise ExperimentError(
        f"{src}: {key} = {text!r} states {stated}, but column {column!r} (read in {unit!r}) "
        f"{how} {q_pp * 1e3:.4g} mC a period, {max(charge_pp / q_pp, q_pp / charge_pp):.3g} "
        f"times {'less' if q_pp < charge_pp else 'more'}; set {shown} if that is the "
        f"amplifier's setting, or check columns.{role}.unit")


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


def displacement_fits(x_raw: np.ndarray, x: np.ndarray, half_range: float | None,
                       half_text: Any, rig: Any, kind: str, freq: float | None,
                       duration: float, recording: Path, column: str, unit: Any) -> None:
    """The displacement against its instrument and the rig. A recorded signal beyond the
    vibrometer's declared half range (by more than 5 % and five times its noise) cannot have
    come from it. A displacement whose peak-to-peak exceeds what the rig's piston can travel
    (:func:`travel_bounds`; an oscillation test: twice one pump stroke; a pumping test:
    twice one stroke a period, at most 1.1 times the cylinder's travel; plus ten times the
    noise, at most the bound again) is in another unit than declared (um data declared mm
    read 1000 times large). One below :data:`FLAT_DISPLACEMENT` recorded nothing, or is
    declared too small (nm for um)."""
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
    span = float(np.ptp(x))
    if span < FLAT_DISPLACEMENT:
        raise ExperimentError(
            f"{recording}, column {column!r}: the displacement spans {span * 1e9:.3g} nm peak "
            f"to peak read in {unit!r}, less than {FLAT_DISPLACEMENT * 1e9:.0f} nm: a driven "
            "unit moves far more, so the vibrometer recorded nothing (unplugged, or out of "
            "focus) or columns.displacement.unit is declared too small (nm for um); check "
            "the recording and the unit")
    bounds = travel_bounds(rig)
    if bounds is None:
        return
    per_stroke, travel = bounds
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
    if span > limit + min(10.0 * sigma, limit):  # (a noisy signal's margin is capped)
        raise ExperimentError(
            f"{recording}, column {column!r}: the displacement spans {span * 1e3:.4g} mm peak "
            f"to peak read in {unit!r}, beyond what rig {rig.name} can travel in this {kind} "
            f"test ({limit * 1e3:.3g} mm: {why}); check columns.displacement.unit (the numbers "
            "may be in um)" + (", or experiment.kind if it is a pumping test"
                               if kind == "oscillation" else ""))


def shortest_command(pattern: Pattern | None, kind: str) -> tuple[float, str]:
    """The shortest time a valve of a test stays in one state, as a fraction of the period,
    and what it is: the shortest open window or closed gap of a pumping pattern (a quarter
    period for offset25), a quarter period for a pumping test without a pattern (offset25's
    windows, the shortest of the known patterns), a period for an oscillation test (its
    valves are held)."""
    if kind == "oscillation":
        return 1.0, "a period (the valves are held)"
    if pattern is None or not pattern.is_pumping:
        return 0.25, "a quarter period (offset25's windows)"
    best = (1.0, "")
    for v in ("A", "B"):
        wins = sorted(pattern.windows.get(v, ()))
        for i, (a, b) in enumerate(wins):
            nxt = wins[(i + 1) % len(wins)][0] + (1.0 if i + 1 == len(wins) else 0.0)
            best = min(best, (b - a, f"valve {v}'s open window of {pattern.name}"),
                       (nxt - b, f"valve {v}'s closed gap of {pattern.name}"))
    return best


def debounce_fits(debounce: float, text: Any, pattern: Pattern | None, kind: str,
                  freq: float | None, src: Path) -> None:
    """``conditioning.debounce`` against the commands it cleans: windows and gaps shorter
    than the debounce are dropped as chatter, so one of at least half the test's shortest
    command state (:func:`shortest_command`, in the drive's period) would drop real windows
    and show the valves held. It is refused naming the key and the period (the default,
    2 ms, as such: for a pumping test above 62 Hz; an oscillation test, whose valves are
    held, is checked only against a debounce it states)."""
    if not freq or (kind == "oscillation" and text is None):  # (held valves: no windows)
        return
    frac, what = shortest_command(pattern, kind)
    period = 1.0 / freq
    limit = 0.5 * frac * period
    if debounce < limit:
        return
    key = (f"conditioning.debounce = {text!r}" if text is not None else
           f"conditioning.debounce (the default, {debounce * 1e3:g} ms)")
    raise ExperimentError(
        f"{src}: {key} is at least half the shortest command state, {what}: "
        f"{frac * period * 1e3:.4g} ms of the {period * 1e3:.4g} ms period of the {freq:g} Hz "
        "drive; commands shorter than the debounce are dropped as chatter"
        + (", and the valves would read as held" if kind == "pumping" else "")
        + f"; give a debounce under {limit * 1e3:.3g} ms, e.g. "
        f"\"{_round_down(min(2e-3, 0.25 * limit)) * 1e3:g} ms\"")


def _round_down(v: float) -> float:
    """``v`` rounded down to one significant digit."""
    e = math.floor(math.log10(v))
    return math.floor(v / 10.0**e) * 10.0**e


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


def _open_at(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    """Where a valve is commanded open at the samples ``t``, from its windows (sorted)."""
    out = np.zeros(t.size, dtype=bool)
    if not windows:
        return out
    a = np.array([w[0] for w in windows])
    b = np.array([w[1] for w in windows])
    i = np.searchsorted(a, t, side="right") - 1
    inside = i >= 0
    out[inside] = t[inside] < b[i[inside]]
    return out


def _pattern_open(t: np.ndarray, pattern: Pattern, valve: str, shift: float,
                  period: float) -> np.ndarray:
    """Where ``pattern`` commands ``valve`` open at the samples ``t``, its period starting at
    ``shift``."""
    phase = ((t - shift) / period) % 1.0
    out = np.zeros(t.size, dtype=bool)
    for a, b in pattern.windows.get(valve, ()):
        out |= ((phase - a) % 1.0) < (b - a)
    return out


def pattern_misfit(windows: dict[str, list[tuple[float, float]]], t: np.ndarray,
                   pattern: Pattern, period: float) -> tuple[float, float]:
    """How far recorded command windows are from a pattern's: the fraction of the record
    (the time per period, in periods) in which they and the pattern, at the common shift
    that fits best, command a valve differently, summed over both valves; and that shift
    [s]. The best shift puts one recorded edge on the pattern's edge of the same valve and
    kind (opening or closing): the edges of the first two periods are tried. A window
    ``x`` of a period too long or too short disagrees for ``x``, one shifted by ``x`` (against
    the other valve's) for ``2 x``."""
    t0, t1 = float(t[0]), float(t[-1])
    step = float(np.median(np.diff(t)))
    recorded = {v: _open_at(t, windows.get(v, [])) for v in ("A", "B")}
    shifts = []
    for v in ("A", "B"):
        for k in (0, 1):  # openings, closings
            phases = [w[k] for w in pattern.windows.get(v, ())]
            edges = [w[k] for w in windows.get(v, [])
                     if np.isfinite(w[k]) and t0 + 0.5 * step < w[k] < min(t1, t0 + 2 * period)]
            shifts += [e - ph * period for e in edges for ph in phases]
    best = (math.inf, 0.0)
    for shift in shifts or [t0]:
        d = sum(float(np.mean(recorded[v] != _pattern_open(t, pattern, v, shift, period)))
                for v in ("A", "B"))
        best = min(best, (d, shift))
    return best


def _windows_text(pattern: Pattern) -> str:
    """``B over 0.2-0.45 and A over 0.7-0.95 of the period``: a pattern's windows."""
    parts = [f"{v} over " + " and ".join(f"{a:g}-{b:g}" for a, b in pattern.windows[v])
             for v in ("B", "A") if pattern.windows.get(v)]
    return " and ".join(parts) + " of the period"


def _commands_text(windows: dict[str, list[tuple[float, float]]], t: np.ndarray,
                   period: float, col: dict[str, str]) -> str:
    """What recorded commands do in a period: each valve's open fraction, and how long
    after B's opening A's comes."""
    duty = {v: float(np.mean(_open_at(t, windows[v]))) for v in ("A", "B")}
    text = (f"hold {col['B']} open {100 * duty['B']:.0f} % of each period and {col['A']} "
            f"{100 * duty['A']:.0f} %")
    opens = {v: [a for a, _ in windows[v] if np.isfinite(a) and a > t[0]] for v in ("A", "B")}
    lags = [((a - max(b for b in opens["B"] if b <= a)) / period) % 1.0
            for a in opens["A"] if any(b <= a for b in opens["B"])]
    if lags:
        text += f", A opening {float(np.median(lags)):.2f} of a period after B"
    return text


def commands_follow_pattern(windows: dict[str, list[tuple[float, float]]], t: np.ndarray,
                            pattern: Pattern, freq: float, recorded_contrast: float | None,
                            col: dict[str, str], src: Path) -> None:
    """The recorded command windows of a pumping test against the declared pattern's: the
    time each valve is open in a period and where its window lies against the other's
    (:func:`pattern_misfit`, within :data:`EDGE_SAMPLES` samples plus :data:`EDGE_FRACTION`
    of a period per edge). Which valve opens while the stack pushes is left to the push
    contrast (:func:`commands_fit`): a pattern and its A-B exchange have one shape. A clear
    mismatch is refused with what the commands show: the known pattern they follow
    (:data:`KNOWN_PUMPING`, its direction from the drive's push contrast where there is a
    drive), or their open fractions; commands that repeat at another frequency than
    ``experiment.frequency`` are refused as such."""
    period = 1.0 / freq
    step = float(np.median(np.diff(t)))

    def fits(p: Pattern) -> bool:
        allowed = sum(2 * len(w) for w in p.windows.values()) * \
            (EDGE_SAMPLES * step / period + EDGE_FRACTION)
        return pattern_misfit(windows, t, p, period)[0] <= allowed

    if not any(pattern.windows.values()) or fits(pattern):
        return
    check = ("or check the valve columns ([columns] valve_A and valve_B) and "
             "conditioning.open_level and closed_level")
    if all(len(pattern.windows.get(v, ())) == 1 for v in ("A", "B")):
        # one window a period: the openings of a valve repeat at the drive's period
        gaps = [g for v in ("A", "B")
                for g in np.diff([a for a, _ in windows[v] if np.isfinite(a)])]
        if gaps:
            repeat = float(np.median(gaps))
            if abs(repeat * freq - 1.0) > 0.05:
                raise ExperimentError(
                    f"{src}: experiment.frequency = {freq:g} Hz, but the valve commands repeat "
                    f"every {repeat:.4g} s ({1.0 / repeat:.4g} Hz); set experiment.frequency "
                    f"= \"{1.0 / repeat:.4g} Hz\" if that was the drive, {check}")
    shapes = [n for n in KNOWN_PUMPING if fits(parse_pattern(n))]
    if recorded_contrast is not None and len(shapes) > 1:
        ideal = np.linspace(0.0, 1.0, 2001)
        tri = cond.triangle(ideal)
        same = [n for n in shapes if _push_contrast(
            {v: list(w) for v, w in parse_pattern(n).windows.items()}, ideal, tri, 1.0)
            * recorded_contrast > 0]
        shapes = same or shapes
    head = (f"{src}: experiment.pattern = {pattern.name!r} opens {_windows_text(pattern)}, "
            f"but the valve commands {_commands_text(windows, t, period, col)}")
    if len(shapes) == 1:
        raise ExperimentError(f"{head}: {shapes[0]}; set experiment.pattern = "
                              f"\"{shapes[0]}\", {check}")
    if shapes:
        raise ExperimentError(f"{head}: {' or '.join(shapes)}; set experiment.pattern to the "
                              f"one run, {check}")
    raise ExperimentError(f"{head}, none of {', '.join(KNOWN_PUMPING)}; set experiment.pattern "
                          "to the windows they follow in the drive's period (the stack "
                          "pushing over 0-0.5), e.g. \"duty:B=0.2-0.45,A=0.7-0.95\", " + check)


def commands_fit(windows: dict[str, list[tuple[float, float]]], t: np.ndarray, kind: str,
                  pattern: Pattern | None, freq: float | None, drive: np.ndarray | None,
                  x: np.ndarray, columns: dict[str, str], src: Path) -> None:
    """The recorded valve commands (thresholded) against the declared kind and pattern: an
    oscillation test holds the pattern's valve open and the other closed, a pumping test
    switches both, its valves' windows have the pattern's lengths and places against each
    other (:func:`commands_follow_pattern`), and the valve open while the stack pushes (the
    drive rising) is the one the pattern opens then (B for an -BA pattern). A
    contradiction is refused with what the commands show; valve columns mapped the wrong
    way round show the pattern with A and B exchanged, and where the displacement moves as
    the declared pattern would, that is named as the cause."""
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
    if pattern is None or not freq:
        return
    recorded = _push_contrast(windows, t, drive, 1.0 / freq) if drive is not None else None
    commands_follow_pattern(windows, t, pattern, freq, recorded, col, src)
    if recorded is None:
        return
    period = np.linspace(0.0, 1.0, 2001)
    ideal = cond.triangle(period)
    declared = _push_contrast({v: list(w) for v, w in pattern.windows.items()}, period, ideal,
                              1.0)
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


def rig_agrees(meta: dict[str, str], rig_ref: str, rig_name: str, src: Path,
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
