"""The one check every named parameter value passes where it enters pzh.

A parameter (``fluid.viscosity``, ``air.pipe_A``, ``valves.transition_time``, ...) can come
from a rig file, ``--param NAME=VALUE``, ``--params FILE`` (a result.json or a TOML file), a
fit spec's ``[fixed]`` table or its guesses and bounds, a sweep's values, or a result used for
prediction. Wherever it comes from, it is checked here against the rig schema's own type for
that quantity (:mod:`pzh.rig`: a volume fraction in [0, 1), a viscosity > 0 with the dimension
of Pa s, ...), so that a value the rig file would refuse is refused on every road, with the
flag or file it came from in the message.

Values are numbers in SI units, or strings with a unit (``"30 mPa*s"``) where the input
allows units (sweeps, fit specs); a string of the wrong dimension is refused, never read as
SI.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import Field, TypeAdapter, ValidationError

from pzh.errors import InputError
from pzh.units import SI_UNIT, UnitError, parse_quantity


class ParameterError(InputError):
    """A parameter value outside its physical range, of the wrong dimension, or not a number."""


@dataclass(frozen=True)
class DriveParameter:
    """A nuisance parameter of the drive, which a fit estimates beside the physical ones:
    one test's ``gain`` (on its charge, 1 +- its prior) or ``delay`` [s] (a shift against
    the current's estimate), or the amplifier's ``lag`` [s] (its time constant, shared by
    every test, so ``test`` is None). Its name in fit results and specs is :attr:`name`:
    ``drive.gain[TEST]``, ``drive.delay[TEST]``, ``drive.lag``."""

    kind: Literal["gain", "delay", "lag"]
    test: str | None = None

    @property
    def name(self) -> str:
        return "drive.lag" if self.kind == "lag" else f"drive.{self.kind}[{self.test}]"

    @classmethod
    def parse(cls, name: str) -> DriveParameter | None:
        """The drive parameter named ``name``; None for any other parameter."""
        if name == "drive.lag":
            return cls("lag")
        m = re.fullmatch(r"drive\.(gain|delay)\[(.+)\]", name)
        return cls(m.group(1), m.group(2)) if m else None  # type: ignore[arg-type]


def is_drive_parameter(name: str) -> bool:
    """Whether ``name`` is a drive's nuisance parameter (:class:`DriveParameter`), not a
    physical one."""
    return DriveParameter.parse(name) is not None


MAX_LOSS = 1e4
"""The largest loss multiplier: a group whose resistance is 10 000 times its pipes' laminar
value is a blocked path, not a loss."""
MAX_GAIN = 10.0
"""The largest drive gain: a drive ten times off its estimate is another drive."""
_Multiplier = Annotated[float, Field(gt=0.0, le=MAX_LOSS, allow_inf_nan=False)]
_Gain = Annotated[float, Field(gt=0.0, le=MAX_GAIN, allow_inf_nan=False)]


def _kind(name: str) -> tuple[TypeAdapter, str | None, str]:
    """The rig schema's type of parameter ``name``, its dimension (None: a pure number) and
    what it is, with its range, for messages. Unknown names raise KeyError (the model lists
    its names)."""
    from pzh import rig
    from pzh.model import SCALAR_PARAMETERS
    from pzh.valves import TIMING_PARAMS

    def quantity(typ: Any, what: str) -> tuple[TypeAdapter, str, str]:
        rng = rig.quantity_range(typ)
        return TypeAdapter(typ), rng.dimension, f"{what} {rng.text()}"

    section, _, field = name.partition(".")
    if section == "air" and field:
        return TypeAdapter(rig.Fraction), None, "a volume fraction in [0, 1)"
    if section == "loss" and field:
        return TypeAdapter(_Multiplier), None, f"a loss multiplier in (0, {MAX_LOSS:g}]"
    if name in TIMING_PARAMS:
        return quantity(rig.TransitionTime, "a transition time")
    if name == "stack.x_o":
        return quantity(rig.LengthPerVoltage, "a free displacement per volt")
    if section == "drive":
        if field.startswith("gain"):
            return TypeAdapter(_Gain), None, f"a drive gain in (0, {MAX_GAIN:g}]"
        if field.startswith("delay"):
            return quantity(rig.Delay, "a drive delay")
        if field == "lag":
            return quantity(rig.TransitionTime, "an amplifier time constant")
    model = {"fluid": rig.Fluid, "stack": rig.Stack, "mechanics": rig.Mechanics,
             "load": rig.Load, "friction": rig.Friction, "valves": rig.Valves}.get(section)
    fields = ({"viscosity", "density", "bulk_modulus"} if section == "fluid"
              else set(SCALAR_PARAMETERS.get(section, ())))
    if model is None or field not in fields:
        raise KeyError(name)
    info = model.model_fields[field]
    typ = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
    dim = _DIMENSION.get(name)
    rng = rig.quantity_range(typ)
    word = "bulk modulus" if name == "fluid.bulk_modulus" else (dim or "").replace("_", " ")
    what = (f"a {word} {rng.text() if rng else 'in ' + SI_UNIT[dim]}" if dim
            else "a leakage fraction in [0, 1)" if name == "valves.leakage" else "a number")
    return TypeAdapter(typ), dim, what


_DIMENSION = {
    "fluid.viscosity": "viscosity", "fluid.density": "density",
    "fluid.bulk_modulus": "pressure", "stack.stiffness": "stiffness",
    "stack.capacitance": "capacitance", "mechanics.rod_mass": "mass",
    "mechanics.rod_stiffness": "stiffness", "mechanics.pump_piston_mass": "mass",
    "mechanics.output_piston_mass": "mass", "load.stiffness": "stiffness",
    "load.damping": "damping", "load.force": "force", "friction.coulomb": "force",
    "friction.viscous": "damping",
}


def known(name: str) -> bool:
    """Whether ``name`` is a parameter pzh knows the type of (air and loss groups of any rig)."""
    try:
        _kind(name)
    except KeyError:
        return False
    return True


def check_parameter(name: str, value: Any, source: str) -> float:
    """``value`` of parameter ``name`` in SI units, checked against the rig schema's type;
    ``source`` names where it came from (``--param``, a file and key) for the message.
    A name pzh does not know is passed through (the model refuses it with its list)."""
    try:
        adapter, dim, what = _kind(name)
    except KeyError:
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ParameterError(f"{source}: {name} is not a model parameter (a rig value "
                                 "that is not one is set with --set KEY=VALUE); use a "
                                 "parameter name as fit specs do, e.g. air.pipe_A, "
                                 "fluid.viscosity, valves.transition_time") from None
        return _finite(name, float(value), source, "a finite number")
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ParameterError(f"{source}: {name} = {value!r} is not a number; give "
                             f"{_what(name)} in SI units")
    if isinstance(value, str):
        if dim is None:
            try:
                number = float(value)
            except ValueError:
                raise ParameterError(f"{source}: {name} = {value!r} is not a number; give "
                                     f"{what}") from None
        else:
            try:
                number = parse_quantity(value, dim, key=f"{source}: {name}")
            except UnitError as exc:
                raise ParameterError(str(exc)) from None
    else:
        number = float(value)
    _finite(name, number, source, what)
    try:
        checked = adapter.validate_python(
            number if dim is None or number == 0 else f"{number!r} {SI_UNIT[dim]}")
    except ValidationError as exc:
        reason = re.sub(r",? *\(?got .*$", "", exc.errors()[0]["msg"].removeprefix("Value error, "))
        raise ParameterError(f"{source}: {name} = {value!r}: {reason}; give {what}") from None
    return float(checked)


def check_parameters(values: Mapping[str, Any], source: str) -> dict[str, float]:
    """Every value of ``values`` through :func:`check_parameter`."""
    return {k: check_parameter(k, v, source) for k, v in values.items()}


def _finite(name: str, number: float, source: str, what: str) -> float:
    if not math.isfinite(number):
        raise ParameterError(f"{source}: {name} = {number!r} is not finite; give {what}")
    return number


def _what(name: str) -> str:
    try:
        return _kind(name)[2]
    except KeyError:
        return "a number"
