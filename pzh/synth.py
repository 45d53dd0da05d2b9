"""Synthetic lab files from the model, with stated true parameters (``pzh synth``).

What a data acquisition would have written while the simulated unit ran: a shunt current
with noise and an offset (the square wave under the triangular charge, through the
amplifier's first-order lag where one is set, with mains pickup where set), the valve
command voltages (+6 V open, -1.5 V closed), a vibrometer displacement with noise, range wrap
and quantisation. Each CSV gets an experiment description (TOML) and a sidecar (JSON) with the
true parameters, the settings and the command that made it, so every file can be made again.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from pzh import __version__
from pzh.drives import AmplifierDrive, Drive, triangular_charge
from pzh.errors import InputError
from pzh.files import write_text
from pzh.io import experiment_csv_text
from pzh.model import ModelOptions, build_model
from pzh.recordings import write_mat, write_tdms
from pzh.rig import builtin_rigs, load_rig, rig_reference
from pzh.simulate import SolverOptions, simulate
from pzh.valves import make_schedule

REFERENCE = SolverOptions(method="idas", rtol=1e-7, atol=1e-6, max_order=5)
"""The integrator of data made on a finer network: 100-1000 times tighter than a fit's."""


FORMATS = ("csv", "tdms", "mat")
"""The recording formats ``pzh synth --format`` writes."""


@dataclass(frozen=True)
class SynthSettings:
    """How the synthetic DAQ records (SI units)."""

    rate: float = 10e3  # sample rate [Hz], rounded so a period holds an even number of samples
    current_noise: float = 0.01  # standard deviation of the shunt current noise [A]
    current_offset: float = 0.015  # [A]
    displacement_noise: float = 0.01  # standard deviation, as a fraction of the trace's range
    displacement_noise_abs: float | None = None  # [m]; replaces the relative one when given
    vibrometer_half_range: float = 2500e-6  # [m]; output wraps outside +-this
    adc_bits: int = 16  # over +-half range (displacement) and +-5 A (current)
    valve_noise: float = 0.05  # [V]
    voltage_noise: float | None = None
    """Standard deviation of the recorded stack voltage's noise [V]; when given, the stack
    voltage is written as a column (``stack_V``, 16 bits over +-250 V) beside the current."""
    seed: int = 0
    commanded_tolerance: float | None = None
    """Write the amplifier's setting into the description (``[drive]``: the true charge,
    this relative tolerance), as a lab that notes it would."""
    lump_factor: int = 1
    """Lumps per segment times the rig's: above 1 the data come from a finer network than
    the one a fit uses (a different discretisation of the same rig), integrated by IDAS at
    tight tolerances, so that a fit is judged on data its own model did not make."""
    amplifier_time_constant: float = 0.0
    """The current amplifier's first-order lag [s]: the stack's current follows the square
    command through it (the charge's corners rounded, the charge delayed by it)."""
    mains_frequency: float = 50.0  # [Hz]
    mains_amplitude: float = 0.0
    """Amplitude [A] of the mains pickup on the recorded current (the shunt's leads, not the
    stack): its fundamental; ``mains_harmonics`` scales the harmonics, random phases."""
    mains_harmonics: tuple[float, ...] = (1.0, 0.2, 0.1)
    settle_cycles: int = 0
    """Cycles the unit runs before the recording starts (0: recorded from rest). The
    recording then starts at a period's start with the piston where those cycles took it,
    which the description states (``start_position``)."""


@dataclass(frozen=True)
class Truth:
    """What the unit did (before recording): the drive on the DAQ's samples and its own
    grid, and the simulated run."""

    t: np.ndarray  # the DAQ's sample instants [s]
    drive: Drive  # the charge the stack received (its grid holds t)
    current: np.ndarray  # the stack's current at t [A]
    result: object  # SimResult
    schedule: object  # ValveSchedule
    air_law: str
    params: dict[str, float]


def daq_points_per_cycle(rate: float, freq: float) -> int:
    """The drive's grid points per cycle for a DAQ sampling at ``rate`` [Hz]: even, >= 4."""
    return max(4, int(round(rate / freq / 2.0)) * 2)


def simulate_truth(rig: str = "nasser2000-double-ended", pattern: str = "one-sided-B",
                   freq: float = 50.0, cycles: float = 5, amplitude: float = 6.5e-3,
                   transition_time: float | None = None,
                   rig_overrides: dict[str, str] | None = None,
                   params: dict[str, float] | None = None,
                   settings: SynthSettings | None = None) -> Truth:
    """The run a recording is made from (:func:`synthesize`), for recording it more than once
    with other noise (the settings' rate, network and amplifier lag decide it)."""
    s = settings or SynthSettings()
    r = load_rig(rig, rig_overrides)
    cycles = cycles + s.settle_cycles  # the settling ones are cut off below
    schedule = make_schedule(pattern, r, freq, cycles / freq, transition_time)
    model = build_model(r, ModelOptions(pumping=schedule.is_pumping,
                                        lump_factor=s.lump_factor))
    ppc = daq_points_per_cycle(s.rate, freq)
    ideal = triangular_charge(freq, amplitude, cycles=cycles, points_per_cycle=ppc)
    t = ideal.t  # the DAQ samples (a subset of the drive's grid)
    if s.amplifier_time_constant > 0:
        amp = AmplifierDrive(freq, amplitude, 0.0, s.amplifier_time_constant)
        knots = amp.knots(t)
        drive = Drive(t=knots, w=amp.charge(knots), kind="charge", freq=freq,
                      label=f"square current through a {s.amplifier_time_constant * 1e3:g} ms "
                            f"lag, {amplitude * 1e3:.3g} mC p-p at {freq:g} Hz")
        h = 1e-3 / s.rate
        current = (amp.charge(t + h) - amp.charge(t - h)) / (2 * h)  # instantaneous
    else:
        drive = ideal
        # current at each sample instant: the drive's rate, and at a step (the drive's
        # corners fall on samples) the mean of the rates before and after it, as a sampled
        # step is. Taking the rate of the interval after the sample instead would make the
        # trapezoidal integration of the DAQ's current lose I dt of charge at every corner,
        # a drive error of 0.3-0.5 % of the stroke that the fit would absorb into the air.
        rr = np.asarray(drive.rate, dtype=float)
        current = np.concatenate([[rr[0]], 0.5 * (rr[:-1] + rr[1:]), [rr[-1]]])
    res = simulate(model, drive, valves=schedule, params=params,
                   solver=REFERENCE if s.lump_factor > 1 else None)
    if s.settle_cycles:
        t, current, res, schedule, drive = _after_settling(
            t, current, res, schedule, drive, s.settle_cycles / freq)
    return Truth(t=t, drive=drive, current=current, result=res, schedule=schedule,
                 air_law=model.air_law,
                 params=dict(zip(model.p_names, map(float, model.params(params)), strict=True)))


def _after_settling(t, current, res, schedule, drive, t_cut: float):
    """The run from ``t_cut`` on (a period's start), its clock restarted there."""
    keep = t >= t_cut - 1e-12
    rk = res.t >= t_cut - 1e-12
    res = replace(res, t=res.t[rk] - t_cut, y=res.y[:, rk], x=res.x[:, rk], z=res.z[:, rk])
    dk = drive.t >= t_cut - 1e-12
    drive = replace(drive, t=drive.t[dk] - t_cut, w=drive.w[dk])
    windows = {v: [(a - t_cut, b - t_cut) for a, b in w if b > t_cut]
               for v, w in schedule.windows.items()}
    return t[keep] - t_cut, current[keep], res, replace(schedule, windows=windows), drive


def synthesize(
    out_dir: str | Path,
    name: str,
    rig: str = "nasser2000-double-ended",
    pattern: str = "one-sided-B",
    freq: float = 50.0,
    cycles: float = 5,
    amplitude: float = 6.5e-3,
    transition_time: float | None = None,
    rig_overrides: dict[str, str] | None = None,
    params: dict[str, float] | None = None,
    settings: SynthSettings | None = None,
    command: str | None = None,
    file_format: str = "csv",
    truth: Truth | None = None,
) -> dict[str, Path]:
    """Simulate, record like a DAQ and write the recording (``NAME.csv``, or ``NAME.tdms``
    as LabVIEW writes it, or ``NAME.mat`` as MATLAB does: ``file_format``), its description
    ``NAME.toml`` and ``NAME.truth.json``. ``truth`` is the run to record, made by
    :func:`simulate_truth` with the same arguments (else it is simulated here)."""
    if file_format not in FORMATS:
        raise InputError(f"format {file_format!r}: use one of {', '.join(FORMATS)}")
    s = settings or SynthSettings()
    out = Path(out_dir)  # made when the files are written (a refused run leaves no folder)
    ref = rig_reference(rig, None)  # a rig file: named relative to the experiment file
    rig_entry = ref if ref in builtin_rigs() else \
        Path(os.path.relpath(ref, out.resolve())).as_posix()
    truth = truth or simulate_truth(rig, pattern, freq, cycles, amplitude, transition_time,
                                    rig_overrides, params, s)
    schedule, res, t = truth.schedule, truth.result, truth.t
    rng = np.random.default_rng(s.seed)
    lsb_i = 10.0 / 2**s.adc_bits
    i_meas = truth.current + s.current_offset + rng.normal(0.0, s.current_noise, t.size)
    # displacement: noise, wrap, quantisation
    x_true = np.interp(t, res.t, res.xc_um) * 1e-6
    sigma_x = s.displacement_noise_abs if s.displacement_noise_abs is not None else \
        s.displacement_noise * max(np.ptp(x_true), 1e-9)
    x = x_true + rng.normal(0.0, sigma_x, t.size)
    hr = s.vibrometer_half_range
    x = (x + hr) % (2 * hr) - hr
    lsb_x = 2 * hr / 2**s.adc_bits
    x = np.round(x / lsb_x) * lsb_x
    # valve commands
    # valve commands: a controller's edges on the drive's clock; a sample that falls on an
    # edge reads the middle level (as a DAQ's input settles through it), so the edge is
    # read back at that sample, not half a sample early
    cmd = {}
    eps = 1e-9 * float(t[1] - t[0])
    for v in ("A", "B"):
        on = np.zeros(t.size)
        if v in schedule.fixed:
            on[:] = 1.0 if schedule.fixed[v] > 0 else 0.0
        for a, b in schedule.windows.get(v, []):
            inside = (t > a + eps) & (t < b - eps)
            edge = (np.abs(t - a) <= eps) | (np.abs(t - b) <= eps)
            on = np.maximum(on, np.where(inside, 1.0, np.where(edge, 0.5, 0.0)))
        cmd[v] = -1.5 + 7.5 * on + rng.normal(0.0, s.valve_noise, t.size)
    if s.mains_amplitude > 0:  # drawn last: the other signals keep their noise
        for h, rel in enumerate(s.mains_harmonics, start=1):
            i_meas = i_meas + s.mains_amplitude * rel * np.cos(
                2 * np.pi * h * s.mains_frequency * t + rng.uniform(0, 2 * np.pi))
    i_meas = np.round(i_meas / lsb_i) * lsb_i

    rate = 1.0 / (t[1] - t[0])
    meta = {"generator": f"pzh {__version__} synth", "synthetic": "yes",
            "rig": rig, "pattern": pattern, "frequency_Hz": f"{freq:g}",
            "sample_rate_Hz": f"{rate:.6g}"}
    columns = {"time_s": t, "current_mA": i_meas * 1e3, "valve_A_V": cmd["A"],
               "valve_B_V": cmd["B"], "x_um": x * 1e6}
    if s.voltage_noise is not None:
        lsb_v = 500.0 / 2**s.adc_bits
        v = np.interp(t, res.t, res["voltage_V"]) + rng.normal(0.0, s.voltage_noise, t.size)
        columns["stack_V"] = np.round(v / lsb_v) * lsb_v
    kind = "pumping" if schedule.is_pumping else "oscillation"
    voltage_line = ('voltage = { column = "stack_V", unit = "V" }\n'
                    if s.voltage_noise is not None else "")
    time_line = ("\n# time: the channels' waveform time base (wf_increment)"
                 if file_format == "tdms" else '\ntime = { column = "time_s", unit = "s" }')
    steady_lines = (f'\nstart_position = "{res.xc_um[0]:.6g} um"  # after {s.settle_cycles} '
                    'cycles from rest' if s.settle_cycles else "")
    toml = f'''# Synthetic experiment written by pzh synth; the truth is in {name}.truth.json
[experiment]
name = "{name}"
{"csv" if file_format == "csv" else "file"} = "{name}.{file_format}"
rig = "{rig_entry}"
kind = "{kind}"
pattern = "{pattern}"
frequency = "{freq:g} Hz"{steady_lines}

[columns]{time_line}
current = {{ column = "current_mA", unit = "mA" }}
valve_A = {{ column = "valve_A_V", unit = "V" }}
valve_B = {{ column = "valve_B_V", unit = "V" }}
displacement = {{ column = "x_um", unit = "um" }}
{voltage_line}
[conditioning]
vibrometer_half_range = "{hr * 1e6:g} um"
'''
    if s.commanded_tolerance is not None:
        toml += (f'\n[drive]                  # what the amplifier was set to\n'
                 f'waveform = "square-current"\ncharge = "{amplitude * 1e3:g} mC"\n'
                 f'tolerance = "{s.commanded_tolerance * 100:g} %"\n')
    truth = {
        "synthetic": True,
        "pzh_version": __version__,
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "rig": rig, "rig_overrides": rig_overrides or {},
        "pattern": pattern, "frequency_hz": freq, "cycles": cycles,
        "amplitude_C": amplitude,
        "transition_time_s": schedule.times["A"].opening,
        "air_law": truth.air_law,
        "params": truth.params,
        "settings": asdict(s), "sample_rate_hz": rate,
        "displacement_noise_m": float(sigma_x),
    }
    paths = {file_format: out / f"{name}.{file_format}", "toml": out / f"{name}.toml",
             "truth": out / f"{name}.truth.json"}
    if file_format == "csv":
        write_text(paths["csv"], experiment_csv_text(columns, meta, float_format="%.8g"))
    elif file_format == "tdms":
        units = {k: k.rsplit("_", 1)[1] for k in columns if "_" in k}
        write_tdms(paths["tdms"], {k: v for k, v in columns.items() if k != "time_s"},
                   units, rate, meta)
    else:
        write_mat(paths["mat"], columns, meta)
    write_text(paths["toml"], toml)
    write_text(paths["truth"], json.dumps(truth, indent=2) + "\n")
    return paths
