"""How often a low-frequency pumping test's fit holds the truth: python
docs/scripts/phase_coverage.py [--seeds 50] [--out DIR] [--fit-only] (docs/identification.md).

The design, fixed before the first run: offset25 BA at 4 Hz, 6 cycles at 10 kHz, an ideal
square-current amplifier, 600 mA rms of shunt noise and a 15 mA offset, 0.3 um of vibrometer
noise; the run made once on a network twice as fine as the fit's (IDAS at rtol 1e-7; truth:
viscosity 0.08 Pa s, t_tr = 0.045 s, air 0.9 % in pipe A, 0.4 % in pipe B, 0.3 % in the
cylinder, 0.5 % elsewhere) and recorded with seeds 5000, 5001, ...; the fit frees the
transition time and the viscosity (started at 0.06 s and 0.15 Pa s), holds the air at its
truth and takes the drive the default way (``drive = "auto"``). Each seed's row says whether
the transition time's 95 % interval holds the truth; the last line the share that does,
with the binomial 95 % range of a calibrated interval. ``--fit-only`` fits recordings
already made (so another version of pzh can be judged on the same files).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")

TRUTH = {"fluid.viscosity": 0.08, "air.pump": 0.005, "air.valves": 0.005,
         "air.connectors": 0.005, "air.pipe_A": 0.009, "air.pipe_B": 0.004,
         "air.cylinder": 0.003}
T_TR = 0.045
FREQ, CYCLES, NOISE = 4.0, 6, 0.6

SPEC = """[fit]
name = "{name}"
rig = "nasser2000-double-ended"

[[experiments]]
file = "{name}.toml"
points_per_cycle = 60

[parameters]
"valves.transition_time" = {{ guess = 0.06, min = 0.002, max = 0.09 }}
"fluid.viscosity" = {{ guess = 0.15, min = 0.005, max = 2.0 }}

[fixed]
{fixed}

[solver]
max_nfev = 20
"""


def make(out: Path, seeds: list[int], lump_factor: int = 2) -> None:
    """The recordings of ``seeds`` from one run (made if missing), and a spec beside each."""
    from pzh.synth import SynthSettings, simulate_truth, synthesize

    out.mkdir(parents=True, exist_ok=True)
    truth = None
    for seed in seeds:
        name = f"s{seed}"
        s = SynthSettings(rate=10e3, current_noise=NOISE, current_offset=0.015,
                          displacement_noise_abs=0.3e-6, lump_factor=lump_factor, seed=seed)
        if not (out / f"{name}.toml").exists():
            truth = truth or simulate_truth(pattern="offset25-BA", freq=FREQ, cycles=CYCLES,
                                            transition_time=T_TR, params=TRUTH, settings=s)
            synthesize(out, name, pattern="offset25-BA", freq=FREQ, cycles=CYCLES,
                       transition_time=T_TR, params=TRUTH, settings=s, truth=truth,
                       command=f"python docs/scripts/phase_coverage.py  # seed {seed}")
        fixed = "\n".join(f'"{k}" = {v}' for k, v in TRUTH.items() if k.startswith("air."))
        (out / f"{name}.fit.toml").write_text(SPEC.format(name=name, fixed=fixed))


def fit_one(out: Path, seed: int) -> dict:
    from pzh.identify import fit, load_spec

    spec = load_spec(out / f"s{seed}.fit.toml")
    r = fit(spec, progress=False, jobs=1)
    lo, hi = r.interval95["valves.transition_time"]
    return {"seed": seed, "t_tr": r.estimate["valves.transition_time"],
            "se": r.std_error["valves.transition_time"], "lo": lo, "hi": hi,
            "covered": bool(lo <= T_TR <= hi), "nfev": r.nfev,
            "viscosity": r.estimate["fluid.viscosity"]}


def coverage(rows: list[dict]) -> tuple[int, int, tuple[int, int]]:
    """Covered, total, and the binomial central 95 % range of a calibrated interval."""
    from scipy.stats import binom

    n = len(rows)
    k = sum(r["covered"] for r in rows)
    return k, n, (int(binom.ppf(0.025, n, 0.95)), int(binom.ppf(0.975, n, 0.95)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", type=Path, default=None,
                    help="recordings kept here (default: the user's cache folder)")
    ap.add_argument("--fit-only", action="store_true")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines written here")
    a = ap.parse_args(argv)
    if a.out is None:
        from pzh.files import user_cache

        a.out = user_cache("phase-coverage") or Path.cwd() / "phase-coverage"
    seeds = list(range(5000, 5000 + a.seeds))
    if not a.fit_only:
        make(a.out, seeds)
    rows = []
    for seed in seeds:
        row = fit_one(a.out, seed)
        rows.append(row)
        print(json.dumps(row), flush=True)
        if a.results:
            with open(a.results, "a") as fh:
                fh.write(json.dumps(row) + "\n")
    k, n, (lo, hi) = coverage(rows)
    print(f"t_tr's 95 % interval holds the truth in {k} of {n} fits "
          f"(a calibrated interval: {lo}-{hi})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
