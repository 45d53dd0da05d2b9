"""Quantities with units, as written in rig files ("1.7526 mm", "100 psi", "37 N/um").

Every dimensional value in a rig file is a string with a unit; it is parsed here with pint
and returned as a float in SI units. Errors name the key and say what was expected.
"""

from __future__ import annotations

import math
import re
from functools import lru_cache

import pint

from pzh.errors import InputError

# Dimensions we accept, by name, as pint dimensionality strings.
DIMENSIONS: dict[str, str] = {
    "length": "[length]",
    "area": "[length] ** 2",
    "volume": "[volume]",
    "pressure": "[pressure]",
    "viscosity": "[pressure] * [time]",
    "density": "[mass] / [volume]",
    "stiffness": "[force] / [length]",
    "damping": "[force] * [time] / [length]",
    "mass": "[mass]",
    "force": "[force]",
    "time": "[time]",
    "frequency": "1 / [time]",
    "voltage": "[electric_potential]",
    "current": "[current]",
    "charge": "[charge]",
    "capacitance": "[capacitance]",
    "velocity": "[length] / [time]",
    "length_per_voltage": "[length] / [electric_potential]",
}

SI_UNIT: dict[str, str] = {
    "length": "m",
    "area": "m^2",
    "volume": "m^3",
    "pressure": "Pa",
    "viscosity": "Pa*s",
    "density": "kg/m^3",
    "stiffness": "N/m",
    "damping": "N*s/m",
    "mass": "kg",
    "force": "N",
    "time": "s",
    "frequency": "Hz",
    "voltage": "V",
    "current": "A",
    "charge": "C",
    "capacitance": "F",
    "velocity": "m/s",
    "length_per_voltage": "m/V",
}


class UnitError(InputError):
    """A value in a rig or experiment file has no unit, a wrong unit or cannot be parsed."""


@lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    """The one pint registry pzh uses (created lazily; pint registries are expensive), with
    ``rev`` for a revolution (``"180 rev/min"``)."""
    ureg = pint.UnitRegistry()
    ureg.define("@alias revolution = rev")
    return ureg


def _hertz(q: pint.Quantity) -> float:
    """A frequency in Hz. A rate of an angle (``rpm``, ``rev/min``, ``turn/s``,
    ``cycle/s``, ``rad/s``, ``deg/s``) counts turns: pint holds it in rad/s, and one turn a
    second, 2 pi rad/s, is 1 Hz (pint's own conversion to Hz would drop the angle and read
    1 rpm as 2 pi / 60 Hz)."""
    root = q.to_root_units()
    turns = dict(root.unit_items()).get("radian", 0)
    return float(root.magnitude) / (2.0 * math.pi) ** turns if turns else \
        float(q.to("Hz").magnitude)


def parse_quantity(value: object, dimension: str, key: str = "value") -> float:
    """Parse ``value`` (a string such as ``"100 psi"``) into a float in SI units.

    Parameters
    ----------
    value : str
        Number and unit, e.g. ``"1.7526 mm"``.
    dimension : str
        One of :data:`DIMENSIONS` (``"length"``, ``"pressure"``, ...).
    key : str
        Where the value came from, for the error message (``"stack.stiffness"``).

    >>> parse_quantity("100 psi", "pressure")
    689475.7293168363
    >>> parse_quantity("37 N/um", "stiffness")
    37000000.0

    A frequency in an angle's rate counts turns (one turn a second is 1 Hz):

    >>> parse_quantity("180 rpm", "frequency"), parse_quantity("2 turn/s", "frequency")
    (3.0, 2.0)
    """
    if dimension not in DIMENSIONS:
        raise InputError(f"unknown dimension {dimension!r}")
    example = f'"1 {SI_UNIT[dimension]}"'
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise UnitError(f"{key}: expected a quantity with a unit such as {example}, got {value!r}")
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise UnitError(f"{key}: {value!r} is not finite; give a finite number with its "
                            f"unit, e.g. {example}")
        if value == 0:
            return 0.0
        raise UnitError(
            f"{key}: {value!r} has no unit; write it with one, e.g. {example}"
        )
    if re.match(r"^\s*[-+]?\d*,\d", value):
        raise UnitError(f"{key}: {value!r} has a decimal comma; write the number with a point, "
                        f"e.g. {value.strip().replace(',', '.', 1)!r}")
    ureg = registry()
    try:
        q = ureg.Quantity(value.strip())
    except Exception as exc:  # pint raises several kinds of errors
        raise UnitError(f"{key}: cannot parse {value!r} as a quantity ({exc}); "
                        f"write e.g. {example}") from None
    if not isinstance(q, pint.Quantity) or q.dimensionless:
        if re.search(r"[A-Za-z]", re.sub(r"^\s*[-+]?[\d.]+(e[-+]?\d+)?", "", value.strip())):
            raise UnitError(f"{key}: {value!r}: the unit is not one pzh knows as a "
                            f"{dimension}; write it in another unit, e.g. {example}")
        if float(getattr(q, "magnitude", q)) == 0.0:
            return 0.0
        raise UnitError(f"{key}: {value!r} has no unit; write it with one, e.g. {example}")
    if not q.check(DIMENSIONS[dimension]):
        raise UnitError(
            f"{key}: {value!r} is not a {dimension} (it has dimension {q.dimensionality}); "
            f"write e.g. {example}"
        )
    out = _hertz(q) if dimension == "frequency" else float(q.to(SI_UNIT[dimension]).magnitude)
    if not math.isfinite(out):
        raise UnitError(f"{key}: {value!r} is not finite; give a finite number with its unit, "
                        f"e.g. {example}")
    return out

