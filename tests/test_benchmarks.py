"""The benchmark scripts run in their short form (CI prints their tables). Timings are not
bounded (the machines are noisy); what is checked is that each table has its rows and
columns, that every figure is finite and positive, that the derived columns (ratios, rates,
per-state costs, slopes) are what the printed times give, measured in the same run, and
that the accuracy each script states holds."""

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUM = r"[-+]?(?:\d+\.?\d*(?:e[-+]?\d+)?|inf|nan)"


def _run(script: str) -> list[str]:
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    return r.stdout.splitlines()


def _positive(*values: float) -> None:
    for v in values:
        assert math.isfinite(v) and v > 0, values


def _after(lines: list[str], header: str) -> list[str]:
    """The lines after the first one that starts with ``header`` (stripped), up to a blank
    line or the end."""
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith(header))
    out = []
    for ln in lines[i + 1:]:
        if not ln.strip():
            break
        out.append(ln)
    return out


def _check_linear(lines):
    assert lines[0].split() == ["lumps", "x", "states", "linearise", "s", "200", "freqs", "s",
                                "scipy.signal", "dense", "solve", "s", "ratio", "max", "rel",
                                "diff"]
    rows = [ln.split() for ln in lines[1:]]
    assert [int(r[0]) for r in rows] == [1, 8]
    n1, n8 = (int(r[1]) for r in rows)
    assert n8 > 7 * n1  # 8x the lumps: about 8x the states
    for r in rows:
        t_lin, t_fr, t_dense, ratio, diff = map(float, (r[2], r[3], r[5], r[6], r[7]))
        _positive(t_lin, t_fr, t_dense, ratio)
        assert r[4] == "fails" or float(r[4]) > 0
        # the ratio is the dense solve's time over pzh's, both printed beside it
        assert ratio == pytest.approx(t_dense / t_fr, rel=0.01, abs=0.06)
        assert 0 <= diff < 1e-8  # the two frequency responses agree


def _check_fixed_point(lines):
    assert lines[0].startswith("one-sided 50 Hz, 4 cycles")
    assert lines[1].split() == ["lumps", "x", "states", "passes", "x_c", "err", "[um]",
                                "ref", "s", "changes"]
    rows = [ln.split() for ln in lines[2:]]
    assert [int(r[0]) for r in rows] == [1, 2]
    for r in rows:
        states, passes, err, t_ref = int(r[1]), int(r[2]), float(r[3]), float(r[4])
        changes = [float(c) for c in r[5:]]
        _positive(states, passes, t_ref)
        assert 0 <= err < 1e-3  # the fixed point holds x_c to atol (1e-3 um)
        assert len(changes) == passes - 1  # one change per pass after the first
        assert abs(changes[-1]) <= 1e-3  # the last pass changed x_c by at most atol
    n1, n2 = (int(r[1]) for r in rows)
    assert n2 > 1.8 * n1


def _check_io(lines):
    m = re.fullmatch(r"1-minute file at 10 kHz: (\d+) rows, (\d+) MiB", lines[0])
    assert m, lines[0]
    rows, mib = int(m[1]), int(m[2])
    assert rows == 60 * 10_000
    assert 20 * rows < mib * 2**20 < 60 * rows  # three columns of %.9g text
    assert lines[1].split() == ["reader", "wall", "s", "peak", "MiB"]
    table = _after(lines, "reader")
    names = ["pzh read_csv_columns (2 columns)", "pzh load_experiment (3 columns)",
             "pandas.read_csv (2 columns, no checks)", "numpy.loadtxt (2 columns)"]
    assert [ln[:42].strip() for ln in table[:4]] == names
    for ln in table[:4]:
        wall, peak = map(float, ln[42:].split())
        _positive(wall)
        assert math.isfinite(peak) and peak >= 0
    m = re.fullmatch(rf"pzh reader / bare pandas: ({NUM})", table[4])
    assert m, table[4]
    _positive(float(m[1]))


def _check_simulate(lines):
    cases = {"one-sided B, 50 Hz": 2 / 50, "offset25 BA, 5 Hz": 1 / 5,
             "onset50 BA, 5 Hz": 1 / 5}
    for name, T in cases.items():
        head = next(ln for ln in lines if ln.startswith(f"{name}: "))
        m = re.fullmatch(rf"{name}: ({NUM}) s simulated, (\d+) states", head)
        assert m and float(m[1]) == pytest.approx(T), head
        body = _after(lines, head)
        assert body[0].split() == ["solver", "wall", "s", "ms", "per", "sim", "s", "max",
                                   "err", "um"]
        rows = []
        for ln in body[1:]:
            if ln.startswith("  pzh: "):
                break
            label, (wall, ms, err) = ln[2:46].strip(), map(float, ln[46:].split())
            _positive(wall, ms)
            assert ms == pytest.approx(1e3 * wall / T, rel=0.01, abs=1e3 * 6e-4 / T)
            rows.append((label, wall, err, ms))
        assert rows[0][0].startswith("pzh default: ")
        err_pzh, ms_pzh = rows[0][2], rows[0][3]
        assert 0 <= err_pzh < 0.1  # um, against the tight IDAS reference
        assert any(lb.startswith("solve_ivp BDF rtol ") for lb, *_ in rows)
        tail = body[len(rows) + 1:]
        m = re.fullmatch(rf"  pzh: ({NUM})x faster than real time", tail[0])
        # (from the ms column: the wall column's rounding to 1 ms is 15 % of a 7 ms run)
        assert m and float(m[1]) == pytest.approx(1e3 / ms_pzh, rel=0.01, abs=0.06), tail[0]
        m = re.fullmatch(rf"  speed-up over solve_ivp at equal accuracy: ({NUM})x", tail[1])
        if m:  # the last solve_ivp row reached pzh's accuracy
            assert rows[-1][2] <= err_pzh
        else:
            m = re.fullmatch(rf"  solve_ivp did not reach pzh's accuracy within its budget: "
                             rf"speed-up > ({NUM})x", tail[1])
            assert m, tail[1]
        assert float(m[1]) == pytest.approx(rows[-1][3] / ms_pzh, rel=0.01, abs=0.6)

    body = _after(lines, "cost versus lumps")
    assert body[0].split() == ["lumps", "x", "states", "solver", "ms", "per", "sim", "s",
                               "cost/state", "vs", "x1"]
    rows = {}
    for ln in body[1:5]:
        w = ln.split()
        rows[int(w[0])] = (int(w[1]), float(w[-2]), float(w[-1]))
    assert list(rows) == [1, 2, 4, 8]
    n1, ms1, _ = rows[1]
    for k, (n, ms, per_state) in rows.items():
        _positive(ms, per_state)
        assert n - n1 == (k - 1) * (rows[2][0] - n1)  # every lump adds the same states
        assert per_state == pytest.approx(ms / n / (ms1 / n1), rel=0.01, abs=0.006)
    m = re.fullmatch(rf"  cost ~ states\^({NUM}) from x1 to x8 \(1 = linear\)", body[5])
    assert m, body[5]
    assert float(m[1]) == pytest.approx(math.log(rows[8][1] / ms1) / math.log(rows[8][0] / n1),
                                        abs=0.006)

    body = _after(lines, "line friction")
    laws = {}
    for ln in body:
        w = ln.split()
        laws[w[0]] = (int(w[1]), float(w[-2]), float(w[-1].rstrip("x")))
    assert list(laws) == ["steady", "unsteady"]
    (n_s, ms_s, r_s), (n_u, ms_u, r_u) = laws.values()
    _positive(ms_s, ms_u)
    assert r_s == 1.0 and r_u == pytest.approx(ms_u / ms_s, rel=0.01, abs=0.006)
    # five friction states on each line branch (pzh.fluid.unsteady_friction_ratio)
    from pzh.model import build_model
    from pzh.rig import load_rig

    branches = sum(n.startswith("q:") for n in build_model(load_rig()).x_names)
    assert n_u - n_s == 5 * branches


def _check_sweep(lines):
    m = re.fullmatch(r"sweep of (\d+) simulations \(2 cycles each\), (\d+) cores", lines[0])
    assert m, lines[0]
    n = int(m[1])
    assert n == 2 * 2 * 2 * 3 * 2  # patterns x frequencies x air x transition x loss
    assert lines[1].split() == ["backend", "workers", "wall", "s", "sims/s", "vs", "serial",
                                "max", "|diff|"]
    rows = [(ln[:20].strip(), *ln[20:].split()) for ln in lines[2:]]
    assert [(r[0], int(r[1])) for r in rows] == [("serial (baseline)", 1), ("local", 1),
                                                 ("local", 2), ("dask", 1), ("dask", 2)]
    t_base = float(rows[0][2])
    for _, _, wall, rate, vs, diff in rows:
        wall, rate, vs, diff = map(float, (wall, rate, vs, diff))
        _positive(wall, rate, vs)
        assert rate == pytest.approx(n / wall, rel=0.01, abs=0.06)
        assert vs == pytest.approx(t_base / wall, rel=0.01, abs=0.006)  # the same run's serial
        assert diff == 0  # every backend gives the baseline's results
    assert float(rows[0][4]) == 1.0


def _check_identify(lines):
    from pzh.identify import load_spec

    spec = load_spec(ROOT / "identification" / "caseII.toml")
    m = re.fullmatch(r"default fit: (\d+) experiments, (\d+) parameters \((.*)\), same start "
                     r"and bounds", lines[0])
    assert m, lines[0]
    assert int(m[1]) == len(spec.experiments) and int(m[2]) == len(spec.free)
    assert m[3].split(", ") == [p.name for p in spec.free]
    assert lines[1].split() == ["method", "wall", "s", "evals", "cost", "status"]
    labels = ["pzh fit (exact IDAS sensitivities, experiments in parallel)",
              "least_squares 2-point FD + solve_ivp BDF (serial)"]
    rows = []
    for ln, label in zip(lines[2:4], labels, strict=True):
        assert ln.startswith(label), ln
        w = ln[len(label):].split()
        rows.append((float(w[0]), int(w[1]), float(w[2]), " ".join(w[3:])))
    (t_pzh, n_pzh, c_pzh, _), (t_base, n_base, c_base, status) = rows
    _positive(t_pzh, n_pzh, c_pzh, t_base)
    # the best cost the baseline reached; none while no evaluation finished
    assert math.isinf(c_base) if n_base == 0 else 0 < c_base < math.inf
    stopped = re.fullmatch(r"stopped at the 60 s budget \((\d+) simulations\)", status)
    assert stopped or re.fullmatch(r"converged \((\d+) simulations\)", status), status
    if stopped:
        assert t_base >= 60  # it ran its whole budget
    m = re.fullmatch(rf"speed-up (>?)({NUM})x(.*)", lines[4])
    assert m, lines[4]
    assert (m[1] == ">") == bool(stopped)
    assert float(m[2]) == pytest.approx(t_base / t_pzh, rel=0.01, abs=0.06)
    if stopped:
        costs = re.fullmatch(rf"; the baseline's best cost ({NUM}) vs pzh ({NUM})", m[3])
        assert costs, m[3]
        assert float(costs[1]) == pytest.approx(c_base, rel=1e-3)
        assert float(costs[2]) == pytest.approx(c_pzh, rel=1e-3)


def _check_evaluation(lines):
    rows = _after(lines, "test ")
    assert lines[lines.index(rows[0]) - 1].split() == ["test", "recorded", "cycles",
                                                      "samples", "evaluation", "s", "ratio",
                                                      "to", "1x", "s", "per", "cycle"]
    tests: dict[tuple[str, str], list] = {}
    for ln in rows:
        w = ln.split()
        tests.setdefault((w[0], w[1]), []).append((int(w[2]), int(w[3]), *map(float, w[4:])))
    assert list(tests) == [(t, r) for r in ("from-rest", "steady")
                           for t in ("one-sided-B", "offset25-BA")]
    for name, rs in tests.items():
        assert len(rs) == 2 and rs[1][0] == 2 * rs[0][0], name  # --quick: 1x and 2x
        assert rs[1][1] > 1.9 * rs[0][1]  # twice the cycles: about twice the samples
        t1 = rs[0][2]
        for cycles, _, t, ratio, per_cycle in rs:
            _positive(t, ratio, per_cycle)
            assert ratio == pytest.approx(t / t1, rel=0.01, abs=0.006)
            assert per_cycle == pytest.approx(t / cycles, rel=0.01, abs=6e-5)


CHECKS = {"simulate.py": _check_simulate, "evaluation.py": _check_evaluation,
          "fixed_point.py": _check_fixed_point,
          "linear.py": _check_linear, "io.py": _check_io, "sweep.py": _check_sweep,
          "identify.py": _check_identify}


@pytest.mark.slow
@pytest.mark.parametrize("script", list(CHECKS))
def test_benchmark_short_form_prints_its_table(script):
    CHECKS[script](_run(script))
