"""Loading speed and memory of a long lab file.

Usage: python benchmarks/io.py [--quick]

An 11-minute file sampled at 10 kHz (6.6 million rows, about 200 MiB; time, charge and
displacement) is written once, then loaded in fresh processes by: pzh's validated reader
(``read_csv_columns``: encoding, delimiter and decimal found, every line's field count,
duplicate and missing columns, numeric and finite checks), the full ``load_experiment``
(plus the uniform-time checks and the conditioning), and as baselines a bare
``pandas.read_csv`` and ``numpy.loadtxt`` (quick form only: it is slow). Wall time and peak
memory (max RSS) of each.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

CASES = {
    "pzh read_csv_columns (2 columns)": """
        from pzh.io import read_csv_columns
        cols, _ = read_csv_columns(P / "long.csv", ["time_s", "x_um"])
    """,
    "pzh load_experiment (3 columns)": """
        from pzh.io import load_experiment
        e = load_experiment(P / "long.toml")
    """,
    "pandas.read_csv (2 columns, no checks)": """
        import pandas as pd
        df = pd.read_csv(P / "long.csv", usecols=["time_s", "x_um"], comment="#")
    """,
    "numpy.loadtxt (2 columns)": """
        import numpy as np
        a = np.loadtxt(P / "long.csv", delimiter=",", skiprows=2, usecols=(0, 2))
    """,
}


def run(code: str, folder: Path) -> tuple[float, float]:
    prog = textwrap.dedent(f"""
        import resource, time
        from pathlib import Path
        P = Path({str(folder)!r})
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
    """) + textwrap.dedent(code) + textwrap.dedent("""
        dt = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        print(dt, (peak - base) / 1024)
    """)
    out = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True,
                         check=True).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="1 minute of data instead of 10")
    args = ap.parse_args()
    minutes = 1 if args.quick else 11
    n = minutes * 60 * 10_000
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
            import numpy as np, pandas as pd
            n = {n}
            t = np.arange(n) / 1e4
            q = 3.25 * (1 - np.cos(2 * np.pi * 10 * t))
            x = 20 * np.sin(2 * np.pi * 10 * t) + np.random.default_rng(0).normal(0, .1, n)
            with open({str(folder / 'long.csv')!r}, "w") as fh:
                fh.write("# synthetic long file for benchmarks/io.py\\n")
                pd.DataFrame({{"time_s": t, "charge_mC": q, "x_um": x}}).to_csv(
                    fh, index=False, float_format="%.9g")
        """)], check=True)
        (folder / "long.toml").write_text(textwrap.dedent("""
            [experiment]
            csv = "long.csv"
            kind = "oscillation"
            frequency = "10 Hz"
            [columns]
            time = { column = "time_s", unit = "s" }
            charge = { column = "charge_mC", unit = "mC" }
            displacement = { column = "x_um", unit = "um" }
        """))
        size = (folder / "long.csv").stat().st_size / 2**20
        print(f"{minutes}-minute file at 10 kHz: {n} rows, {size:.0f} MiB")
        print(f"{'reader':42s} {'wall s':>8s} {'peak MiB':>9s}")
        base = None
        for name, code in CASES.items():
            if name.startswith("numpy") and not args.quick:
                print(f"{name:42s} {'(skipped: quick form only)':>18s}")
                continue
            t, mem = run(code, folder)
            if name.startswith("pandas"):
                base = t
            print(f"{name:42s} {t:8.2f} {mem:9.0f}")
        if base:
            t, _ = run(CASES["pzh read_csv_columns (2 columns)"], folder)
            print(f"pzh reader / bare pandas: {t / base:.2f}")


if __name__ == "__main__":
    main()
