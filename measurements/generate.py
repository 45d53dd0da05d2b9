"""Regenerate the bundled synthetic datasets: python measurements/generate.py

Every file is written by pzh.synth with the truth in its .truth.json sidecar; this script
is the command recorded there. Two units, both the default rig (nasser2000-double-ended):

- stiff/   : the rig as printed (0.001 % air, 2x in pipe A as in app. D), t_tr = 0.05 s
- caseII/  : an uneven air distribution like the thesis's case II (fig. 5.65): 0.9 % air,
             2.25 % in pipe A, t_tr = 0.05 s

Tests: oscillation with valve B open and with valve A open at 10, 30, 50, 70, 90 Hz
(10 cycles at 10 kHz); pumping onset50 and offset25 in both directions at 1-9 Hz (3 cycles
at 2 kHz).

- lab/     : recorded the way the thesis's DAQ did (sec. 5.4.1, fig. 5.3-5.4): shunt current
             with 450 mA rms of noise at 10 kHz and a 15 mA offset, 0.3 um of vibrometer
             noise; uneven air (pump, valves, connectors 0.4 %, pipe B 0.3 %, cylinder
             0.2 %, pipe A 0.6 %), viscosity 0.19 Pa s, t_tr = 0.03 s; a 6.0 mC p-p drive,
             within the stack's -20 to 150 V at every test (fig. 2.13); made on a network
             with twice the lumps by IDAS at rtol 1e-7 (not the model a fit uses). Tests:
             one-sided B at 10 Hz (10 cycles) and 50 Hz (20), one-sided A at 50 Hz (20),
             offset25 BA and AB at 3 Hz and onset50 BA at 5 Hz (6 cycles each).
- lab-amplifier/ : the lab set's unit and tests recorded through a real amplifier: the
             stack's current follows the square command through a first-order lag of 0.2 ms,
             and the shunt picks up 50 Hz mains (80 mA, with a 2nd and 3rd harmonic of 20 %
             and 10 %: 50 Hz is the 5th harmonic of the 10 Hz test); 500 mA rms of shunt
             noise, otherwise as lab/ (seeds 3000-3005).
- formats/ : one recording (one-sided B at 50 Hz, 5 cycles, the lab set's current noise) as
             CSV, LabVIEW TDMS and MATLAB MAT, each with its description: how a TDMS or
             MAT recording is described.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

from pzh.synth import SynthSettings, synthesize

warnings.filterwarnings("ignore", message=".*vapour pressure.*")
HERE = Path(__file__).resolve().parent
CASES = {
    "stiff": {},
    "caseII": {"air.pump": 0.009, "air.valves": 0.009, "air.connectors": 0.009,
               "air.pipe_B": 0.009, "air.cylinder": 0.009, "air.pipe_A": 0.0225},
}


LAB = {"fluid.viscosity": 0.19, "air.pump": 0.004, "air.valves": 0.004,
       "air.connectors": 0.004, "air.pipe_B": 0.003, "air.cylinder": 0.002,
       "air.pipe_A": 0.006}
LAB_CHARGE = 6.0e-3
"""The lab sets' drive, peak to peak [C]: inside the stack's -20 to 150 V (thesis fig. 2.13)
at every test's load (6.5 mC, the thesis's level, spans 173 V at 50 Hz)."""
LAB_TESTS = [("osc-B-10Hz", "one-sided-B", 10.0, 10), ("osc-B-50Hz", "one-sided-B", 50.0, 20),
             ("osc-A-50Hz", "one-sided-A", 50.0, 20),
             ("offset25-BA-3Hz", "offset25-BA", 3.0, 6), ("offset25-AB-3Hz", "offset25-AB", 3.0, 6),
             ("onset50-BA-5Hz", "onset50-BA", 5.0, 6)]


def _lab_tests(folder: str, seed: int, **amplifier) -> None:
    """The lab set's unit and tests, recorded into ``folder`` with seeds from ``seed``."""
    noise = amplifier.pop("current_noise", 0.45)
    for k, (name, pattern, f, cycles) in enumerate(LAB_TESTS):
        synthesize(HERE / folder, name, pattern=pattern, freq=f, cycles=cycles,
                   amplitude=LAB_CHARGE, transition_time=0.03, params=LAB,
                   settings=SynthSettings(
                       rate=10e3, current_noise=noise, current_offset=0.015,
                       displacement_noise_abs=0.3e-6, lump_factor=2, seed=seed + k,
                       **amplifier),
                   command=f"python measurements/generate.py {folder}  # {name}")
        print(folder, name)


def lab() -> None:
    """The lab-like set: thesis-like current noise, a finer network than the fit's."""
    _lab_tests("lab", 1000)


def lab_amplifier() -> None:
    """The lab set through an amplifier with a lag and mains pickup."""
    _lab_tests("lab-amplifier", 3000, current_noise=0.5, amplifier_time_constant=0.2e-3,
               mains_frequency=50.0, mains_amplitude=0.08)


def formats() -> None:
    """One recording in every format pzh reads, from one seed (the same signals)."""
    for fmt in ("csv", "tdms", "mat"):
        synthesize(HERE / "formats" / fmt, "osc-B-50Hz", pattern="one-sided-B", freq=50.0,
                   cycles=5, settings=SynthSettings(rate=10e3, current_noise=0.45,
                                                    displacement_noise=0.005, seed=7),
                   file_format=fmt,
                   command=f"python measurements/generate.py formats  # {fmt}")
        print("formats", fmt)


def main() -> None:
    only = sys.argv[1:]
    if not only or "lab" in only:
        lab()
    if not only or "lab-amplifier" in only:
        lab_amplifier()
    if not only or "formats" in only:
        formats()
    seed = 0
    for case, params in CASES.items():
        if only and case not in only:
            continue
        out = HERE / case
        for valve in ("B", "A"):
            for f in (10, 30, 50, 70, 90):
                seed += 1
                name = f"osc-{valve}-{f}Hz"
                synthesize(out, name, pattern=f"one-sided-{valve}", freq=float(f), cycles=10,
                           params=params, settings=SynthSettings(rate=10e3, seed=seed),
                           command=f"python measurements/generate.py {case}  # {name}")
                print(case, name)
        for pat in ("onset50-BA", "onset50-AB", "offset25-BA", "offset25-AB"):
            for f in range(1, 10):
                seed += 1
                name = f"{pat}-{f}Hz"
                synthesize(out, name, pattern=pat, freq=float(f), cycles=3,
                           transition_time=0.05, params=params,
                           settings=SynthSettings(rate=2e3, seed=seed),
                           command=f"python measurements/generate.py {case}  # {name}")
                print(case, name)


if __name__ == "__main__":
    main()
