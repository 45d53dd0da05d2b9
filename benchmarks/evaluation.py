"""The cost of one fit evaluation against the length of the recording.

Usage: python benchmarks/evaluation.py [--quick]

One evaluation is what ``pzh fit`` computes per experiment and trial point: the trace at the
fit samples and its Jacobian in the free parameters (``pzh.identify.experiment_function``).
Two tests, recorded by ``pzh synth`` on the default rig at the lab's 10 kHz with its noise:
a one-sided test at 50 Hz (fixed valves: the modal integrator and central differences) and
an offset25 pumping test at 3 Hz (IDAS with the variational equations), each recorded over
1x, 5x and 20x its base cycles (4 and 2; --quick: 1x and 2x of 2 and 1 cycles, once each),
once from rest (simulated cycle by cycle) and once in steady operation (recorded after
settling cycles, ``pzh.steady``: one period simulated whatever the length; the base is then
4 and 3 cycles, and 3 with --quick, for its decision compares the first three).
Free: the three pipe and
cylinder air fractions, the viscosity, the transition time where the valves move, the
drive's gain. The rows are interleaved (every length of a test measured in turn, best of
two; once with --quick) so that a slower spell of the machine hits them alike; the ratio is
each row's time over the 1x row's of its test, measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
warnings.filterwarnings("ignore")

from _timing import best_of  # noqa: E402

TESTS = (("one-sided-B", 50.0, 4, 40, 0), ("offset25-BA", 3.0, 2, 60, 0),
         ("one-sided-B", 50.0, 4, 40, 6), ("offset25-BA", 3.0, 3, 60, 4))
"""Pattern, frequency [Hz], base cycles, fit points per cycle, settling cycles before the
recording (0: from rest)."""
FREE = ("air.pipe_A", "air.pipe_B", "air.cylinder", "fluid.viscosity",
        "valves.transition_time")


def _evaluation(folder: Path, pattern: str, freq: float, cycles: int, ppc: int,
                settle: int):
    """The experiment function of a synthetic recording, ready to call at its truth."""
    from pzh.identify import ExperimentSpec, experiment_function, prepare
    from pzh.identify.experiments import model_key
    from pzh.identify.spec import drive_gain_name, resolve_drive
    from pzh.io import load_experiment
    from pzh.model import ModelOptions, build_model
    from pzh.rig import load_rig
    from pzh.simulate import SolverOptions
    from pzh.synth import SynthSettings, synthesize

    name = f"{pattern}-{cycles}-{settle}"
    paths = synthesize(folder, name, pattern=pattern, freq=freq, cycles=cycles,
                       amplitude=6.0e-3, transition_time=0.03,
                       settings=SynthSettings(rate=1e4, seed=1, current_noise=0.45,
                                              settle_cycles=settle))
    exp = load_experiment(paths["toml"])
    spec = resolve_drive(ExperimentSpec(paths["toml"], points_per_cycle=ppc), exp,
                         str(paths["toml"]))
    pe = prepare(exp, spec)
    if (pe.steady is not None) != (settle > 0):
        raise SystemExit(f"{name}: steady = \"auto\" decided otherwise: {exp.report[-1]}")
    kind, _ = model_key(pe)
    model = build_model(load_rig(), ModelOptions(pumping=kind == "pumping"))
    names = [*FREE, drive_gain_name(paths["toml"])]
    values = {"air.pipe_A": 0.006, "air.pipe_B": 0.003, "air.cylinder": 0.002,
              "fluid.viscosity": 0.19, "valves.transition_time": 0.03, names[-1]: 1.0}
    f = experiment_function(model, pe, names, values, SolverOptions())
    theta = np.array([values[n] for n in names])
    return lambda: f(theta), pe.t.size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1x and 2x of half the cycles")
    args = ap.parse_args()
    factors = (1, 2) if args.quick else (1, 5, 20)
    tests = [(p, f, max(1, b // 2) if not w else 3, ppc, w) for p, f, b, ppc, w in TESTS] \
        if args.quick else TESTS
    repeat = 1 if args.quick else 2
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        runs = {(pat, w, k): _evaluation(Path(tmp), pat, f, base * k, ppc, w)
                for pat, f, base, ppc, w in tests for k in factors}
        for fn, _ in runs.values():  # compile and warm every path once
            fn()
        times = {key: 0.0 for key in runs}
        for key, (fn, _) in runs.items():
            times[key] = best_of(fn, repeat)[0]
    print("one fit evaluation (trace and Jacobian, 6 directions) against the cycles recorded")
    print(f"{'test':14s} {'recorded':9s} {'cycles':>6s} {'samples':>7s} {'evaluation s':>12s} "
          f"{'ratio to 1x':>11s} {'s per cycle':>11s}")
    for pat, _, base, _, w in tests:
        for k in factors:
            t = times[(pat, w, k)]
            print(f"{pat:14s} {'steady' if w else 'from-rest':9s} {base * k:6d} "
                  f"{runs[(pat, w, k)][1]:7d} {t:12.3f} "
                  f"{t / times[(pat, w, 1)]:11.2f} {t / (base * k):11.4f}")
    print(f"\n(whole script {time.perf_counter() - t_all:.0f} s)")


if __name__ == "__main__":
    main()
