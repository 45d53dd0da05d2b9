"""The files a user writes, declared: every table and key of an experiment file, a fit spec
and a sweep spec as a pydantic model (the rig is declared in :mod:`pzh.rig`).

The models say which keys exist and what kind of value each takes; a key that is not
declared anywhere in a file (``scale = 2`` inside a ``[columns]`` mapping, ``max_nfv`` in
``[solver]``) is refused with the keys allowed there, before anything is read or simulated.
What a value means (its unit, its range, whether a parameter of that name exists on the rig)
stays with the loader that uses it, which names the fix. :func:`check` gives every problem
one line: ``FILE: key.path: what is wrong; the fix``.
"""

from __future__ import annotations

import types
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, TypeAdapter, ValidationError

from pzh.errors import InputError

Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number (TOML's ``nan`` and ``inf`` are refused here)."""
Value = str | Number | Annotated[int, Field(strict=True)]
"""A quantity as text with its unit (``"3 Hz"``) or a finite number in SI."""
Positive = Annotated[float, Field(strict=True, gt=0.0, allow_inf_nan=False)]
Count = Annotated[int, Field(strict=True, ge=1)]
"""A whole number >= 1 (``2.0`` and ``true`` are refused: TOML has integers)."""
CountNN = Annotated[int, Field(strict=True, ge=0)]
GridPoints = Annotated[int, Field(strict=True, ge=4, multiple_of=2)]
"""Points per drive cycle: even (the drive's corners are grid points), at least 4."""
GainSD = Annotated[float, Field(strict=True, ge=0.0, lt=0.2, allow_inf_nan=False)]
"""A drive level's relative standard deviation, in [0, 0.2)."""
MAX_MULTISTART = 1000
"""The most extra starts of a fit (each is a whole fit: more is a global search, which
``solver.time_budget`` bounds better)."""
MAX_JOBS = 1024
"""The most worker processes a command may ask for."""
Multistart = Annotated[int, Field(strict=True, ge=0, le=MAX_MULTISTART)]
"""Extra Latin-hypercube starts of a fit, 0 (none) to ``MAX_MULTISTART``."""
Profile = Annotated[int, Field(strict=True, ge=0)]
"""Parameters to profile, 0 (none) to the number of the fit's free parameters (checked where
that number is known, :func:`check_fit_option`)."""
Jobs = Annotated[int, Field(strict=True, ge=0, le=MAX_JOBS)]
"""Worker processes: 0 is every core, 1 serial in this process."""


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------- experiment files


class ExperimentTable(_Table):
    name: str | None = None
    csv: str | None = None
    file: str | None = None
    """A LabVIEW TDMS (``.tdms``) or MATLAB (``.mat``) recording instead of a CSV."""
    rig: str | None = None
    kind: Literal["oscillation", "pumping"] | None = None
    pattern: str | None = None
    frequency: Value | None = None
    steady: StrictBool | Literal["auto", "every-cycle"] | None = None
    """Recorded in steady operation (simulated as one period, :mod:`pzh.steady`), from rest,
    or ``"auto"`` (default): decided from the recording's first two cycles."""
    start_position: Value | None = None
    """The output piston's position at the first sample, from the rig's reference (where the
    chamber volumes are as the rig states them); default 0."""
    notes: str | None = None


class ColumnEntry(_Table):
    column: str
    unit: str | None = None
    group: str | None = None
    """TDMS: the channel's group (default: the only group holding a channel of that name)."""


class ConditioningTable(_Table):
    vibrometer_half_range: Value | None = None
    lowpass: Value | None = None
    resample: Value | None = None
    gaps: Literal["error", "interpolate"] | None = None
    remove_offset: StrictBool | None = None
    remove_drift: StrictBool | None = None
    open_level: Value | None = None
    closed_level: Value | None = None
    debounce: Value | None = None


class CsvTable(_Table):
    encoding: Literal["utf-8", "utf-8-sig", "utf-16", "latin-1"] | None = None
    delimiter: Literal[",", ";", "\t"] | None = None
    decimal: Literal[".", ","] | None = None


class DriveTable(_Table):
    waveform: str | None = None
    charge: Value | None = None
    level: Value | None = None
    tolerance: Value | None = None
    phase: Literal["auto", "current", "valves"] | None = None
    time_constant: Value | None = None
    """The amplifier's first-order lag, where known (else estimated from the current)."""
    bandwidth: Value | None = None
    """Its -3 dB bandwidth instead: ``tau = 1 / (2 pi f_c)``."""
    mains: Value | None = None
    """``"auto"`` (found, 50 or 60 Hz), ``"50 Hz"``, ``"60 Hz"`` or ``"none"``."""


class ExperimentFile(_Table):
    experiment: ExperimentTable
    columns: dict[str, ColumnEntry]
    conditioning: ConditioningTable | None = None
    drive: DriveTable | None = None
    csv: CsvTable | None = None


# ------------------------------------------------------------------------ fit specs


class FitTable(_Table):
    name: str | None = None
    rig: str | None = None


class ExperimentEntry(_Table):
    file: str
    weight: Positive | None = None
    window: Annotated[list[Value], Field(min_length=2, max_length=2)] | None = None
    points_per_cycle: Annotated[int, Field(strict=True, ge=4)] | None = None
    drive: Literal["auto", "recorded", "voltage", "current-fit", "commanded",
                   "square-current"] | None = None
    drive_gain_sd: GainSD | None = None
    steady: StrictBool | Literal["auto", "every-cycle"] | None = None


class FreeEntry(_Table):
    guess: Value
    min: Value
    max: Value
    transform: Literal["log", "linear"] | None = None


class PriorEntry(_Table):
    mean: Value
    sd: Positive


class SolverTable(_Table):
    max_nfev: Count | None = None
    start: Literal["staged", "guess"] | None = None
    """``"staged"`` (default): the fixed-valve tests fitted first from the guess, the whole
    fit started there; ``"guess"``: the whole fit from the guess."""
    multistart: Multistart | None = None
    seed: CountNN | None = None
    profile: Profile | None = None
    time_budget: Value | None = None


class TargetEntry(_Table):
    value: Value
    sd: Value


class SummaryEntry(_Table):
    name: str
    pattern: str
    frequency: Value
    charge: Value | None = None
    cycles: Count | None = None
    points_per_cycle: GridPoints | None = None
    drive_gain_sd: GainSD | None = None
    targets: dict[str, TargetEntry]


class FitFile(_Table):
    fit: FitTable | None = None
    experiments: list[ExperimentEntry] | None = None
    summaries: list[SummaryEntry] | None = None
    validation: list[ExperimentEntry] | None = None
    parameters: dict[str, FreeEntry] | None = None
    fixed: dict[str, Value] | None = None
    priors: dict[str, PriorEntry] | None = None
    solver: SolverTable | None = None


# ---------------------------------------------------------------------- sweep specs


class OperatingTable(_Table):
    pattern: str | list[str] | None = None
    freq_hz: Positive | Annotated[list[Positive], Field(min_length=1)] | None = None


class SweepFile(_Table):
    rig: str | None = None
    method: str | None = None
    samples: Count | None = None
    outputs: list[str] | None = None
    cycles: Count | None = None
    amplitude: Value | None = None
    seed: CountNN | None = None
    levels: Annotated[int, Field(strict=True, ge=2)] | None = None
    operating: OperatingTable | None = None
    parameters: dict[str, list[Value]] | None = None
    log: dict[str, StrictBool] | None = None


# ------------------------------------------------------------- one option of a fit

FIT_OPTIONS: dict[str, tuple[Any, int, int | None, str]] = {
    "multistart": (Multistart, 0, MAX_MULTISTART, "extra Latin-hypercube starts"),
    "profile": (Profile, 0, None, "parameters to profile, the worst-determined first"),
    "jobs": (Jobs, 0, MAX_JOBS, "worker processes, 0 for every core, 1 serial"),
    "max_nfev": (Count, 1, None, "evaluations of the model per start"),
    "seed": (CountNN, 0, None, "the seed of the extra starts"),
}
"""The options a fit takes from its spec's ``[solver]`` and from the command line alike:
the type, its range and what the number is."""


def check_fit_option(key: str, value: Any, source: str, free: int | None = None) -> int:
    """``value`` of the fit option ``key`` (``multistart``, ``profile``, ``jobs``,
    ``max_nfev``, ``seed``) checked against the range the spec declares for it, and
    returned. ``source`` names it in the message (``"--profile"``, ``"FILE: solver.profile"``);
    ``free``, the number of the fit's free parameters, caps ``profile``. Raises
    :class:`pzh.errors.InputError` in one line."""
    typ, low, high, what = FIT_OPTIONS[key]
    if key == "profile" and free is not None:
        high = free
    span = f"from {low} to {high}" if high is not None else f"{low} or more"
    try:
        out = TypeAdapter(typ).validate_python(value)
    except ValidationError:
        raise InputError(f"{source} = {value!r}: give a whole number {span} ({what})") \
            from None
    if high is not None and out > high:
        if key == "profile":
            raise InputError(f"{source} = {out}: the fit has {free} free parameter(s) to "
                             f"profile; give a whole number {span} ({what})")
        raise InputError(f"{source} = {out}: give a whole number {span} ({what})")
    return int(out)


# --------------------------------------------------------------------------- checks


def check(model: type[BaseModel], data: Any, source: str,
          error: type[Exception] = ValueError, only_unknown: bool = False) -> None:
    """Validate ``data`` (a parsed TOML file) against ``model``; the first problem raises
    ``error`` with one line naming ``source``, the dotted key and the fix. With
    ``only_unknown`` only undeclared keys are refused (the loader's own checks then give
    their more specific messages for the rest)."""
    try:
        model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        if only_unknown:
            errors = [e for e in errors if e["type"] == "extra_forbidden"]
        if errors:
            raise error(f"{source}: {describe(model, _most_specific(errors))}") from None


def _most_specific(errors: list[dict]) -> dict:
    """Of the errors of one key (a union: a number or a list of numbers), the one that
    went deepest into the value (a list's entry says which entry and why), and of those one
    about the value rather than its type (a list too short, not "a valid number"; a NaN not
    finite, not "a valid string")."""
    first = errors[0]
    same = [e for e in errors if _dotted(tuple(e["loc"])).split("[")[0]
            == _dotted(tuple(first["loc"])).split("[")[0]]
    return max(same, key=lambda e: (sum(isinstance(part, int) for part in e["loc"]),
                                    not e["type"].endswith(("_type", "_parsing"))))


def describe(model: type[BaseModel], err: dict) -> str:
    """One pydantic error as ``key.path: what is wrong; the fix``."""
    loc = tuple(err["loc"])
    key = _dotted(loc)
    if err["type"] == "extra_forbidden" and len(loc) > 1 and loc[-1] in model.model_fields:
        table = loc[-1]
        many = typing.get_origin(_inner(model.model_fields[str(table)].annotation)) is list
        form = f"[[{table}]] tables, each with its keys below it" if many else f"a [{table}] table"
        return (f"{key}: {table} is not a key of [{loc[0]}] but of the file's top level: "
                f"write it as {form}")
    if err["type"] == "extra_forbidden":
        allowed = _fields_at(model, loc[:-1])
        return (f"{key}: unknown key; allowed here: {', '.join(allowed)}" if allowed
                else f"{key}: unknown key")
    if (err["type"] == "missing" and loc[0] == "parameters" and len(loc) == 3
            and isinstance(err.get("input"), dict) and err["input"]
            and all(isinstance(v, dict) for v in err["input"].values())):
        dotted = f"{loc[1]}.{next(iter(err['input']))}"
        return (f"parameters.{dotted}: TOML reads the unquoted dots of {dotted} as nested "
                f"tables; write the name quoted, \"{dotted}\" = {{ guess = ..., min = ..., "
                "max = ... }")
    if err["type"] == "missing":
        inner = _fields_at(model, loc)
        if inner:
            return (f"{key}: required; add the [{key}] table (keys: {', '.join(inner)}), "
                    "or check its spelling")
        return f"{key}: required; add {loc[-1]} = ... there"
    msg = err["msg"].removeprefix("Value error, ")
    got = err.get("input")
    if len(loc) == 2 and err["type"] in ("dict_type", "model_type", "model_attributes_type"):
        home = [t for t in model.model_fields if t != loc[0]
                and str(loc[1]) in _fields_at(model, (t,))]
        if home:  # a key of another table written in this one
            return (f"{key}: {loc[1]} is a key of [{home[0]}], not of [{loc[0]}]; write it "
                    f"under [{home[0]}]")
    if err["type"] == "list_type" and isinstance(got, dict) and loc[-1] == "window":
        return (f"{key}: a window is a list of its two ends, e.g. window = [\"0 s\", "
                "\"0.06 s\"] (in the recording's time)")
    if (err["type"] in ("dict_type", "model_type") and isinstance(got, list)
            and loc[0] in ("parameters", "priors") and len(loc) == 2):
        keys = "guess = ..., min = ..., max = ..." if loc[0] == "parameters" else \
            "mean = ..., sd = ..."
        return (f"{key}: write a table of named values, \"{loc[1]}\" = {{ {keys} }} "
                f"(got the list {got!r})")
    if err["type"] == "list_type" and isinstance(got, dict) and loc[0] == "parameters":
        inner = next(iter(got), None)
        if inner is not None and isinstance(got[inner], (dict, list)):  # dots not quoted
            dotted = ".".join(map(str, (*loc[1:], inner)))
            return (f"{key}: TOML reads the unquoted dots of {dotted} as nested tables; "
                    f"quote the name and give a list under [parameters], e.g. \"{dotted}\" "
                    "= [0.007, 0.07] ([low, high] for sobol and morris)")
        return (f"{key}: a swept parameter is a list, not a table: grid values, or [low, "
                f"high] for sobol and morris, e.g. \"{'.'.join(map(str, loc[1:]))}\" = "
                "[0.007, 0.07] under [parameters]")
    if err["type"] == "list_type" and isinstance(got, dict):
        name = key.rsplit(".", 1)[-1]
        return (f"{key}: written as one table; write each entry as [[{name}]] (an array of "
                "tables)")
    if err["type"] in ("dict_type", "model_type") and not isinstance(got, dict):
        return f"{key}: must be a table, e.g. [{key}] with its keys below it (got {got!r})"
    if err["type"] == "finite_number":
        return f"{key}: must be a finite number (got {got!r})"
    if err["type"] in ("int_type", "int_from_float", "int_parsing"):
        return f"{key}: give a whole number, e.g. {key.rsplit('.', 1)[-1]} = 3 (got {got!r})"
    return f"{key}: {msg} (got {got!r})"


def _dotted(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif str(part) in ("str", "float", "int", "list[str]", "list[float]", "bool") or \
                str(part).startswith(("constrained-", "function-", "list[")):
            continue  # pydantic's union member names
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The declared keys of the table at ``loc`` inside ``model``."""
    node: Any = model
    for part in loc:
        node = _inner(node)
        if isinstance(node, type) and issubclass(node, BaseModel):
            field = node.model_fields.get(str(part))
            if field is None:
                return []
            node = field.annotation
        elif typing.get_origin(node) is dict:
            node = typing.get_args(node)[1]
        elif typing.get_origin(node) is list:
            node = typing.get_args(node)[0]
        else:
            return []
    node = _inner(node)
    if isinstance(node, type) and issubclass(node, BaseModel):
        return list(node.model_fields)
    return []


def _inner(annotation: Any) -> Any:
    """``X`` of ``X | None``."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation
