"""Parameter sweeps and global sensitivity of pumping, on local processes or a Dask cluster.

A sweep spec (TOML) names a rig, the operating points, the parameters and how to sample
them::

    rig = "nasser2000-double-ended"
    method = "sobol"            # grid | sobol | morris
    samples = 64                # sobol: base samples N (a power of 2); morris: trajectories
    outputs = ["speed_mm_s", "dx_per_cycle_um"]
    cycles = 3
    seed = 1

    [operating]                 # every case is run at every operating point
    pattern = ["offset25-BA"]
    freq_hz = [3, 5, 7]

    [parameters]                # grid: lists of values; sobol/morris: [low, high]
    "air.cylinder" = [0.001, 0.02]
    "valves.transition_time" = ["30 ms", "70 ms"]
    "loss.valves" = [0.5, 2.0]

    [log]                       # sample these uniformly in log (air spans decades)
    "air.cylinder" = true

Parameters are the model's named parameters (``pzh rig show`` lists the groups; e.g.
``air.<group>``, ``loss.<group>``, ``fluid.viscosity``, ``load.force``), the valve
``valves.transition_time``, the drive ``amplitude`` [C p-p], or any numeric key ``--set``
accepts (``stack.max_voltage``...), which rebuilds the model for that case. Values may carry units.

Every case is one call of :func:`pzh.predict.pumping_point`, so a sweep gives the same
numbers as ``pzh predict``. Results are appended to ``DIR/results.jsonl`` as they arrive (one
line per case, written by the coordinating process only), so an interrupted sweep resumes
where it stopped; at the end ``DIR/results.csv`` (and ``.parquet``) is the tidy table, one
row per case, sorted by case id, and for ``sobol``/``morris`` ``DIR/indices.csv`` holds the
SALib indices per operating point and output.

Backends share one code path (:func:`run_sweep`): ``serial`` (in-process, the baseline),
``local`` (a process pool, all cores by default; a worker that dies is replaced and its cases
re-run) and ``dask`` (an existing scheduler by address, or a ``LocalCluster`` started for the
run; the scheduler re-runs tasks of a lost worker, and ``retries`` covers failures inside a
task).
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from pzh.errors import InputError
from pzh.files import write_atomic
from pzh.tomlfile import read_toml
from pzh.units import UnitError, parse_quantity, registry

Backend = Literal["serial", "local", "dask"]
METHODS = ("grid", "sobol", "morris")
OUTPUTS = ("dx_per_cycle_um", "return_um", "speed_mm_s", "max_voltage_V", "max_current_A",
           "electrical_energy_mJ", "hydraulic_work_mJ", "efficiency", "min_pressure_kPa")
SPECIAL = ("valves.transition_time", "amplitude")
PUMPING_OUTPUTS = ("dx_per_cycle_um", "return_um", "speed_mm_s")
"""Outputs that are the net motion of pumping: a pattern that holds the valves (one-sided, or
windows on one valve only) oscillates the piston and has none."""
MAX_RUNS = 100_000
"""The most runs (operating points x parameter sets) one sweep may ask for: at 1-3 s a run,
100 000 runs are days of a 32-core machine."""
POINTS_PER_CYCLE = 200
"""Grid points per drive cycle of every run: :func:`pzh.predict.pumping_point`'s triangular
charge (:func:`pzh.drives.triangular_charge`'s default)."""


class SweepError(InputError):
    """A sweep spec that cannot be run; the message names the file and key."""


@dataclass
class SweepSpec:
    """A validated sweep specification."""

    rig: str
    method: str
    parameters: dict[str, list[float]]
    log: dict[str, bool]
    operating: list[dict[str, Any]]
    outputs: list[str]
    samples: int = 16
    cycles: int = 3
    amplitude: float = 6.5e-3
    seed: int = 1
    levels: int = 4
    units: dict[str, str] = field(default_factory=dict)
    """SI base unit of each swept value given with one (rig overrides are written back with
    it, since rig files require units)."""
    source: Path | None = None
    raw: dict = field(default_factory=dict)

    @property
    def digest(self) -> str:
        """Hash of everything that decides the cases (a resumed sweep must match it)."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True).encode()).hexdigest()[:16]


def _si(value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise SweepError(f"{where}: expected a number, got {value!r}")
    if isinstance(value, int | float):
        return float(value)
    try:
        return float(registry().Quantity(str(value)).to_base_units().magnitude)
    except Exception:
        raise SweepError(f"{where}: cannot read {value!r} as a number with units "
                         "(e.g. 0.02, \"50 ms\", \"0.38 Pa*s\")") from None


def _checked(name: str, value: Any, src: str, rig: str) -> float:
    """A swept value in SI units, checked as it would be where it enters: a model parameter
    or the transition time by :func:`pzh.parameters.check_parameter`, the drive's amplitude
    as a charge > 0, a rig key by loading the rig with it (a value with a unit must have the
    key's dimension; a bare number is SI)."""
    from pzh.parameters import ParameterError, check_parameter, known

    where = f"{src}: amplitude" if name == "amplitude" else f"{src}: parameters.{name}"
    if name == "amplitude":
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise SweepError(f"{where}: {value!r}: give a charge, e.g. \"6.5 mC\"")
        try:
            q = float(value) if not isinstance(value, str) else \
                parse_quantity(value, "charge", key=where)
        except UnitError as exc:
            raise SweepError(str(exc)) from None
        if not (math.isfinite(q) and q > 0):
            raise SweepError(f"{where}: {value!r}: the charge must be > 0, e.g. \"6.5 mC\"")
        return q
    if known(name):
        try:
            return check_parameter(name, value, f"{src}: parameters")
        except ParameterError as exc:  # named as the file writes it: parameters.KEY
            raise SweepError(str(exc).replace(f"{src}: parameters: {name}",
                                              f"{where}", 1)) from None
    from pzh.rig import RigError, load_rig

    try:
        load_rig(rig, {name: value}, origin=f"{src}: parameters")
    except RigError as exc:
        lines = str(exc).splitlines()
        said = [ln.strip().removeprefix(f"{name}:").strip() for ln in lines[1:]
                if ln.strip().startswith(f"{name}:")]
        reason = said[0] if said else "; ".join(ln.strip() for ln in lines)
        raise SweepError(f"{where} = {value!r}: {reason}") from None
    if isinstance(value, str):
        try:
            registry().Quantity(value)
        except Exception:  # the rig took it: a choice such as fluid.air_law = "linear"
            raise SweepError(f"{where}: {value!r} is a choice, not a number; a sweep varies "
                             "numbers: run one sweep per choice, each on a rig file that "
                             f"sets {name} (base = \"{rig}\")") from None
    return _si(value, where)


def _rig_keys(rig_name: str) -> set[str]:
    """Swept keys that change the rig itself (``--set`` keys that are not model parameters)."""
    p_names, settable = _parameter_names(rig_name)
    return settable - p_names - set(SPECIAL)


@functools.lru_cache(maxsize=8)
def _parameter_names(rig_name: str) -> tuple[frozenset[str], frozenset[str]]:
    from pzh.model import parameter_defaults
    from pzh.rig import load_rig, settable_keys

    return frozenset(parameter_defaults(load_rig(rig_name))), frozenset(settable_keys())


def spec_from_dict(raw: dict, source: Path | None = None) -> SweepSpec:
    """Validate a sweep spec given as a dict (the parsed TOML); see the module docstring."""
    src = str(source) if source else "sweep spec"
    from pzh.schema import SweepFile, check

    if not raw:
        raise SweepError(f"{src}: the file is empty; give at least [operating] or "
                         "[parameters] (see pzh.sweep)")
    if "fit" in raw or "experiments" in raw or "summaries" in raw:
        raise SweepError(f"{src}: this is a fit spec ([fit], [[experiments]]), not a sweep "
                         f"spec; run pzh fit {src}, or write a sweep spec (see docs/predict.md)")
    if "experiment" in raw or "columns" in raw:
        raise SweepError(f"{src}: this is an experiment description ([experiment], "
                         f"[columns]), not a sweep spec; run pzh inspect {src}, or write a "
                         "sweep spec (see docs/predict.md)")
    check(SweepFile, raw, src, SweepError)
    known = {"rig", "method", "samples", "outputs", "cycles", "amplitude", "seed", "levels",
             "operating", "parameters", "log"}
    for k in raw:
        if k not in known:
            raise SweepError(f"{src}: unknown key {k!r}; keys are {', '.join(sorted(known))}")
    from pzh.rig import DEFAULT_RIG, RigError, rig_reference

    try:
        rig = rig_reference(str(raw.get("rig", DEFAULT_RIG)), source)
    except RigError as exc:
        raise SweepError(f"{src}: rig: {exc}") from None
    method = str(raw.get("method", "grid"))
    if method not in METHODS:
        raise SweepError(f"{src}: method = {method!r}; use one of {', '.join(METHODS)}")
    try:
        p_names, settable = _parameter_names(rig)
    except RigError as exc:
        raise SweepError(f"{src}: rig = {rig!r}: {exc}") from None
    params_raw = raw.get("parameters", {})
    if not isinstance(params_raw, dict) or (method != "grid" and not params_raw):
        raise SweepError(f"{src}: [parameters] must list at least one parameter for "
                         f"method = {method!r}")
    params: dict[str, list[float]] = {}
    units: dict[str, str] = {}
    for name, vals in params_raw.items():
        where = f"{src}: parameters.{name}"
        if name not in p_names and name not in settable and name not in SPECIAL:
            close = sorted(n for n in p_names | set(SPECIAL)
                           if n.split(".")[0] == name.split(".")[0])
            raise SweepError(f"{where}: unknown parameter; "
                             + (f"in this section: {', '.join(close)}" if close else
                                "use a model parameter (air.<group>, loss.<group>, ...), "
                                "valves.transition_time, amplitude or a --set key"))
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"{where}: give a list (grid: values; sobol/morris: [low, high])")
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            v = [_checked(name, x, src, rig) for x in vals]
        if said:  # once per swept key, not once per value
            warnings.warn(str(said[0].message), said[0].category, stacklevel=2)
        strs = [x for x in vals if isinstance(x, str)]
        if strs:
            units[name] = str(registry().Quantity(strs[0]).to_base_units().units)
        if method != "grid" and (len(v) != 2 or not v[0] < v[1]):
            raise SweepError(f"{where}: for method = {method!r} give [low, high] with "
                             f"low < high (got {vals!r})")
        params[name] = v
    log_raw = raw.get("log", {})
    if not isinstance(log_raw, dict) or any(not isinstance(v, bool) for v in log_raw.values()):
        raise SweepError(f"{src}: log: write a table of swept parameters, e.g. [log] "
                         "\"fluid.viscosity\" = true")
    log = dict(log_raw)
    for k, on in log.items():
        if k not in params:
            raise SweepError(f"{src}: log.{k}: not a swept parameter")
        if on and min(params[k]) <= 0:
            raise SweepError(f"{src}: log.{k}: a log scale needs values > 0")
    op = raw.get("operating", {})
    pats = op.get("pattern", ["offset25-BA"])
    freqs = op.get("freq_hz", [5.0])
    pats = [pats] if isinstance(pats, str) else list(pats)
    freqs = [freqs] if isinstance(freqs, int | float) else list(freqs)
    if not pats:
        raise SweepError(f"{src}: operating.pattern = []: give at least one pattern, e.g. "
                         "pattern = [\"offset25-BA\"]")
    if not freqs:
        raise SweepError(f"{src}: operating.freq_hz = []: give at least one frequency in Hz, "
                         "e.g. freq_hz = [5.0]")
    from pzh.valves import PatternError, parse_pattern

    patterns = []
    for p in pats:
        try:
            patterns.append(parse_pattern(p))
        except PatternError as exc:
            raise SweepError(f"{src}: operating.pattern: {exc}") from None
    for f in freqs:
        if not isinstance(f, int | float) or f <= 0:
            raise SweepError(f"{src}: operating.freq_hz: {f!r} must be a frequency > 0 in Hz")
    extra = set(op) - {"pattern", "freq_hz"}
    if extra:
        raise SweepError(f"{src}: operating.{sorted(extra)[0]}: unknown; use pattern, freq_hz")
    outputs = list(raw.get("outputs", ["speed_mm_s", "dx_per_cycle_um"]))
    if not outputs:
        raise SweepError(f"{src}: outputs = []: give at least one of {', '.join(OUTPUTS)}")
    for o in outputs:
        if o not in OUTPUTS:
            raise SweepError(f"{src}: outputs: {o!r} unknown; choose from {', '.join(OUTPUTS)}")
    held = [pt.name for pt in patterns if not pt.is_pumping]
    motion = [o for o in outputs if o in PUMPING_OUTPUTS]
    if held and motion:
        raise SweepError(
            f"{src}: operating.pattern {held[0]!r} holds the valves (no pumping), but outputs "
            f"{', '.join(motion)}{'' if 'outputs' in raw else ' (the default)'} are the net "
            "motion of pumping; use a pumping pattern (onset50, offset25, duty:B=...,A=...) "
            f"or outputs from {', '.join(o for o in OUTPUTS if o not in PUMPING_OUTPUTS)}")
    if method == "grid" and ("samples" in raw or "levels" in raw or log):
        key = "samples" if "samples" in raw else "levels" if "levels" in raw else "[log]"
        raise SweepError(f"{src}: {key} is used by sobol and morris sampling only; a grid runs "
                         "every combination of the [parameters] lists: remove it")
    samples = int(raw.get("samples", 16))
    if method == "sobol" and (samples < 2 or samples & (samples - 1)):
        raise SweepError(f"{src}: samples = {samples}: Sobol' sampling needs a power of 2 "
                         "(e.g. 16, 64, 256)")
    _check_run_count(src, method, params, samples, len(pats) * len(freqs))
    cycles = int(raw.get("cycles", 3))
    amplitude = _checked("amplitude", raw.get("amplitude", 6.5e-3), src, rig)
    _check_drives(src, rig, freqs, cycles, amplitude, params)
    return SweepSpec(
        rig=rig, method=method, parameters=params, log=log,
        operating=[{"pattern": p, "freq_hz": float(f)} for p in pats for f in freqs],
        outputs=outputs, samples=samples, cycles=cycles, amplitude=amplitude,
        seed=int(raw.get("seed", 1)), levels=int(raw.get("levels", 4)), units=units,
        source=source,
        raw=raw,
    )


def _check_run_count(src: str, method: str, params: dict[str, list[float]], samples: int,
                     points: int) -> None:
    """Refuse a sweep of more than :data:`MAX_RUNS` runs, naming what makes them."""
    d = len(params)
    if method == "grid":
        sets = math.prod(len(v) for v in params.values())
        what = ("[parameters] lists of " + " x ".join(str(len(v)) for v in params.values())
                + " values" if params else "no parameters")
        fix = "fewer values per parameter or fewer operating points"
    elif method == "sobol":
        sets = samples * (d + 2)
        what = f"samples = {samples} with {d} parameters ({samples} x {d + 2} sets)"
        fix = "a smaller power of 2 for samples"
    else:
        sets = samples * (d + 1)
        what = f"samples = {samples} trajectories of {d + 1} sets"
        fix = "fewer samples (trajectories)"
    runs = sets * points
    if runs > MAX_RUNS:
        raise SweepError(f"{src}: {what} at {points} operating point(s) make {runs} runs, "
                         f"more than {MAX_RUNS}; give {fix}")


def _check_drives(src: str, rig: str, freqs: list[float], cycles: int, amplitude: float,
                  params: dict[str, list[float]]) -> None:
    """The drive of every operating point through :func:`pzh.drives.check_request`, at the
    largest amplitude the sweep runs, before any run. (A transition time too long for an
    operating point's half period is not refused: that point's row says the valves cannot
    follow, as ``pzh predict`` does; the swept values themselves are checked as
    parameters.)"""
    from pzh.drives import check_request
    from pzh.rig import RigError

    try:
        base = _rig(rig, ())
    except RigError as exc:
        raise SweepError(f"{src}: rig: {exc}") from None
    amp_key = "parameters.amplitude (largest)" if "amplitude" in params else "amplitude"
    amp = max(params["amplitude"]) if "amplitude" in params else amplitude
    for f in freqs:
        keys = {"amplitude": f"{src}: {amp_key}", "freq": f"{src}: operating.freq_hz",
                "cycles": f"{src}: cycles", "points_per_cycle": f"{src}: points per cycle"}
        try:
            check_request(base.stack, amp, float(f), cycles=cycles,
                          points_per_cycle=POINTS_PER_CYCLE, name=keys.__getitem__)
        except InputError as exc:
            raise SweepError(str(exc)) from None


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file."""
    p = Path(path)
    return spec_from_dict(read_toml(p, SweepError, "sweep spec (TOML)"), p)


# ------------------------------------------------------------------------------ sampling


def problem(spec: SweepSpec) -> dict:
    """The SALib problem: bounds in the sampling space (log10 where ``log`` is set)."""
    names = list(spec.parameters)
    bounds = [[math.log10(v) for v in spec.parameters[n]] if spec.log.get(n)
              else spec.parameters[n] for n in names]
    return {"num_vars": len(names), "names": names, "bounds": bounds}


def sample_matrix(spec: SweepSpec) -> np.ndarray:
    """Parameter sets, one row each, in physical units (columns: ``spec.parameters``)."""
    names = list(spec.parameters)
    if spec.method == "grid":
        if not names:
            return np.zeros((1, 0))
        return np.array(list(itertools.product(*(spec.parameters[n] for n in names))))
    prob = problem(spec)
    if spec.method == "sobol":
        from SALib.sample import sobol

        X = sobol.sample(prob, spec.samples, calc_second_order=False, seed=spec.seed)
    else:
        from SALib.sample import morris

        X = morris.sample(prob, spec.samples, num_levels=spec.levels, seed=spec.seed)
    for j, n in enumerate(names):
        if spec.log.get(n):
            X[:, j] = 10.0 ** X[:, j]
    return X


def cases(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every case: operating point x parameter set, with a stable integer ``case`` id."""
    X = sample_matrix(spec)
    names = list(spec.parameters)
    out = []
    for k, (op, row) in enumerate(itertools.product(spec.operating, X)):
        out.append({"case": k, **op, **{n: float(v) for n, v in zip(names, row, strict=True)}})
    return out


# ------------------------------------------------------------------------------ one case


@functools.lru_cache(maxsize=8)
def _rig(name: str, overrides: tuple[tuple[str, str], ...]):
    """The rig with ``--set``-style overrides, loaded once per process and combination."""
    from pzh.rig import load_rig

    with warnings.catch_warnings():  # said once, when the spec was loaded
        warnings.simplefilter("ignore")
        return load_rig(name, dict(overrides) or None)


def run_case(spec: SweepSpec, case: dict[str, Any]) -> dict[str, Any]:
    """Simulate one case (in whatever process runs it) and return its row."""
    from pzh.predict import pumping_point

    t0 = time.perf_counter()
    values = {n: case[n] for n in spec.parameters}
    rig_keys = _rig_keys(spec.rig)
    overrides = {k: v for k, v in values.items() if k in rig_keys}
    params = {k: v for k, v in values.items() if k not in overrides and k != "amplitude"}
    rig = _rig(spec.rig, tuple(sorted((k, f"{v!r} {spec.units.get(k, '')}".strip())
                                      for k, v in overrides.items())))
    res = pumping_point(rig, case["pattern"], case["freq_hz"], params, spec.cycles,
                        values.get("amplitude", spec.amplitude))
    got = res.row()
    row = {**case, **{o: got[o] for o in spec.outputs}, "overlap": res.overlap,
           "limits_exceeded": res.limits_exceeded, "status": res.status,
           "seconds": time.perf_counter() - t0, "worker": os.getpid()}
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in row.items()}


# ------------------------------------------------------------------------------ backends


def run_chunk(fn: Callable[[SweepSpec, dict], dict], spec: SweepSpec,
              chunk: list[dict]) -> list[dict]:
    """One task: a few cases in a row (amortises the per-task cost of the backends)."""
    return [fn(spec, c) for c in chunk]


def run_chunk_in_worker(fn: Callable[[SweepSpec, dict], dict], spec: SweepSpec,
                        chunk: list[dict]) -> list[dict]:
    """:func:`run_chunk` in a worker process or thread: its compiled loops on one thread, as
    the workers already share the cores (two workers on two cores, a 50 Hz modal run each:
    3.8 s against 4.6-5.4 s for six runs)."""
    import numba

    numba.set_num_threads(1)
    return run_chunk(fn, spec, chunk)


def chunked(todo: list[dict], jobs: int, size: int | None = None) -> list[list[dict]]:
    """Cases in tasks of ``size`` (default: enough tasks for ~8 per worker, at most 8 cases
    each, so that progress stays smooth and a lost worker costs little)."""
    if size is None:
        size = max(1, min(8, len(todo) // (8 * max(jobs, 1))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


def _serial(fn, spec, chunks, retries, jobs) -> Iterator[list[dict]]:
    for ch in chunks:
        yield run_chunk(fn, spec, ch)


def _failed(chunk: list[dict], why: str) -> list[dict]:
    return [{**c, "status": f"failed: {why}"} for c in chunk]


def _local(fn, spec, chunks, retries, jobs) -> Iterator[list[dict]]:
    import multiprocessing as mp

    pending = dict(enumerate(chunks))
    tries = dict.fromkeys(pending, 0)
    while pending:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(run_chunk_in_worker, fn, spec, ch): k
                    for k, ch in pending.items()}
            try:
                while futs:
                    finished, _ = wait(futs, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        k = futs.pop(fut)
                        try:
                            rows = fut.result()
                        except BrokenProcessPool:
                            raise
                        except Exception as exc:  # noqa: BLE001 - the task's own failure
                            tries[k] += 1
                            if tries[k] <= retries:
                                futs[ex.submit(run_chunk_in_worker, fn, spec, pending[k])] = k
                                continue
                            rows = _failed(pending[k], str(exc))
                        pending.pop(k)
                        yield rows
            except BrokenProcessPool:  # a worker died: new pool, its tasks run again
                for k in pending:
                    tries[k] += 1
                for k in [k for k in pending if tries[k] > retries + 2]:
                    yield _failed(pending.pop(k), "worker died repeatedly")


def _quiet_dask_logs() -> None:
    import logging

    for name in ("distributed", "distributed.nanny", "distributed.worker",
                 "distributed.scheduler", "distributed.core", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _dask(fn, spec, chunks, retries, jobs, scheduler) -> Iterator[list[dict]]:
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    if scheduler is None:
        _quiet_dask_logs()
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=50)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        keys = [f"pzh-{spec.digest}-{ch[0]['case']}-{len(ch)}" for ch in chunks]
        futs = client.map(run_chunk_in_worker, [fn] * len(chunks), [spec] * len(chunks), chunks,
                          retries=retries, pure=False, key=keys)
        by_key = dict(zip(keys, chunks, strict=True))
        for fut in dask_completed(futs):
            try:
                rows = fut.result()
            except Exception as exc:  # noqa: BLE001 - retries exhausted for this task
                rows = _failed(by_key[fut.key], str(exc))
            fut.release()
            yield rows
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------ driver


@dataclass
class SweepRun:
    """What a sweep did: the table and how it got there."""

    table: pd.DataFrame
    ran: int
    resumed: int
    wall_s: float
    backend: str
    out_dir: Path | None
    indices: pd.DataFrame | None = None


def _read_journal(path: Path) -> dict[int, dict]:
    done: dict[int, dict] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by an interruption: that case runs again
        done[int(row["case"])] = row
    return done


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path | None = None,
    backend: Backend = "local",
    jobs: int | None = None,
    scheduler: str | None = None,
    retries: int = 2,
    progress: bool = True,
    on_row: Callable[[dict, int], None] | None = None,
    case_function: Callable[[SweepSpec, dict], dict] = run_case,
    chunk_size: int | None = None,
) -> SweepRun:
    """Run every case of ``spec`` not already in ``out_dir``'s journal and return the table.

    ``on_row(row, n_done)`` is called in this process after each result is journalled (for
    progress displays and tests). ``case_function`` must be importable by the workers.
    Cases travel in tasks of ``chunk_size`` (default: see :func:`chunked`).
    """
    t0 = time.perf_counter()
    all_cases = cases(spec)
    out = Path(out_dir) if out_dir is not None else None
    done: dict[int, dict] = {}
    journal = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        meta = out / "sweep.json"
        if meta.exists():
            old = json.loads(meta.read_text())
            if old.get("digest") != spec.digest:
                raise SweepError(f"{out}: holds results of a different sweep (spec digest "
                                 f"{old.get('digest')}, this one {spec.digest}); use another "
                                 "--out or delete the directory")
        else:
            write_atomic(meta, lambda p: p.write_text(json.dumps(
                {"digest": spec.digest, "spec": spec.raw, "cases": len(all_cases)}, indent=1)))
        journal = out / "results.jsonl"
        done = _read_journal(journal)
    resumed = len(done)
    todo = [c for c in all_cases if c["case"] not in done]
    jobs = jobs or os.cpu_count() or 1
    runners = {"serial": _serial, "local": _local, "dask": _dask}
    if backend not in runners:
        raise SweepError(f"backend {backend!r}: use serial, local or dask")
    extra = (scheduler,) if backend == "dask" else ()
    tasks = chunked(todo, jobs, chunk_size)
    batches: Iterator[list[dict]] = runners[backend](case_function, spec, tasks, retries,
                                                     jobs, *extra)
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(all_cases), initial=resumed, unit="sim", desc=f"sweep {backend}")
    fh = journal.open("a") if journal is not None else None
    ran = 0
    try:
        for batch in batches:
            if fh is not None:
                fh.write("".join(json.dumps(row) + "\n" for row in batch))
                fh.flush()
                os.fsync(fh.fileno())
            for row in batch:
                done[int(row["case"])] = row
                ran += 1
                if on_row is not None:
                    on_row(row, len(done))
            if bar is not None:
                bar.update(len(batch))
    finally:
        if fh is not None:
            fh.close()
        if bar is not None:
            bar.close()
        batches.close()
    table = pd.DataFrame([done[k] for k in sorted(done)])
    indices = analyse(spec, table) if spec.method in ("sobol", "morris") else None
    if out is not None:
        write_atomic(out / "results.csv", lambda p: table.to_csv(p, index=False))
        write_atomic(out / "results.parquet", lambda p: table.to_parquet(p, index=False))
        if indices is not None:
            write_atomic(out / "indices.csv", lambda p: indices.to_csv(p, index=False))
    return SweepRun(table=table, ran=ran, resumed=resumed, wall_s=time.perf_counter() - t0,
                    backend=backend, out_dir=out, indices=indices)


def analyse(spec: SweepSpec, table: pd.DataFrame) -> pd.DataFrame:
    """SALib indices per operating point and output (Sobol: S1, ST with confidence;
    Morris: mu*, sigma). Failed cases (NaN outputs) make the indices NaN, not wrong."""
    prob = problem(spec)
    names = prob["names"]
    X = sample_matrix(spec)
    rows = []
    for op in spec.operating:
        sel = table[(table.pattern == op["pattern"]) & (table.freq_hz == op["freq_hz"])]
        sel = sel.sort_values("case")
        if len(sel) != X.shape[0]:
            continue  # incomplete (interrupted) operating point
        for o in spec.outputs:
            Y = sel[o].to_numpy(dtype=float)
            base = {**op, "output": o}
            if not np.all(np.isfinite(Y)):
                rows += [{**base, "parameter": n} for n in names]
                continue
            if spec.method == "sobol":
                from SALib.analyze import sobol

                Si = sobol.analyze(prob, Y, calc_second_order=False, seed=spec.seed)
                rows += [{**base, "parameter": n, "S1": Si["S1"][j],
                          "S1_conf": Si["S1_conf"][j], "ST": Si["ST"][j],
                          "ST_conf": Si["ST_conf"][j]} for j, n in enumerate(names)]
            else:
                from SALib.analyze import morris

                Xs = X.copy()
                for j, n in enumerate(names):
                    if spec.log.get(n):
                        Xs[:, j] = np.log10(Xs[:, j])
                Si = morris.analyze(prob, Xs, Y, num_levels=spec.levels, seed=spec.seed)
                rows += [{**base, "parameter": n, "mu_star": Si["mu_star"][j],
                          "mu_star_conf": Si["mu_star_conf"][j], "sigma": Si["sigma"][j]}
                         for j, n in enumerate(names)]
    return pd.DataFrame(rows)
