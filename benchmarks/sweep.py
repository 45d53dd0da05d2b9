"""Sweep throughput: simulations per second on each backend and worker count.

Usage: python benchmarks/sweep.py [--quick]

One grid sweep (offset25-BA and onset50-AB at 3 and 5 Hz, 2 cycles each, over air in the
cylinder, transition time and the valve loss multiplier) is run by the serial baseline
(in-process, one model build) and by the local-process and dask backends with 1 and 2
workers. Wall time includes starting the pool or cluster and each worker's model build,
because a user waits for those too; the ratio column is throughput against the serial
baseline measured in the same run. Results of every backend are checked equal to the
baseline's.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def spec(n_air: int):
    from pzh.sweep import spec_from_dict

    airs = [0.001 * 1.6**k for k in range(n_air)]
    return spec_from_dict({
        "method": "grid", "cycles": 2, "outputs": ["speed_mm_s", "dx_per_cycle_um"],
        "operating": {"pattern": ["offset25-BA", "onset50-AB"], "freq_hz": [3.0, 5.0]},
        "parameters": {"air.cylinder": airs,
                       "valves.transition_time": ["20 ms", "35 ms", "50 ms"],
                       "loss.valves": [0.5, 2.0]},
    })


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="48 simulations instead of 480")
    args = ap.parse_args()
    import numpy as np

    from pzh.sweep import run_sweep

    s = spec(2 if args.quick else 20)
    n = 4 * len(s.parameters["air.cylinder"]) * 3 * 2
    print(f"sweep of {n} simulations (2 cycles each), {os.cpu_count()} cores")
    rows = []
    t0 = time.perf_counter()
    base = run_sweep(s, None, backend="serial", progress=False)
    t_base = time.perf_counter() - t0
    rows.append(("serial (baseline)", 1, t_base, base))
    for backend in ("local", "dask"):
        for jobs in (1, 2):
            t0 = time.perf_counter()
            r = run_sweep(s, None, backend=backend, jobs=jobs, progress=False)
            rows.append((backend, jobs, time.perf_counter() - t0, r))
    cols = ["case", "speed_mm_s", "dx_per_cycle_um"]
    ref = base.table[cols].to_numpy(dtype=float)
    print(f"{'backend':20s} {'workers':>7s} {'wall s':>8s} {'sims/s':>8s} {'vs serial':>9s} "
          f"{'max |diff|':>10s}")
    for name, jobs, wall, r in rows:
        diff = float(np.nanmax(np.abs(r.table[cols].to_numpy(dtype=float) - ref)))
        print(f"{name:20s} {jobs:7d} {wall:8.2f} {n / wall:8.1f} {t_base / wall:9.2f} "
              f"{diff:10.2g}")


if __name__ == "__main__":
    main()
