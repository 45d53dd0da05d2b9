"""The benchmark scripts run in their short form (CI prints their tables; no timing asserts)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.parametrize("script", ["simulate.py", "fixed_point.py", "linear.py", "io.py",
                                    "sweep.py", "identify.py"])
def test_benchmark_short_form_prints_its_table(script):
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    assert "states" in r.stdout or "reader" in r.stdout or "sims/s" in r.stdout \
        or "speed-up" in r.stdout
