"""Fits of recordings made in steady operation: python docs/scripts/steady_study.py
[--out DIR] [--seconds 10] [--fits short,long,every-cycle] (docs/identification.md,
"Steady recordings").

The design, fixed before the first run: the lab set's unit, truths and tests (the six of
``measurements/generate.py lab``: one-sided B at 10 and 50 Hz, one-sided A at 50 Hz,
offset25 BA and AB at 3 Hz, onset50 BA at 5 Hz; 6.0 mC, t_tr = 30 ms), each recorded after
``max(3, ceil(0.3 f))`` settling cycles from rest on a network twice as fine as the fit's
(IDAS at rtol 1e-7), at 10 kHz with 450 mA rms of shunt noise, a 15 mA offset and 0.3 um of
vibrometer noise, seeds 5000-5005: once over the lab set's cycles (10, 20, 20, 6, 6, 6:
"short") and once over ``--seconds`` each ("long"). The spec is ``identification/lab.toml``'s
(the same free, fixed and started parameters, the AB test held out). Three fits:

- ``short``: the short set, ``steady = "auto"`` (each test found steady: one period simulated);
- ``long``: the long set, the same;
- ``every-cycle``: the short set with ``steady = "every-cycle"`` (the settling cycles and every
  recorded cycle simulated: the reference for the one-period method).

Printed: each fit's wall time, evaluations and estimates with their standard errors, whether
each truth is inside its 95 % interval, and the one-period estimates' differences from the
every-cycle ones in standard errors. Recordings are kept in ``--out`` (default: the user's
cache folder) and made only where missing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "measurements"))

SEED = 5000
FREE = ("air.pipe_A", "air.pipe_B", "air.cylinder", "valves.transition_time",
        "fluid.viscosity")


def settling(freq: float) -> int:
    return max(3, math.ceil(0.3 * freq))


def make(folder: Path, seconds: float | None) -> None:
    """The six tests recorded after their settling cycles (made where missing)."""
    from generate import LAB, LAB_CHARGE, LAB_TESTS

    from pzh.synth import SynthSettings, synthesize

    for k, (name, pattern, f, cycles) in enumerate(LAB_TESTS):
        if (folder / f"{name}.toml").exists():
            continue
        n = cycles if seconds is None else int(round(seconds * f))
        t0 = time.perf_counter()
        synthesize(folder, name, pattern=pattern, freq=f, cycles=n, amplitude=LAB_CHARGE,
                   transition_time=0.03, params=LAB,
                   settings=SynthSettings(rate=10e3, current_noise=0.45, current_offset=0.015,
                                          displacement_noise_abs=0.3e-6, lump_factor=2,
                                          seed=SEED + k, settle_cycles=settling(f)),
                   command=f"python docs/scripts/steady_study.py  # {name}")
        print(f"made {folder.name}/{name}: {n} cycles after {settling(f)} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)


def spec_text(folder: Path, steady: str) -> str:
    """identification/lab.toml on ``folder``'s recordings, each entry's ``steady`` set."""
    text = (ROOT / "identification" / "lab.toml").read_text()
    text = text.replace('file = "../measurements/lab/', f'file = "{folder.as_posix()}/')
    text = text.replace(".toml\"\n", f".toml\"\nsteady = {steady}\n")
    return text.replace('name = "lab"', f'name = "steady-{folder.name}"')


def fit_one(folder: Path, steady: str, out: Path) -> dict:
    from generate import LAB

    from pzh.identify import fit, load_spec

    path = out / f"{folder.name}-{steady.strip(chr(34))}.fit.toml"
    path.write_text(spec_text(folder, steady))
    r = fit(load_spec(path), progress=False)
    truth = {**LAB, "valves.transition_time": 0.03}
    rows = {}
    for n in FREE:
        lo, hi = r.interval95[n]
        rows[n] = {"estimate": r.estimate[n], "se": r.std_error[n],
                   "inside": bool(lo <= truth[n] <= hi)}
    return {"wall_s": r.wall_s, "evaluations": r.nfev, "status": r.status,
            "validation_rms_over_noise": [getattr(v, "rms_over_noise", None) for v in r.validation],
            "parameters": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="recordings kept here (default: the user's cache folder)")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the long set")
    ap.add_argument("--fits", default="short,long,every-cycle")
    a = ap.parse_args(argv)
    if a.out is None:
        from pzh.files import user_cache

        a.out = user_cache("steady-study") or Path.cwd() / "steady-study"
    short, long_ = a.out / "short", a.out / "long"
    fits = a.fits.split(",")
    make(short, None)
    if "long" in fits:
        make(long_, a.seconds)
    plan = {"short": (short, '"auto"'), "long": (long_, '"auto"'),
            "every-cycle": (short, '"every-cycle"')}
    results = {}
    for name in fits:
        folder, steady = plan[name]
        results[name] = fit_one(folder, steady, a.out)
        print(name, json.dumps(results[name]), flush=True)
    print(f"\n{'fit':12s} {'wall s':>7s} {'evals':>5s}  " +
          "  ".join(f"{n:>22s}" for n in FREE))
    for name, r in results.items():
        cells = [f"{p['estimate']:.4g}+-{p['se'] / p['estimate'] * 100:.1f}%"
                 f"{'' if p['inside'] else ' OUT'}" for p in r["parameters"].values()]
        print(f"{name:12s} {r['wall_s']:7.1f} {r['evaluations']:5d}  " +
              "  ".join(f"{c:>22s}" for c in cells))
    if "short" in results and "every-cycle" in results:
        d = [(results["short"]["parameters"][n]["estimate"]
              - results["every-cycle"]["parameters"][n]["estimate"])
             / results["every-cycle"]["parameters"][n]["se"] for n in FREE]
        print("one period against every cycle, in standard errors: "
              + ", ".join(f"{n} {x:+.2f}" for n, x in zip(FREE, d, strict=True)))
    if "short" in results and "long" in results:
        print(f"long set's fit against the short's: "
              f"{results['long']['wall_s'] / results['short']['wall_s']:.2f}x the time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
