"""Fits of recordings made through a real amplifier: python docs/scripts/amplifier_study.py
(docs/identification.md, "The drive from a shunt current").

Six sets, each made on a network twice as fine as the fit's (IDAS at rtol 1e-7), at lab
noise, with truths, frequencies and seeds other than the bundled ones, all chosen before the
first run and written here:

- truth: viscosity 0.08 Pa s, t_tr = 0.045 s, air 0.9 % in pipe A, 0.4 % in pipe B, 0.3 % in
  the cylinder, 0.5 % in the pump, valves and connectors;
- tests: one-sided B at 10 Hz (10 cycles) and 20 Hz (20), one-sided A at 30 Hz (20),
  offset25 BA at 4 Hz and onset50 AB at 3 Hz (6 cycles each) fitted; onset50 BA at 6 Hz
  (6 cycles) held out; 10 kHz, 15 mA current offset, 0.3 um vibrometer noise;
- a control with an ideal amplifier (what the design itself determines), and the faults:
  the amplifier's first-order lag (0.12 or 0.28 ms), mains pickup (60 Hz at 90 mA:
  the 3rd harmonic of 20 Hz, the 15th of 4 Hz; 50 Hz at 70 mA: the 5th of 10 Hz; each with a
  2nd and 3rd harmonic of 20 % and 10 %), and both; 450-600 mA rms of shunt noise.

The fit is identification/lab.toml's (the same free and held parameters, starts and default
drive settings) on each set. The script prints a row per set: each estimate's error and
whether its 95 % interval holds the truth, the held-out test's rms over its noise, and the
drive figures (time constant, pickup) against their truths. ``--sets a,b`` runs some;
``--out DIR`` keeps the recordings and results (default: the user's cache folder).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import tempfile
import time
import warnings
from pathlib import Path

from pzh.files import user_cache, write_atomic
from pzh.synth import SynthSettings, simulate_truth, synthesize

ROOT = Path(__file__).resolve().parents[2]
warnings.filterwarnings("ignore")

TRUTH = {"fluid.viscosity": 0.08, "air.pump": 0.005, "air.valves": 0.005,
         "air.connectors": 0.005, "air.pipe_A": 0.009, "air.pipe_B": 0.004,
         "air.cylinder": 0.003}
T_TR = 0.045
FREE = ("air.pipe_A", "air.pipe_B", "air.cylinder", "valves.transition_time",
        "fluid.viscosity")
TESTS = [("osc-B-10Hz", "one-sided-B", 10.0, 10, 40), ("osc-B-20Hz", "one-sided-B", 20.0, 20, 40),
         ("osc-A-30Hz", "one-sided-A", 30.0, 20, 40),
         ("offset25-BA-4Hz", "offset25-BA", 4.0, 6, 60),
         ("onset50-AB-3Hz", "onset50-AB", 3.0, 6, 60)]
HELD_OUT = ("onset50-BA-6Hz", "onset50-BA", 6.0, 6, 60)
SETS = {  # name: (time constant [s], mains [Hz], pickup [A], shunt noise [A], seed)
    "ideal": (0.0, 50.0, 0.0, 0.50, 2000),  # the control: the same design, no fault
    "lag-a": (0.12e-3, 50.0, 0.0, 0.45, 2100),
    "lag-b": (0.28e-3, 50.0, 0.0, 0.60, 2200),
    "hum-a": (0.0, 60.0, 0.09, 0.50, 2300),
    "hum-b": (0.0, 50.0, 0.07, 0.60, 2400),
    "both-a": (0.12e-3, 60.0, 0.08, 0.60, 2500),
    "both-b": (0.28e-3, 50.0, 0.10, 0.45, 2600),
}


def _cache() -> Path:
    return user_cache("amplifier-study") or Path(tempfile.mkdtemp())


def make_set(name: str, out: Path, truths: dict) -> Path:
    """Write one set's recordings (the runs shared between sets of one time constant)."""
    tau, fm, hum, noise, seed = SETS[name]
    folder = out / name
    for k, (test, pattern, f, cycles, _) in enumerate([*TESTS, HELD_OUT]):
        if (folder / f"{test}.toml").exists():
            continue
        base = SynthSettings(rate=10e3, current_noise=noise, current_offset=0.015,
                             displacement_noise_abs=0.3e-6, lump_factor=2,
                             amplifier_time_constant=tau, mains_frequency=fm,
                             mains_amplitude=hum, seed=seed + k)
        key = (test, tau)
        cached = out / "runs" / f"{test}-{tau * 1e6:.0f}us.pickle"
        if key not in truths and cached.exists():
            truths[key] = pickle.loads(cached.read_bytes())
        if key not in truths:
            truths[key] = simulate_truth(pattern=pattern, freq=f, cycles=cycles,
                                         transition_time=T_TR, params=TRUTH, settings=base)
            cached.parent.mkdir(parents=True, exist_ok=True)
            data = pickle.dumps(truths[key])
            write_atomic(cached, lambda p, d=data: p.write_bytes(d))
        synthesize(folder, test, pattern=pattern, freq=f, cycles=cycles,
                   transition_time=T_TR, params=TRUTH, settings=base, truth=truths[key],
                   command=f"python docs/scripts/amplifier_study.py  # {name} {test}")
        print(f"  {name}/{test}", flush=True)
    return folder


def spec_text(folder: Path) -> str:
    lab = (ROOT / "identification" / "lab.toml").read_text()
    params = lab[lab.index("[parameters]"):]
    lines = ['[fit]', f'name = "{folder.name}"', 'rig = "nasser2000-double-ended"', '']
    for test, _, _, _, ppc in TESTS:
        lines += ["[[experiments]]", f'file = "{test}.toml"', f"points_per_cycle = {ppc}", ""]
    lines += ["[[validation]]", f'file = "{HELD_OUT[0]}.toml"',
              f"points_per_cycle = {HELD_OUT[4]}", ""]
    return "\n".join(lines) + params.replace('"air.pump" = 0.004', '"air.pump" = 0.005') \
        .replace('"air.valves" = 0.004', '"air.valves" = 0.005') \
        .replace('"air.connectors" = 0.004', '"air.connectors" = 0.005')


def run(name: str, out: Path, truths: dict, jobs: int) -> dict:
    from pzh.identify import fit, load_spec
    from pzh.identify.report import write_result

    folder = make_set(name, out, truths)
    spec_path = folder / "fit.toml"
    spec_path.write_text(spec_text(folder))
    t0 = time.perf_counter()
    spec = load_spec(spec_path)
    res = fit(spec, progress=False, jobs=jobs)
    write_result(res, folder / "result")
    tau, fm, hum, _, _ = SETS[name]
    truth = {**TRUTH, "valves.transition_time": T_TR}
    row = {"set": name, "wall_s": time.perf_counter() - t0, "nfev": res.nfev}
    inside = 0
    for n in FREE:
        lo, hi = res.interval95[n]
        row[n] = res.estimate[n] / truth[n] - 1
        inside += lo <= truth[n] <= hi
    row["inside"] = f"{inside}/{len(FREE)}"
    row["rms/noise"] = [round(e.rms_over_noise, 2) for e in res.experiments]
    row["held_out"] = getattr(res.validation[0], "rms_over_noise", None) if res.validation else None
    row["warnings"] = res.warnings
    drives = []
    for e in res.experiments:
        est = e["drive"]["estimate"]
        d = {"test": e["name"], "tau_ms": est["time_constant"] * 1e3,
             "tau_se_ms": est["time_constant_se"] * 1e3,
             "tau_z": (est["time_constant"] - tau) / max(est["time_constant_se"], 1e-12),
             "phase": est["phase_source"], "misfit": est["misfit"]}
        m = est.get("mains")
        if m:
            d.update(mains_hz=m["freq"], hum_mA=m["amplitude"][0] * 1e3,
                     hum_z=(m["amplitude"][0] - hum) / max(m["amplitude_se"][0], 1e-12))
        drives.append(d)
    row["drives"] = drives
    if "drive.lag" in res.estimate:
        row["lag_ms"] = (res.estimate["drive.lag"] * 1e3, res.std_error["drive.lag"] * 1e3)
    return row


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS))  # the control first
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--make-only", action="store_true")
    a = ap.parse_args(argv)
    out = a.out or _cache()
    truths: dict = {}
    rows = []
    for name in a.sets.split(","):
        if a.make_only:
            make_set(name, out, truths)
            continue
        row = run(name, out, truths, a.jobs)
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    if rows:
        print(f"\n| set | {' | '.join(FREE)} | inside | held out | lag [ms] |")
        print("|---|" + "---|" * (len(FREE) + 3))
        for r in rows:
            lag = r.get("lag_ms")
            print(f"| {r['set']} | " + " | ".join(f"{r[n] * 100:+.1f} %" for n in FREE)
                  + f" | {r['inside']} | {r['held_out']:.2f}x | "
                  + (f"{lag[0]:.3g} +- {lag[1]:.2g}" if lag else "-") + " |")


if __name__ == "__main__":
    sys.exit(main())
