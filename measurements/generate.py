"""Regenerate the bundled synthetic datasets: python measurements/generate.py

Every file is written by pzh.synth with the truth in its .truth.json sidecar; this script
is the command recorded there. Two units, both the default rig (nasser2000-double-ended):

- stiff/   : the rig as printed (0.001 % air, 2x in pipe A as in app. D), t_tr = 0.05 s
- caseII/  : an uneven air distribution like the thesis's case II (fig. 5.65): 0.9 % air,
             2.25 % in pipe A, t_tr = 0.05 s

Tests: oscillation with valve B open and with valve A open at 10, 30, 50, 70, 90 Hz
(10 cycles at 10 kHz); pumping onset50 and offset25 in both directions at 1-9 Hz (3 cycles
at 2 kHz).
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


def main() -> None:
    only = sys.argv[1:]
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
