"""Predictions from a rig and (optionally) identified parameters.

- :func:`pumping_point`: one operating point (pattern, frequency, drive amplitude, load):
  steady displacement per cycle, return, speed, peak voltage/current against the amplifier's
  limits, electrical energy in, hydraulic work out and efficiency per cycle. Every other
  prediction and every sweep case (:mod:`pzh.sweep`) goes through it.
- :func:`performance_curve`: speed and displacement per cycle against frequency for timing
  patterns and directions (thesis fig. 5.39, 5.46, 5.66-5.68) with the overlap-free limit
  of each pattern (table 5.3, sec. 2.7); :func:`performance_bands` adds bands from the
  fitted parameters' covariance by sampling.
- :func:`optimise_timing`: the valve phase and duty that maximise speed at one frequency for
  a given transition time.
- :func:`force_curve` and :func:`blocked_force`: output against a constant opposing load
  force (thesis sec. 6.1 names the blocked force but did not measure it).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import minimize

from pzh.drives import triangular_charge
from pzh.files import save_figure
from pzh.metrics import displacement_per_cycle, pumping_speed, return_per_cycle
from pzh.model import ModelOptions, UnitModel, build_model
from pzh.parameters import is_drive_parameter
from pzh.rig import Rig
from pzh.simulate import SimulationError, simulate, stack_voltage_check
from pzh.valves import (
    Pattern,
    PatternError,
    make_schedule,
    overlap_free_limit,
    parse_pattern,
    split_timing,
)

FIT_STATUSES = ("converged", "stopped at", "interrupted")
"""How the statuses ``pzh fit`` writes begin (a fit that stopped keeps its best point)."""


def params_from_result(path: str | Path) -> dict[str, float]:
    """Estimates and fixed values of a ``result.json`` written by ``pzh fit``."""
    doc = json.loads(Path(path).read_text())
    if "status" not in doc:
        raise ValueError("it has no status (pzh fit writes one: converged, stopped at ..., "
                         "interrupted ...)")
    status = doc["status"]
    if not isinstance(status, str) or not status.startswith(FIT_STATUSES):
        raise ValueError(f"status {status!r} is not one pzh fit writes")
    if not doc["parameters"]:
        raise ValueError("parameters is empty: the result holds no estimate")
    for k, v in doc["parameters"].items():
        if not isinstance(v, dict) or "estimate" not in v:
            raise ValueError(f"parameters.{k} has no estimate")
    fixed = doc.get("fixed", {})
    every = {k: v["estimate"] for k, v in doc["parameters"].items()}
    for table, values in (("fixed", fixed), ("parameters", every)):
        for k, v in values.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{table}.{k} = {v!r} is not a finite number")
    # drive gains and lags belong to their experiments, not to a rig
    estimates = {k: v for k, v in every.items() if not is_drive_parameter(k)}
    both = sorted(set(fixed) & set(estimates))
    if both:
        raise ValueError(f"{both[0]} is both fixed and estimated")
    return {k: float(v) for k, v in {**fixed, **estimates}.items()}


def _transform(doc: dict, name: str) -> str:
    """How a fitted parameter was estimated (``log`` or ``linear``): from the result, or
    for results written before pzh recorded it, from its interval (symmetric = linear)."""
    v = doc["parameters"][name]
    if "transform" in v:
        return v["transform"]
    lo, hi = v["interval95"]
    est = v["estimate"]
    return "log" if lo > 0 and abs(lo * hi - est * est) < 1e-6 * est * est else "linear"


def parameter_samples(path: str | Path, n: int, seed: int = 0) -> list[dict[str, float]]:
    """``n`` parameter sets drawn from the Gauss-Newton covariance of a fit result.

    The fit's covariance lives in its transformed space (log for positive parameters, see
    :mod:`pzh.identify`), so samples are drawn there, from a normal distribution with the
    reported correlation and standard errors, and mapped back: a log-transformed air
    fraction stays positive. Fixed values of the fit are added to every set. A parameter
    the fit could not determine (an infinite standard error: no test depended on it) is
    held at its estimate, since the covariance says nothing of it.
    """
    doc = json.loads(Path(path).read_text())
    names = doc["correlation"]["names"]
    C = np.array(doc["correlation"]["matrix"], dtype=float)
    mean, sd, logs = [], [], []
    for nme in names:
        v = doc["parameters"][nme]
        log = _transform(doc, nme) == "log"
        logs.append(log)
        mean.append(math.log(v["estimate"]) if log else v["estimate"])
        sd.append(v["std_error"] / v["estimate"] if log else v["std_error"])
    sd_a = np.where(np.isfinite(sd), sd, 0.0)
    cov = C * np.outer(sd_a, sd_a)
    rng = np.random.default_rng(seed)
    draws = rng.multivariate_normal(np.array(mean), cov, size=n, method="eigh")
    fixed = {k: float(v) for k, v in doc.get("fixed", {}).items()}
    return [{**fixed, **{nme: float(math.exp(x) if lg else x)
                         for nme, x, lg in zip(names, row, logs, strict=True)
                         if not is_drive_parameter(nme)}}
            for row in draws]


_MODELS: dict[str, UnitModel] = {}
"""Per-process memo of built pumping models, keyed by the rig's JSON (at most 8)."""


def pumping_model(rig: Rig) -> UnitModel:
    """The pumping DAE of ``rig``, built once per process and rig (model building is the
    costly part of a short prediction; sweeps call this in every worker)."""
    key = rig.model_dump_json()
    if key not in _MODELS:
        if len(_MODELS) >= 8:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = build_model(rig, ModelOptions(pumping=True))
    return _MODELS[key]


def _cycle_integral(t: np.ndarray, y: np.ndarray, t0: float) -> float:
    m = t >= t0 - 1e-12
    return float(np.trapezoid(y[m], t[m]))


@dataclass(frozen=True)
class OperatingPoint:
    """Steady pumping at one operating point (:func:`pumping_point`): the last simulated
    cycle. Metrics are NaN, and ``status`` says why, where the valves cannot follow the
    pattern or the integrator fails."""

    pattern: str
    freq_hz: float
    overlap_free_limit_hz: float  # the highest frequency without valve overlap [Hz]
    dx_per_cycle_um: float = math.nan  # the piston's net displacement a cycle [um]
    return_um: float = math.nan  # its travel back within the cycle [um]
    speed_mm_s: float = math.nan  # :func:`pzh.metrics.pumping_speed` [mm/s]
    overlap: bool | float = math.nan  # the valves were both open at some time (NaN: failed)
    # (the fields are named as the CSV columns of pzh predict, units included)
    max_voltage_V: float = math.nan  # noqa: N815
    max_current_A: float = math.nan  # noqa: N815
    limits_exceeded: str = ""  # "voltage", "current" or both, comma-separated
    electrical_energy_mJ: float = math.nan  # noqa: N815  (delivered while V I > 0)
    hydraulic_work_mJ: float = math.nan  # noqa: N815  ((A_B p_B - A_A p_A) v_c a cycle)
    efficiency: float = math.nan  # their ratio
    min_pressure_kPa: float = math.nan  # noqa: N815  (the lowest node's, absolute)
    status: str = "ok"

    def row(self) -> dict[str, float | str | bool]:
        """The point as a table row (a pandas DataFrame's, a sweep's)."""
        return dataclasses.asdict(self)


def pumping_point(
    rig: Rig,
    pattern: str | Pattern,
    freq: float,
    params: dict[str, float] | None = None,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
    transition_time: float | None = None,
    load_force: float = 0.0,
) -> OperatingPoint:
    """Steady pumping at one operating point; the last of ``cycles`` cycles is taken as steady.

    ``load_force`` [N] opposes the pumping direction (it sets ``load.force`` with the sign
    of the direction). ``params`` may hold model parameters and
    ``valves.transition_time``. Returns NaN metrics (and ``status``) where the valves cannot
    follow the pattern or the integrator fails.

    Per cycle: ``electrical_energy_mJ`` is what the amplifier delivers while ``V I > 0``
    (it is not assumed to take energy back), ``hydraulic_work_mJ`` is the work of the
    pressure difference on the output piston (``(A_B p_B - A_A p_A) v_c``) and
    ``efficiency`` their ratio. ``limits_exceeded`` names ``voltage`` and/or ``current``
    when the stack's amplifier limits (``stack.max_voltage``, ``stack.max_current``) are
    passed.
    """
    pattern = pattern if isinstance(pattern, Pattern) else parse_pattern(pattern)
    model_params, timing = split_timing(params)
    t_tr = timing.get("valves.transition_time", transition_time)
    sign = 1.0 if pattern.direction != "AB" else -1.0
    if load_force:
        model_params["load.force"] = sign * load_force
    t_nom = t_tr if t_tr is not None else rig.valves.transition_time
    where = dict(pattern=pattern.name, freq_hz=float(freq),
                 overlap_free_limit_hz=overlap_free_limit(pattern, t_nom)
                 if pattern.is_pumping else np.nan)
    model = pumping_model(rig)
    d = triangular_charge(float(freq), amplitude, cycles=cycles)
    try:
        sched = make_schedule(pattern, rig, float(freq), d.duration, t_tr)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = simulate(model, d, valves=sched, params=model_params)
    except (PatternError, SimulationError) as exc:
        return OperatingPoint(**where, status=f"{type(exc).__name__}: {exc}")
    dx = displacement_per_cycle(r.t, r.xc_um, float(freq))[-1]
    ret = return_per_cycle(r.t, r.xc_um, float(freq), sign)[-1]
    t0 = float(r.t[-1]) - 1.0 / freq
    V, current = r["voltage_V"], r["current_A"]
    e_in = _cycle_integral(r.t, np.maximum(V * current, 0.0), t0)
    w_h = _cycle_integral(r.t, r["pressure_force_N"] * r["vc_mm_s"] * 1e-3, t0)
    vmax, imax = float(np.abs(V).max()), float(np.abs(current).max())
    voltage_warning, _ = stack_voltage_check(rig.stack, np.asarray(V), level_known=False)
    exceeded = (["voltage"] if voltage_warning else []) + \
        (["current"] if imax > rig.stack.max_current else [])
    return OperatingPoint(
        **where, dx_per_cycle_um=float(dx), return_um=float(ret),
        speed_mm_s=pumping_speed(r.t, r.xc_um, float(freq)),
        overlap=any(m == "overlap" for _, _, m in r.modes),
        max_voltage_V=vmax, max_current_A=imax, limits_exceeded=",".join(exceeded),
        electrical_energy_mJ=e_in * 1e3, hydraulic_work_mJ=w_h * 1e3,
        efficiency=w_h / e_in if e_in > 0 else np.nan,
        min_pressure_kPa=min(r.min_pressures().values()) / 1e3)


def performance_curve(
    rig: Rig,
    patterns: list[str],
    freqs: np.ndarray,
    params: dict[str, float] | None = None,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
    transition_time: float | None = None,
) -> pd.DataFrame:
    """:func:`pumping_point` for every pattern and frequency, one row each.

    Frequencies the valves cannot follow (transition time over half a period) are listed
    with NaN.
    """
    rows = [pumping_point(rig, pat, float(f), params, cycles, amplitude, transition_time).row()
            for pat in patterns for f in freqs]
    return pd.DataFrame(rows)


def performance_bands(
    rig: Rig,
    result: str | Path,
    patterns: list[str],
    freqs: np.ndarray,
    samples: int = 30,
    seed: int = 0,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
) -> pd.DataFrame:
    """Performance at the fitted estimate with 2.5-97.5 % bands of speed and displacement per
    cycle from ``samples`` parameter sets drawn from the fit's covariance."""
    base = performance_curve(rig, patterns, freqs, params_from_result(result), cycles,
                             amplitude)
    draws = [performance_curve(rig, patterns, freqs, ps, cycles, amplitude)
             for ps in parameter_samples(result, samples, seed)]
    for col in ("speed_mm_s", "dx_per_cycle_um"):
        stack = np.vstack([d[col].to_numpy(dtype=float) for d in draws])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            base[f"{col}_lo"] = np.nanpercentile(stack, 2.5, axis=0)
            base[f"{col}_hi"] = np.nanpercentile(stack, 97.5, axis=0)
    base["band_samples"] = samples
    return base


# ------------------------------------------------------------------------------ timing


def duty_pattern(phase: float, duty: float, direction: str = "BA") -> str:
    """Symmetric timing: the first valve open for ``duty`` of the period from ``phase``, the
    other half a period later (``duty:`` pattern string).

    >>> duty_pattern(0.2, 0.25)
    'duty:B=0.2000-0.4500,A=0.7000-0.9500'
    """
    first, second = ("B", "A") if direction == "BA" else ("A", "B")
    a0 = phase % 1.0
    a1 = (phase + 0.5) % 1.0
    return (f"duty:{first}={a0:.4f}-{a0 + duty:.4f},{second}={a1:.4f}-{a1 + duty:.4f}")


@dataclass
class TimingOptimum:
    """Best symmetric valve timing found at one frequency."""

    freq_hz: float
    transition_time_s: float
    phase: float
    duty: float
    pattern: str
    speed_mm_s: float
    evaluations: int
    table: pd.DataFrame  # every evaluated (phase, duty, speed)


def optimise_timing(
    rig: Rig,
    freq: float,
    transition_time: float | None = None,
    params: dict[str, float] | None = None,
    direction: str = "BA",
    grid: int = 6,
    cycles: int = 3,
    amplitude: float = 6.5e-3,
) -> TimingOptimum:
    """The valve phase and duty (fractions of the period) that maximise the pumping speed.

    A ``grid x grid`` scan over phase in [0, 1) and duty in (0.05, 0.5] (the speed surface has
    kinks where valve modes start or stop, so a local method alone can stall), then
    Nelder-Mead from the best grid point. Timings the valves cannot follow score zero.
    """
    t_tr = transition_time if transition_time is not None else rig.valves.transition_time
    seen: list[dict] = []

    def speed(x) -> float:
        phase, duty = float(x[0]) % 1.0, float(np.clip(x[1], 0.05, 0.5))
        pat = duty_pattern(phase, duty, direction)
        r = pumping_point(rig, pat, freq, params, cycles, amplitude, t_tr)
        s = r.speed_mm_s
        s = 0.0 if not np.isfinite(s) else s * (1.0 if direction == "BA" else -1.0)
        seen.append({"phase": phase, "duty": duty, "speed_mm_s": s})
        return s

    phases = np.arange(grid) / grid
    duties = np.linspace(0.05, 0.5, grid)
    best = max(((p, d) for p in phases for d in duties), key=speed)
    minimize(lambda x: -speed(x), np.array(best), method="Nelder-Mead",
                   options={"xatol": 5e-3, "fatol": 1e-4, "maxfev": 40,
                            "initial_simplex": [best, (best[0] + 0.08, best[1]),
                                                (best[0], best[1] - 0.06)]})
    table = pd.DataFrame(seen)
    top = table.loc[table.speed_mm_s.idxmax()]
    return TimingOptimum(freq_hz=float(freq), transition_time_s=float(t_tr),
                         phase=float(top.phase), duty=float(top.duty),
                         pattern=duty_pattern(top.phase, top.duty, direction),
                         speed_mm_s=float(top.speed_mm_s), evaluations=len(seen),
                         table=table)


# ------------------------------------------------------------------------------ load


def force_curve(
    rig: Rig,
    pattern: str,
    freq: float,
    forces: np.ndarray,
    params: dict[str, float] | None = None,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
) -> pd.DataFrame:
    """Pumping against a constant opposing load force [N], one row per force."""
    rows = []
    for F in forces:
        r = pumping_point(rig, pattern, freq, params, cycles, amplitude, load_force=float(F))
        rows.append({"load_force_N": float(F), **r.row(),
                     "load_power_mW": float(F) * abs(r.speed_mm_s)})
    return pd.DataFrame(rows)


@dataclass
class LoadLimit:
    """The largest opposing load the unit pumps against at one operating point."""

    force: float  # [N], the largest load found to pump without cavitation
    limited_by: str  # "stall" (displacement per cycle reaches 0) or "cavitation"
    dx_free_um: float  # displacement per cycle without load
    resolution: float = 0.0  # [N]: at force + resolution the unit was seen to fail


def blocked_force(
    rig: Rig,
    pattern: str,
    freq: float,
    params: dict[str, float] | None = None,
    cycles: int = 4,
    amplitude: float = 6.5e-3,
    steps: int = 16,
) -> LoadLimit:
    """The smallest opposing load force [N] at which steady pumping stops or a node cavitates.

    In a closed unit the chambers' mean pressure stays near the fill pressure ``p_i``, so a
    load near ``2 p_i A`` (``A`` the larger cylinder face) drives the low-pressure side to its
    vapour pressure; past that the lumped model (one liquid with dissolved air) is not valid
    (thesis sec. 6.1) and its displacement per cycle is erratic. The limit is the first root
    failure of ``min(dx/dx_0, (p_min - p_v)/(p_i - p_v)) > 0``: bracketed by a scan of
    ``steps`` loads up to ``min(2.5 p_i A, k_s x_o V_max A/A_p)`` (the stack's blocked force
    seen through the area ratio), then refined by bisection (not a root finder: near the
    limit the margin jumps), keeping a load that was simulated and pumps.
    """
    from pzh.network import build_network

    sign = 1.0 if parse_pattern(pattern).direction != "AB" else -1.0
    p_v, p_i = rig.fluid.vapour_pressure, rig.fluid.fill_pressure
    last: dict[str, float] = {}

    def margins(F: float) -> tuple[float, float]:
        r = pumping_point(rig, pattern, freq, params, cycles, amplitude, load_force=F)
        return sign * r.dx_per_cycle_um, (r.min_pressure_kPa * 1e3 - p_v) / (p_i - p_v)

    dx0, pm0 = margins(0.0)
    if not (dx0 > 0 and pm0 > 0):
        return LoadLimit(0.0, "stall" if not dx0 > 0 else "cavitation", dx0)

    def g(F: float) -> float:
        d, pm = margins(F)
        last.update(dx=d / dx0, p=pm)
        return min(d / dx0, pm)

    net = build_network(rig)
    area = max(net.piston_area(k) for k in ("cylinder.A", "cylinder.B") if k in net.pistons)
    stack_bound = (rig.stack.stiffness * rig.stack.x_o * rig.stack.max_voltage * area
                   / net.piston_area("pump"))
    f_hi = min(2.5 * p_i * area, stack_bound)
    lo = 0.0
    for F in np.linspace(0.0, f_hi, steps + 1)[1:]:
        hi = float(F)
        if not g(hi) > 0:
            failed = dict(last)
            while hi - lo > 1e-3 * f_hi:
                mid = 0.5 * (lo + hi)
                if g(mid) > 0:
                    lo = mid
                else:
                    hi, failed = mid, dict(last)
            why = "stall" if failed["dx"] <= failed["p"] else "cavitation"
            return LoadLimit(lo, why, dx0, hi - lo)
        lo = hi
    raise RuntimeError(f"pumping still moves the load at {f_hi:.0f} N without cavitation; "
                       "check the rig's fill pressure and load direction")


def plot_performance(df: pd.DataFrame, path: str | Path) -> Path:
    """Speed and displacement per cycle against frequency, one curve per pattern, with the
    2.5-97.5 % bands of :func:`performance_bands` shaded where the table has them."""
    from pzh.plots import subplots

    fig, (a, b) = subplots(2, 1, sharex=True, figsize=(8, 6))
    banded = False
    for pat, g in df.groupby("pattern"):
        for ax, col in ((a, "speed_mm_s"), (b, "dx_per_cycle_um")):
            ax.plot(g.freq_hz, g[col], "o-", label=pat)
            if f"{col}_lo" in g:
                ax.fill_between(g.freq_hz, g[f"{col}_lo"], g[f"{col}_hi"], alpha=0.25,
                                color=ax.lines[-1].get_color(), lw=0)
                banded = True
        lim = g.overlap_free_limit_hz.iloc[0]
        if g.freq_hz.min() <= lim <= g.freq_hz.max():
            a.axvline(lim, ls=":", color=a.lines[-1].get_color(), lw=1)
    a.set_ylabel("piston speed [mm/s]")
    b.set_ylabel("displacement per cycle [um]")
    b.set_xlabel("frequency [Hz]")
    for ax in (a, b):
        ax.grid(True, alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("performance (dotted: overlap-free limit, table 5.3"
                + ("; shaded: 95 % band from the fit's covariance)" if banded else ")"),
                fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)
