"""The fit specification: which experiments, which parameters are free (with bounds,
transforms and priors), which are held, and how each experiment's drive is taken.

A spec is TOML (docs/identification.md); :func:`load_spec` validates it completely before
anything is simulated, and every error names the file, the key and the fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pzh.amplifier import (
    LAG_MAX,
    LAG_MAX_PERIODS,
    DriveError,
    DriveEstimate,
    estimate_square_drive,
    phase_from_valve_commands,
    pool_time_constants,
    with_time_constant,
)
from pzh.errors import InputError
from pzh.identify.summaries import SummaryTest, Target, check_metric
from pzh.io import Experiment, ExperimentError, load_experiment
from pzh.model import parameter_defaults
from pzh.parameters import DriveParameter, ParameterError, check_parameter, is_drive_parameter
from pzh.rig import DEFAULT_RIG, Rig, RigError, load_rig, rig_identity, rig_reference
from pzh.schema import FitFile, check, check_fit_option
from pzh.steady import is_steady_value
from pzh.tomlfile import read_toml
from pzh.valves import TIMING_PARAMS, PatternError


class SpecError(InputError):
    """A fit specification is invalid; the message names the key and the fix."""


@dataclass(frozen=True)
class FreeParameter:
    name: str
    guess: float
    lower: float
    upper: float
    transform: str  # "log" or "linear"

    def to_phi(self, v: float) -> float:
        return math.log(v) if self.transform == "log" else v

    def from_phi(self, p: float) -> float:
        return math.exp(p) if self.transform == "log" else p


DRIVES = ("auto", "recorded", "voltage", "current-fit", "commanded", "square-current")


def drive_gain_name(path: Path) -> str:
    """Name of the drive-gain nuisance parameter of the experiment described in ``path``."""
    return DriveParameter("gain", Path(path).stem).name


def drive_delay_name(path: Path) -> str:
    """Name of the drive-delay nuisance parameter [s] of the experiment in ``path``: a
    shift of its drive against the estimate, where the phase came from the current."""
    return DriveParameter("delay", Path(path).stem).name


LAG_NAME = DriveParameter("lag").name
"""The amplifier's time constant [s] as a parameter of the fit: one amplifier behind every
test of a fit, its prior the tests' pooled estimate."""

PHASE_AGREEMENT = 5.0
"""How many standard errors the valve commands' phase may differ from the current's before
the current's is taken (the commands then do not follow the declared pattern's timing)."""
STATED_AGREEMENT = 5.0
"""A stated drive level and the current's estimate further apart than this many standard
deviations (the statement's tolerance and the estimate's error together) contradict each
other: the file is refused, not averaged (a current in A declared as mA reads 1000x off)."""


class DriveContradictionError(SpecError):
    """An experiment file whose stated drive and recorded current disagree: refused wherever
    the drive is read (a fit, and ``pzh inspect``)."""


@dataclass
class ExperimentSpec:
    path: Path
    weight: float = 1.0
    window: tuple[float, float] | None = None
    points_per_cycle: int = 100
    drive: str = "auto"
    """Where the model's drive comes from:

    - ``"auto"`` (default): a recorded current by ``"commanded"`` where the experiment file
      states the amplifier's setting (``[drive]``), else by ``"current-fit"``; a recorded
      charge as recorded; a stack voltage recorded alone by ``"voltage"``.
    - ``"commanded"``: the stated setting and the current's estimate combined (inverse
      variance), the phase from the current or, with ``phase = "valves"``, from the valve
      commands.
    - ``"recorded"``: the charge conditioned from the DAQ's columns (a current integrated,
      offset and drift removed: its random walk stays in the drive).
    - ``"voltage"``: the recorded stack voltage, driving a voltage-controlled stack (no gain).
    - ``"current-fit"``: the triangular charge of the square-wave current fitted to the
      current samples themselves (:func:`pzh.conditioning.estimate_square_drive`): unbiased,
      with a stated level error that the drive gain carries into the fit.
    - ``"square-current"``: a triangle fitted to the integrated charge (the random walk
      biases it; kept for comparison)."""
    drive_gain_sd: float | None = None
    """Standard deviation of the drive's gain (1 +- sd): above 0 the fit estimates a gain on
    this experiment's charge (``drive.gain[NAME]``) with that Gaussian prior, so the error of
    the drive is in the intervals instead of in the physical parameters. Unset: the level's
    relative standard error for ``"current-fit"`` (the noise's own figure), else 0; 0 holds
    the gain at 1."""
    drive_estimate: DriveEstimate | None = None  # "current-fit", "commanded": load_spec
    steady: bool | str | None = None
    """``True``: simulated in its periodic steady state (one period for every recorded
    cycle, :mod:`pzh.steady`); ``False``: from rest; ``"auto"``: decided from the recording
    (its first two cycles against the noise). None: the experiment file's ``steady``
    (``"auto"`` where it states none)."""
    drive_delay_sd: float = 0.0
    """Standard deviation [s] of the drive's delay: above 0 the fit estimates a shift
    ``drive.delay[NAME]`` with that prior (the estimate's error where the phase came from
    the current; 0, held, where the valve commands fixed it)."""
    origin: str = ""
    """Where the entry is written, for messages: ``"fit.toml: experiments[0]"``."""


@dataclass
class FitSpec:
    name: str
    source: Path | None
    rig: str
    experiments: list[ExperimentSpec]
    free: list[FreeParameter]
    validation: list[ExperimentSpec] = field(default_factory=list)
    """Experiments simulated with the fitted parameters and reported, not fitted."""
    summaries: list[SummaryTest] = field(default_factory=list)
    """Tabulated tests (:mod:`pzh.identify.summaries`): metrics instead of traces."""
    fixed: dict[str, float] = field(default_factory=dict)
    priors: dict[str, tuple[float, float]] = field(default_factory=dict)
    max_nfev: int = 40
    multistart: int = 0
    profile: int = 0  # profile likelihood for this many of the worst-determined parameters
    seed: int = 0
    time_budget: float = 600.0
    start: str = "staged"
    """``"staged"``: the fixed-valve tests (cheap: the modal integrator) are fitted first,
    from the guess, in the parameters they depend on, and the whole fit starts from there;
    ``"guess"``: the whole fit from the guess (:func:`pzh.identify.fit.fit`)."""
    raw: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    """What loading decided that the report says (the amplifier's pooled time constant)."""


# ------------------------------------------------------------------------- the spec


def _q(value: Any, dim: str, key: str, src: Path | None) -> float:
    from pzh.units import UnitError, parse_quantity

    try:
        return parse_quantity(value, dim, key)
    except UnitError as exc:
        raise SpecError(f"{src}: {exc}") from None


def _experiment_entry(e: dict, where: str, src: Path) -> ExperimentSpec:
    """One ``[[experiments]]`` (or ``[[validation]]``) entry, checked."""
    if "file" not in e:
        raise SpecError(f"{src}: {where}.file is required")
    w = float(e.get("weight", 1.0))
    if not w > 0:
        raise SpecError(f"{src}: {where}.weight must be > 0")
    win = None
    if "window" in e:
        a, b = (_q(v, "time", f"{where}.window", src) for v in e["window"])
        if not b > a:
            raise SpecError(f"{src}: {where}.window must be [start, end], start < end")
        win = (a, b)
    drive = str(e.get("drive", "auto"))
    if drive not in DRIVES:
        raise SpecError(f"{src}: {where}.drive = {drive!r}; use one of {', '.join(DRIVES)}")
    gain_sd = float(e["drive_gain_sd"]) if "drive_gain_sd" in e else None
    if gain_sd is not None and not 0.0 <= gain_sd < 0.2:
        raise SpecError(f"{src}: {where}.drive_gain_sd = {gain_sd:g}: give the drive's "
                        "relative uncertainty in [0, 0.2), e.g. 0.01")
    steady = e.get("steady")  # its value checked before the schema (load_spec)
    return ExperimentSpec((src.parent / e["file"]).resolve(), w, win,
                          int(e.get("points_per_cycle", 100)), drive, gain_sd,
                          steady=steady, origin=f"{src}: {where}")


def _ratio(v: Any, key: str, src: Path) -> float:
    """A plain number (a ratio of two harmonics, or a percentage's digits), finite."""
    try:
        x = float(v) if not isinstance(v, bool) else math.nan
    except (TypeError, ValueError):
        x = math.nan
    if not math.isfinite(x):
        raise SpecError(f"{src}: {key} = {v!r}: a ratio is a plain number without a unit, "
                        "e.g. 0.12 (or its sd as \"5 %\")")
    return x


def _summary_entry(e: dict, where: str, src: Path, rig: Rig) -> SummaryTest:
    """One ``[[summaries]]`` entry: the test as a table states it and its targets; its
    triangular charge is checked as every such request is (:func:`pzh.drives.check_request`)."""
    from pzh.drives import check_request
    from pzh.valves import parse_pattern

    for key in ("name", "pattern", "frequency", "targets"):
        if key not in e:
            raise SpecError(f"{src}: {where}.{key} is required")
    try:
        pattern = parse_pattern(str(e["pattern"]))
    except PatternError as exc:
        raise SpecError(f"{src}: {where}.pattern: {exc}") from None
    freq = _q(e["frequency"], "frequency", f"{where}.frequency", src)
    charge = _q(e.get("charge", "6.5 mC"), "charge", f"{where}.charge", src)
    if not (freq > 0 and charge > 0):
        raise SpecError(f"{src}: {where}: frequency and charge must be > 0")
    keys = {"amplitude": "charge", "freq": "frequency", "cycles": "cycles",
            "points_per_cycle": "points_per_cycle",
            "transition_time": "frequency with the rig's valves.transition_time"}
    try:
        check_request(rig.stack, charge, freq, cycles=int(e.get("cycles", 4)),
                      points_per_cycle=int(e.get("points_per_cycle", 200)),
                      name=lambda k: f"{src}: {where}.{keys[k]}",
                      transition_time=rig.valves.transition_time if pattern.is_pumping
                      else None)
    except InputError as exc:
        raise SpecError(str(exc)) from None
    targets = []
    if not isinstance(e["targets"], dict) or not e["targets"]:
        raise SpecError(f"{src}: {where}.targets: give at least one, e.g. targets = "
                        "{ pp = { value = \"44.9 um\", sd = \"5 %\" } }")
    for name, tg in e["targets"].items():
        key = f"{where}.targets.{name}"
        try:
            check_metric(name)
        except ValueError as exc:
            raise SpecError(f"{src}: {key}: {exc}") from None
        if name == "dx" and not pattern.is_pumping:
            raise SpecError(f"{src}: {key}: dx is the net displacement per cycle of pumping; "
                            f"pattern {pattern.name!r} holds the valves, so it has none: use "
                            "pp or a harmonic (h1, h3/h1) here, or a pumping pattern")
        ratio = "/" in name
        if not isinstance(tg, dict) or set(tg) != {"value", "sd"}:
            raise SpecError(f"{src}: {key}: write {{ value = ..., sd = ... }} (sd absolute "
                            "or as \"5 %\")")
        value = _ratio(tg["value"], f"{key}.value", src) if ratio else \
            _q(tg["value"], "length", f"{key}.value", src) * 1e6
        sd_text = str(tg["sd"]).strip()
        if sd_text.endswith("%"):
            sd = abs(value) * _ratio(sd_text[:-1], f"{key}.sd", src) / 100.0
        else:
            sd = _ratio(tg["sd"], f"{key}.sd", src) if ratio else \
                _q(tg["sd"], "length", f"{key}.sd", src) * 1e6
        if not sd > 0:
            raise SpecError(f"{src}: {key}.sd must be > 0")
        targets.append(Target(name, value, sd))
    gain_sd = float(e.get("drive_gain_sd", 0.0))
    if not 0.0 <= gain_sd < 0.2:
        raise SpecError(f"{src}: {where}.drive_gain_sd = {gain_sd:g}: give the drive level's "
                        "relative uncertainty in [0, 0.2)")
    return SummaryTest(name=str(e["name"]), pattern=str(e["pattern"]), freq=freq,
                       charge=charge, cycles=int(e.get("cycles", 4)),
                       points_per_cycle=int(e.get("points_per_cycle", 200)),
                       targets=tuple(targets), drive_gain_sd=gain_sd)


def _value(name: str, value: object, source: str) -> float:
    """A parameter value of a fit spec, checked as every parameter value is."""
    try:
        return check_parameter(name, value, source)
    except ParameterError as exc:
        raise SpecError(str(exc)) from None


def _not_another_kind(raw: dict[str, Any], src: Path) -> None:
    """Refuse a sweep spec or an experiment description given as a fit spec, by its keys."""
    if "experiment" in raw or "columns" in raw:
        raise SpecError(f"{src}: an experiment description ([experiment], [columns]), not a "
                        f"fit spec; run pzh inspect {src}, or list it in a fit spec's "
                        "[[experiments]] (see docs/identification.md)")
    rig_tables = [k for k in ("stack", "mechanics", "paths", "base") if k in raw]
    if rig_tables and "fit" not in raw and "experiments" not in raw:
        raise SpecError(f"{src}: a rig file ({', '.join(rig_tables)}), not a fit spec; name it "
                        f"in a fit spec as [fit] rig = \"{src.name}\", or run pzh rig show "
                        f"{src}")
    sweep_keys = [k for k in ("method", "samples", "operating", "levels", "log") if k in raw]
    params = raw.get("parameters")
    ranges = isinstance(params, dict) and any(isinstance(v, list) for v in params.values())
    if "fit" not in raw and "experiments" not in raw and (sweep_keys or ranges):
        raise SpecError(f"{src}: a sweep spec ({', '.join(sweep_keys) or 'parameter ranges'}), "
                        f"not a fit spec; run pzh sweep {src}, or write a fit spec "
                        "(see docs/identification.md)")


def _fit_name(name: object, src: Path) -> str:
    """``fit.name``, the name of the result folder (``out/fit-NAME``): a file name."""
    text = str(name)
    if (not text.strip() or text in (".", "..") or any(c in text for c in "/\\")
            or text != text.strip() or not text.isprintable()):
        raise SpecError(f"{src}: fit.name = {name!r}: the result folder's name (out/fit-NAME), "
                        "so a name without folders, slashes, outer spaces or control "
                        "characters, e.g. name = \"lab-run1\"; give the folder with pzh fit "
                        "--out")
    return text


def load_spec(path: str | Path) -> FitSpec:
    """Read and check a fit specification (TOML) before anything is simulated."""
    src = Path(path)
    raw = read_toml(src, SpecError, "fit specification (TOML)")
    _not_another_kind(raw, src)
    for table in ("experiments", "validation"):  # before the schema, whose union says less
        entries = raw.get(table)
        for i, e in enumerate(entries if isinstance(entries, list) else []):
            v = e.get("steady") if isinstance(e, dict) else None
            if v is not None and not is_steady_value(v):
                raise SpecError(f"{src}: {table}[{i}].steady = {v!r}; use true, false, "
                                "\"auto\" or \"every-cycle\"")
    check(FitFile, raw, str(src), SpecError)
    fit = raw.get("fit", {})
    try:
        rig = rig_reference(fit.get("rig", DEFAULT_RIG), src)
        the_rig = load_rig(rig)
        rig_id = rig_identity(the_rig)
    except RigError as exc:
        raise SpecError(f"{src}: fit.rig: {exc}") from None
    exps = raw.get("experiments", [])
    summaries = [_summary_entry(e, f"summaries[{i}]", src, the_rig)
                 for i, e in enumerate(raw.get("summaries", []))]
    names = [sm.name for sm in summaries]
    twice = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if twice is not None:
        first, again = names.index(twice), len(names) - 1 - names[::-1].index(twice)
        raise SpecError(f"{src}: summaries: two tests are named {twice!r} (summaries[{first}] "
                        f"and [{again}]); a test's name "
                        "names its drive gain and its rows: give each its own, or remove the "
                        "copy")
    if not exps and not summaries:
        raise SpecError(f"{src}: no [[experiments]] and no [[summaries]]; give at least one "
                        "experiment description or one tabulated test")
    especs = [_experiment_entry(e, f"experiments[{i}]", src) for i, e in enumerate(exps)]
    vspecs = [replace(_experiment_entry(e, f"validation[{i}]", src), drive_gain_sd=0.0)
              for i, e in enumerate(raw.get("validation", []))]
    _held_out(especs, vspecs, src)
    allowed = set(parameter_defaults(the_rig)) | set(TIMING_PARAMS)
    params = raw.get("parameters", {})
    if not params:
        raise SpecError(f"{src}: [parameters] is empty; free at least one parameter")
    free = []
    for name, p in params.items():
        if name not in allowed and is_drive_parameter(name):
            raise SpecError(f"{src}: parameters.{name}: a drive parameter is added by the fit "
                            "itself, not listed here: a test's gain and delay with its drive, "
                            "the amplifier's lag from the tests' currents; to hold the lag, "
                            "state it in each experiment's [drive] time_constant")
        if name not in allowed:
            raise SpecError(f"{src}: parameters.{name}: unknown parameter; parameters are "
                            f"{', '.join(sorted(allowed))}")
        if not isinstance(p, dict):
            raise SpecError(f"{src}: parameters.{name}: write {{ guess = ..., min = ..., "
                            "max = ... } in SI units")
        g, lo, hi = (_value(name, p[k], f"{src}: parameters.{name}.{k}")
                     for k in ("guess", "min", "max"))
        if not lo < hi:
            raise SpecError(f"{src}: parameters.{name}: min {lo:g} is not below max {hi:g}; "
                            "give min < max (swapped?)")
        if not lo < g < hi:
            raise SpecError(f"{src}: parameters.{name}: the guess {g:g} must lie strictly "
                            f"between min {lo:g} and max {hi:g}")
        tr = p.get("transform", "log" if lo > 0 else "linear")
        if tr not in ("log", "linear"):
            raise SpecError(f"{src}: parameters.{name}.transform must be 'log' or 'linear'")
        if tr == "log" and lo <= 0:
            raise SpecError(f"{src}: parameters.{name}: a log transform needs min > 0")
        free.append(FreeParameter(name, g, lo, hi, tr))
    fixed = {}
    for name, v in raw.get("fixed", {}).items():
        if name not in allowed and is_drive_parameter(name):
            raise SpecError(f"{src}: fixed.{name}: a drive parameter is the fit's own, not "
                            "fixed here: to hold the amplifier's lag, state it in each "
                            "experiment's [drive] time_constant; a test's gain is held by its "
                            "drive_gain_sd = 0")
        if name not in allowed:
            raise SpecError(f"{src}: fixed.{name}: unknown parameter; parameters are "
                            f"{', '.join(sorted(allowed))}")
        if name in params:
            raise SpecError(f"{src}: {name} is both free and fixed; give it in one of "
                            "[parameters] and [fixed]")
        fixed[name] = _value(name, v, f"{src}: fixed")
    priors = {}
    for name, p in raw.get("priors", {}).items():
        if name not in params:
            raise SpecError(f"{src}: priors.{name}: a prior needs a free parameter of that name")
        mean = _value(name, p["mean"], f"{src}: priors.{name}.mean")
        lo, hi = next((f.lower, f.upper) for f in free if f.name == name)
        if not lo <= mean <= hi:
            raise SpecError(f"{src}: priors.{name}.mean = {mean:g} lies outside the "
                            f"parameter's bounds [{lo:g}, {hi:g}] (parameters.{name}); give a "
                            "mean inside them, or widen min and max")
        priors[name] = (mean, float(p["sd"]))
    sol = raw.get("solver", {})
    budget = _q(sol["time_budget"], "time", "solver.time_budget", src) \
        if "time_budget" in sol else 600.0
    if not (math.isfinite(budget) and budget > 0):
        raise SpecError(f"{src}: solver.time_budget = {sol['time_budget']!r}: give a time > 0, "
                        "e.g. \"10 min\"")
    spec = FitSpec(name=_fit_name(fit.get("name", src.stem), src), source=src, rig=rig,
                   experiments=especs,
                   summaries=summaries,
                   free=free, validation=vspecs, fixed=fixed, priors=priors,
                   max_nfev=int(sol.get("max_nfev", 40)),
                   start=str(sol.get("start", "staged")),
                   multistart=int(sol.get("multistart", 0)), seed=int(sol.get("seed", 0)),
                   profile=int(sol.get("profile", 0)),
                   time_budget=budget, raw=raw)
    # every experiment must load and be on this rig
    loaded: dict[int, Experiment] = {}
    for table, entries in (("experiments", spec.experiments), ("validation", spec.validation)):
        for i, e in enumerate(entries):
            try:
                ex = load_experiment(e.path)
            except ExperimentError as exc:
                raise SpecError(f"{src}: {table}[{i}]: {exc}") from None
            if ex.rig != rig and rig_identity(load_rig(ex.rig)) != rig_id:
                raise SpecError(f"{src}: {table}[{i}] ({e.path.name}) is on rig {ex.rig!r}, "
                                f"the fit on {rig!r}; one fit is one rig")
            if ex.freq is None:
                raise SpecError(f"{src}: {table}[{i}] ({e.path.name}) has no "
                                "experiment.frequency")
            if e.window is not None:
                _window_in_record(e, ex, f"{src}: {table}[{i}]")
                a, b = max(e.window[0], float(ex.t[0])), min(e.window[1], float(ex.t[-1]))
                if not b - a >= 1.0 / ex.freq:
                    raise SpecError(
                        f"{src}: {table}[{i}].window = [{e.window[0]:g} s, {e.window[1]:g} s] "
                        f"holds less than one drive period of {e.path.name}, recorded "
                        f"{float(ex.t[0]):g}-{float(ex.t[-1]):g} s; give a window inside the "
                        "record, at least one period long")
            entries[i] = resolve_drive(e, ex, f"{src}: {table}[{i}]")
            loaded[i if table == "experiments" else len(spec.experiments) + i] = ex
    spec.notes = pool_lag(spec, loaded)
    for sm in spec.summaries:
        if sm.drive_gain_sd:
            name = DriveParameter("gain", sm.name).name
            if name in spec.priors:
                raise SpecError(f"{src}: two tests named {sm.name}; give each a unique name")
            sd = sm.drive_gain_sd
            spec.free.append(FreeParameter(name, 1.0, max(0.5, 1 - 10 * sd), 1 + 10 * sd,
                                           "log"))
            spec.priors[name] = (1.0, sd)
    for e in spec.experiments:
        if e.drive_gain_sd:
            name = drive_gain_name(e.path)
            if name in spec.priors:
                raise SpecError(f"{src}: two experiments named {e.path.stem}; a drive gain "
                                "needs unique file names")
            sd = e.drive_gain_sd
            spec.free.append(FreeParameter(name, 1.0, max(0.5, 1 - 10 * sd), 1 + 10 * sd,
                                           "log"))
            spec.priors[name] = (1.0, sd)
        if e.drive_delay_sd:
            name, sd = drive_delay_name(e.path), e.drive_delay_sd
            spec.free.append(FreeParameter(name, 0.0, -10 * sd, 10 * sd, "linear"))
            spec.priors[name] = (0.0, sd)
    try:
        check_fit_option("profile", spec.profile, f"{src}: solver.profile", free=len(spec.free))
    except InputError as exc:
        raise SpecError(str(exc)) from None
    return spec


def _held_out(train: list[ExperimentSpec], held: list[ExperimentSpec], src: Path) -> None:
    """Refuse a validation test that is also one the fit uses (the same file, windows that
    overlap): its prediction would not be a test of the fitted model."""
    def span(e: ExperimentSpec) -> tuple[float, float]:
        return e.window if e.window is not None else (-math.inf, math.inf)

    for j, v in enumerate(held):
        for i, e in enumerate(train):
            (a0, b0), (a1, b1) = span(e), span(v)
            if v.path == e.path and a0 < b1 and a1 < b0:
                raise SpecError(
                    f"{src}: validation[{j}] ({v.path.name}) is also experiments[{i}], a test "
                    "the fit uses; a validation test must be held out: remove it from one of "
                    "the two (or give them windows that do not overlap)")


def _window_in_record(e: ExperimentSpec, ex: Experiment, where: str) -> None:
    """Refuse a window that starts before the record or ends after it (one sample's
    tolerance): the fit would silently use less than it says."""
    t0, t1 = float(ex.t[0]), float(ex.t[-1])
    tol = 1.0 / float(ex.rate) if ex.rate else 0.0
    a, b = e.window
    if a < t0 - tol or b > t1 + tol:
        side = f"starts at {a:g} s, before" if a < t0 - tol else f"ends at {b:g} s, after"
        raise SpecError(f"{where}.window {side} the record of {e.path.name}, {t0:g}-{t1:g} s; "
                        f"give a window inside it, e.g. window = [\"{t0:g} s\", \"{t1:g} s\"]")


def _valve_phase(est: DriveEstimate, ex: Experiment, phase: str, where: str
                 ) -> DriveEstimate:
    """``est`` with its phase from the valve commands where ``phase`` asks for it (``"auto"``:
    a pumping test that records the commands of a declared pattern) and they agree with the
    current's within :data:`PHASE_AGREEMENT` standard errors; else the current's, with a
    note saying why."""
    from dataclasses import replace as _replace

    def keep(why: str) -> DriveEstimate:
        return _replace(est, notes=(*est.notes, f"phase from the current: {why}"))

    if phase == "current":
        return est
    if ex.kind != "pumping" or not ex.valve_windows or not ex.pattern:
        if phase == "valves":
            raise SpecError(f"{where}: drive.phase = \"valves\" in {ex.source.name} needs "
                            "the valve command columns and experiment.pattern")
        if ex.kind == "pumping":
            return keep("no valve commands or no experiment.pattern to take it from")
        return est
    try:
        d, d_se, n = phase_from_valve_commands(ex.valve_windows, ex.pattern, float(ex.freq),
                                               float(ex.t[0]), 1.0 / ex.rate)
    except (ValueError, PatternError) as exc:
        if phase == "valves":
            raise SpecError(f"{where}: drive.phase = \"valves\" in {ex.source.name}: "
                            f"{exc}") from None
        return keep(str(exc))
    T = 1.0 / float(ex.freq)
    diff = (d - est.delay + 0.5 * T) % T - 0.5 * T
    se = math.hypot(est.delay_se, est.time_constant_se, d_se)
    if abs(diff) > PHASE_AGREEMENT * se and phase == "auto":
        return keep(f"the valve commands put it {diff * 1e3:+.3g} ms from the current's "
                    f"({abs(diff) / se:.1f} standard errors): they do not follow the pattern "
                    f"{ex.pattern}'s timing of the drive (or the delay exceeds half the gap "
                    "between its edges); set drive.phase to choose")
    return _replace(est, delay=d, delay_se=d_se, phase_source="valves",
                    charge_delay_se=math.hypot(d_se, est.time_constant_se),
                    notes=(*est.notes, f"phase from {n} valve command edges"))


def resolve_drive(e: ExperimentSpec, ex: Experiment, where: str,
                  time_constant: tuple[float, float, str] | None = None) -> ExperimentSpec:
    """The drive an experiment spec means for the experiment as recorded (``"auto"`` made
    concrete, the current's square wave estimated with the amplifier's lag and the mains
    pickup, its phase from the valve commands where they fix it, the priors of its gain and
    delay set). ``time_constant`` ``(tau, se, source)`` holds the lag (a fit's pooled
    estimate); a ``[drive] time_constant`` in the experiment file holds it first."""
    drive = e.drive
    c = ex.commanded
    if drive == "auto":  # a stack voltage alone is the drive; beside a current, on request
        if "current" in ex.raw:
            drive = "commanded" if c is not None and c.charge_pp is not None else \
                "current-fit"
        elif ex.charge is None and ex.voltage is not None:
            drive = "voltage"
        else:
            drive = "recorded"
    if drive == "voltage" and ex.voltage is None:
        raise SpecError(f"{where}: drive = \"voltage\" needs a stack-voltage column "
                        f"({e.path.name} maps no columns.voltage)")
    est = None
    if drive in ("current-fit", "commanded"):
        if "current" not in ex.raw:
            raise SpecError(f"{where}: drive = \"{drive}\" needs a current column "
                            f"({e.path.name} maps none); use drive = \"recorded\"")
        t, i = ex.t - ex.t[0], ex.raw["current"]
        mains = c.mains if c is not None else "auto"
        try:
            if c is not None and c.time_constant is not None:
                est = estimate_square_drive(t, i, float(ex.freq), c.time_constant, mains)
            elif time_constant is not None:
                tau, tau_se, source = time_constant
                first = e.drive_estimate or estimate_square_drive(t, i, float(ex.freq), None,
                                                                  mains)
                est = with_time_constant(t, i, first, tau, tau_se, source)
            else:
                est = estimate_square_drive(t, i, float(ex.freq), None, mains)
        except DriveError as exc:
            raise SpecError(f"{where}: {e.path.name}: {exc}") from None
    if drive == "commanded":
        if c is None or c.charge_pp is None:
            raise SpecError(f"{where}: drive = \"commanded\" needs a [drive] table with the "
                            f"setting in {e.path.name} (e.g. charge = \"6.5 mC\", tolerance "
                            "= \"2 %\")")
        sd = math.hypot(c.tolerance * c.charge_pp, est.charge_pp_se)
        if abs(c.charge_pp - est.charge_pp) > STATED_AGREEMENT * sd:
            raise DriveContradictionError(
                f"{where}: {e.path.name}: the stated drive, {c.charge_pp * 1e3:.4g} mC p-p "
                f"(+-{c.tolerance * 100:g} %), and the shunt current's, "
                f"{est.charge_pp * 1e3:.4g} +- {est.charge_pp_se * 1e3:.2g} mC, disagree by "
                f"{abs(c.charge_pp - est.charge_pp) / sd:.0f} standard deviations; set "
                f"{c.key} in {e.path.name} to the amplifier's setting, or check "
                "columns.current.unit")
        w_c, w_e = 1.0 / (c.tolerance * c.charge_pp) ** 2, 1.0 / est.charge_pp_se**2
        q = (w_c * c.charge_pp + w_e * est.charge_pp) / (w_c + w_e)
        est = replace(est, charge_pp=q, charge_pp_se=1.0 / math.sqrt(w_c + w_e))
    if est is not None:
        est = _valve_phase(est, ex, c.phase if c is not None else "auto", where)
    sd = e.drive_gain_sd
    if sd is None:
        sd = est.relative_se if est is not None else 0.0
    delay_sd = est.delay_se if est is not None and est.phase_source == "current" else 0.0
    return replace(e, drive=drive, drive_gain_sd=sd, drive_estimate=est,
                   drive_delay_sd=delay_sd)


def pool_lag(spec: FitSpec, experiments: dict[int, Experiment]) -> list[str]:
    """One amplifier behind the fit's tests: their time constants pooled
    (:func:`pzh.amplifier.pool_time_constants`), every estimated drive re-fitted with the
    pooled one, and the lag made a parameter of the fit (``drive.lag``, the pooled value
    and its error as the prior). Tests whose file states the time constant keep it. Where
    the tests disagree (chi-square probability below 0.001) each keeps its own and the
    lag is held; the lines returned say so."""
    entries = spec.experiments + spec.validation
    est = [en.drive_estimate for en in entries if en.drive_estimate is not None
           and en.drive_estimate.time_constant_source == "current"]
    tau, se, p = pool_time_constants(est)
    if not est or se == 0:
        return []
    if p < 1e-3:
        return [f"the tests' amplifier time constants disagree (chi-square probability "
                f"{p:.2g}): each test keeps its own, held; check that one amplifier drove "
                "them all, or state drive.time_constant"]
    for k, en in enumerate(entries):
        if en.drive_estimate is None or en.drive_estimate.time_constant_source != "current":
            continue
        ex = experiments[k]
        derived = k < len(spec.experiments) and \
            en.drive_gain_sd == en.drive_estimate.relative_se  # not stated: from the estimate
        new = resolve_drive(replace(en, drive_gain_sd=None) if derived else en, ex,
                            str(spec.source), (tau, se, "pooled"))
        if k < len(spec.experiments):
            spec.experiments[k] = new
        else:
            spec.validation[k - len(spec.experiments)] = replace(new, drive_gain_sd=0.0)
    t_max = min([LAG_MAX] + [LAG_MAX_PERIODS / float(en.drive_estimate.freq) for en in entries
                             if en.drive_estimate is not None])
    spec.free.append(FreeParameter(LAG_NAME, max(tau, 1e-3 * se), 0.0,
                                   max(min(tau + 10 * se, t_max), 2 * tau + 1e-6), "linear"))
    spec.priors[LAG_NAME] = (tau, se)
    return [f"amplifier time constant pooled over {len(est)} tests' currents: {tau * 1e3:.3g} +- "
            f"{se * 1e3:.2g} ms (chi-square probability {p:.2g})"]


# --------------------------------------------------------------- one experiment's model
