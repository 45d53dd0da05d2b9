"""Rig description: a TOML file with units on every dimensional value, validated into typed models.

A rig reads like the test bench: the fluid, the stack, the masses, the output cylinder, the
valves, and the fluid *paths* in order, each a list of *components* made of geometric
*segments*. Built-in rigs live in ``pzh/rigs/`` (``nasser2000-double-ended`` is the default);
any TOML file in the same schema is a user rig. See ``docs/rig-format.md``.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from pzh import fluid as fl
from pzh.errors import InputError
from pzh.tomlfile import toml_text
from pzh.units import SI_UNIT, UnitError, parse_quantity

DEFAULT_RIG = "nasser2000-double-ended"


class RigError(InputError):
    """A rig file or an override is invalid; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class Range:
    """The physical range of a rig quantity in SI units, and why it ends there.

    ``low`` is refused itself when ``low_open`` (``> 0``), admitted otherwise (``>= 0``);
    ``None`` is no bound. The rig schema, and through it every parameter value
    (:func:`pzh.parameters.check_parameter`), refuses a value outside it."""

    dimension: str
    low: float | None = None
    low_open: bool = False
    high: float | None = None
    why: str = ""

    def text(self) -> str:
        """``in (0, 1e+04] Pa*s``, ``>= 0 N/m``: the range as a message gives it."""
        unit = SI_UNIT[self.dimension]
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}] {unit}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g} {unit}"
        if self.high is not None:
            return f"<= {self.high:g} {unit}"
        return f"in {unit}"


def quantity_range(annotation: Any) -> Range | None:
    """The :class:`Range` a quantity type of this schema carries (None: not a quantity)."""
    for meta in getattr(annotation, "__metadata__", ()):
        if isinstance(meta, Range):
            return meta
    return None


def _quantity(dimension: str, positive: bool = False, nonnegative: bool = False,
              high: float | None = None, low: float | None = None, why: str = ""):
    """A quantity with a unit, parsed to SI and checked against its physical range:
    ``> 0`` (``positive``), ``>= 0`` (``nonnegative``) or ``>= low``, and ``<= high``."""
    rng = Range(dimension, 0.0 if positive or nonnegative else low, positive, high, why)

    def parse(value: Any) -> float:
        if isinstance(value, float) and not isinstance(value, bool) and value != value:
            raise ValueError(f"is NaN; give a {dimension} with its unit, e.g. "
                             f"\"1 {SI_UNIT[dimension]}\"")
        try:
            out = parse_quantity(value, dimension, key="value")
        except UnitError as exc:
            raise ValueError(str(exc).removeprefix("value: ")) from None
        if positive and not out > 0:
            raise ValueError(f"must be > 0 (got {value!r})")
        if nonnegative and out < 0:
            raise ValueError(f"must be >= 0 (got {value!r})")
        reason = f" ({why})" if why else ""
        if low is not None and out < low:
            raise ValueError(f"must be at least {low:g} {SI_UNIT[dimension]}{reason} "
                             f"(got {value!r})")
        if high is not None and out > high:
            raise ValueError(f"must be at most {high:g} {SI_UNIT[dimension]}{reason} "
                             f"(got {value!r})")
        return out

    return Annotated[float, BeforeValidator(parse), rng]


# The physical ranges (docs/rig-format.md, "Physical ranges"): generous enough for any real
# rig, narrow enough that a typo of a few decades is refused where it is written.
_LENGTH = dict(high=100.0, why="longer than any line or part of a hydraulic actuator")
Length = _quantity("length", positive=True, **_LENGTH)
Stroke = _quantity("length", positive=True, high=0.01,
                   why="ten times the free stroke of the largest piezoelectric stacks")
Area = _quantity("area", positive=True, high=1e4, why="(100 m)^2")
Pressure = _quantity("pressure", positive=True, high=1e9,
                     why="above the 700 MPa of the highest-pressure hydraulics")
PressureNN = _quantity("pressure", nonnegative=True, high=1e9,
                       why="above the 700 MPa of the highest-pressure hydraulics")
BulkModulus = _quantity("pressure", positive=True, high=1e11,
                        why="above every liquid's; mercury's is 2.9e10 Pa, oils' 1-2e9 Pa")
Modulus = _quantity("pressure", low=1e5, high=2e12,
                    why="from below the softest silicone rubber's, ~1e6 Pa, to above "
                        "diamond's Young's modulus, 1.2e12 Pa")
Viscosity = _quantity("viscosity", positive=True, high=1e4,
                      why="hydraulic oils are 0.01-1 Pa*s, the thickest pumped liquids ~1e3")
Density = _quantity("density", low=100.0, high=25000.0,
                    why="liquids lie between ~600 kg/m^3 and mercury's 13 534 kg/m^3")
_STIFF = dict(high=1e12, why="a steel bar 100 mm across and 1.5 mm long; a rigid link "
                              "needs no more")
Stiffness = _quantity("stiffness", positive=True, **_STIFF)
StiffnessNN = _quantity("stiffness", nonnegative=True, **_STIFF)
DampingNN = _quantity("damping", nonnegative=True, high=1e9,
                      why="1 MN at 1 mm/s, a damper that holds the piston still")
Mass = _quantity("mass", positive=True, high=1e4, why="10 t, the payload of a crane")
_FORCE = dict(high=1e8, why="the largest hydraulic presses, 10 000 t")
ForceNN = _quantity("force", nonnegative=True, **_FORCE)
Force = _quantity("force", low=-1e8, **_FORCE)
TransitionTime = _quantity("time", nonnegative=True, high=1.0,
                           why="valves switch in 1-100 ms; one of 1 s pumps below 0.5 Hz")
Delay = _quantity("time", low=-1.0, high=1.0, why="a drive shifted by a second is another "
                                                  "test")
TimeNN = _quantity("time", nonnegative=True)
_VOLT = dict(high=1e4, why="piezoelectric stacks are driven at up to ~1 kV")
Voltage = _quantity("voltage", positive=True, **_VOLT)
SignedVoltage = _quantity("voltage", low=-1e4, **_VOLT)
Current = _quantity("current", positive=True, high=1e3, why="a thousand times a stack "
                                                             "amplifier's ~1 A")
Capacitance = _quantity("capacitance", positive=True, high=0.1,
                        why="a thousand times the largest stacks' ~100 uF")
Velocity = _quantity("velocity", positive=True, high=10.0,
                     why="faster than any output piston")
Frequency = _quantity("frequency", positive=True, high=1e6, why="1 MHz")
LengthPerVoltage = _quantity("length_per_voltage", positive=True, high=1e-3,
                             why="10 mm of stroke at 10 V; stacks give 0.1-1 um/V")


def _fraction(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number in [0, 1) (a volume fraction), got {value!r}")
    if not 0.0 <= value < 1.0:
        raise ValueError(f"must be in [0, 1) (a volume fraction: 0.001 % is 1e-5), got {value!r}")
    return float(value)


Fraction = Annotated[float, BeforeValidator(_fraction)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class Fluid(_Model):
    """Hydraulic oil and entrained air (thesis sec. 3.4, app. D)."""

    density: Density
    viscosity: Viscosity
    bulk_modulus: BulkModulus
    fill_pressure: Pressure
    air_fraction: Fraction = 1e-5
    gamma: Annotated[float, Field(ge=1.0, le=2.0)] = 1.4
    re_ref: Annotated[float, Field(gt=0.0)] = fl.RE_REF_THESIS
    vapour_pressure: PressureNN = 0.0
    air_law: Literal["linear", "polytropic", "auto"] = "auto"
    pressure_floor: Pressure = 1000.0
    inertance_correction_frequency: Annotated[
        Frequency | None, BeforeValidator(lambda v: None if isinstance(v, str)
                                          and v.strip().lower() == "off" else v)] = None
    """Off (the default; ``"off"`` says so too) or the frequency the lumps' inertance is
    corrected at."""

    @field_validator("inertance_correction_frequency", mode="before")
    @classmethod
    def _off(cls, v: Any) -> Any:
        if isinstance(v, int | float) and not isinstance(v, bool) and v == 0:
            raise ValueError("0 is no frequency; for no correction leave the key out or "
                             "write \"off\"")
        return v
    line_friction: Literal["steady", "unsteady"] = "steady"
    """``steady``: each lump's laminar resistance is Hagen-Poiseuille's at every frequency
    (the thesis's model). ``unsteady``: the exact frequency dependence of laminar pipe flow
    (Womersley's profile; more resistance and the 4/3 to 1 inertance of eq. 3.53 as the
    frequency rises) through five states per branch (:func:`pzh.fluid.unsteady_friction_ratio`).
    """

    @model_validator(mode="after")
    def _liquid_at_rest(self) -> Fluid:
        if not self.vapour_pressure < self.fill_pressure:
            raise ValueError(
                f"fluid.vapour_pressure ({self.vapour_pressure:g} Pa) must be below "
                f"fluid.fill_pressure ({self.fill_pressure:g} Pa): the liquid would boil at "
                "rest; check both values (mineral oils: below 1 kPa at 20 C)")
        return self

    @model_validator(mode="after")
    def _one_inertance_correction(self) -> Fluid:
        if self.line_friction == "unsteady" and self.inertance_correction_frequency is not None:
            raise ValueError("fluid: line_friction = \"unsteady\" already gives the 4/3 "
                             "inertance at low frequency (eq. 3.53); remove "
                             "inertance_correction_frequency")
        return self


class Stack(_Model):
    """Piezoelectric stack (sec. 2.3) and the limits of its drive.

    ``min_voltage`` to ``max_voltage`` is the stack's voltage range (fig. 2.13: -20 to
    150 V); a rig without ``min_voltage`` has a unipolar drive, 0 V to ``max_voltage`` (the
    amplifier's 0-150 V of app. A). ``max_current`` is the amplifier's (sec. 2.2: 1.55 A).
    A drive whose level is free (a charge from a current) fits when its peak-to-peak voltage
    is within the range; one whose level is known must stay inside it
    (:func:`pzh.simulate.stack_voltage_check`).
    """

    stiffness: Stiffness
    free_stroke: Stroke
    rated_voltage: Voltage
    capacitance: Capacitance
    control: Literal["charge", "current", "voltage"] = "charge"
    min_voltage: SignedVoltage = 0.0
    max_voltage: Voltage = 150.0
    max_current: Current = 1.55

    @property
    def x_o(self) -> float:
        """Free displacement per volt [m/V]."""
        return self.free_stroke / self.rated_voltage

    @model_validator(mode="after")
    def _blocked_capacitance_positive(self) -> Stack:
        if self.capacitance - self.stiffness * self.x_o**2 <= 0:
            raise ValueError(
                "stack: capacitance - stiffness * (free_stroke/rated_voltage)^2 must be > 0 "
                "(the blocked capacitance of eq. 2.36); check the three values"
            )
        return self

    @model_validator(mode="after")
    def _voltage_range(self) -> Stack:
        if not self.min_voltage < self.max_voltage:
            raise ValueError(
                f"stack: min_voltage ({self.min_voltage:g} V) must be below max_voltage "
                f"({self.max_voltage:g} V), e.g. min_voltage = \"-20 V\", max_voltage = "
                "\"150 V\" (thesis fig. 2.13)"
            )
        return self


class Mechanics(_Model):
    """Lumped masses and the input rod stiffness (sec. 2.4, fig. 2.17-2.18)."""

    rod_mass: Mass
    rod_stiffness: Stiffness
    pump_piston_mass: Mass
    output_piston_mass: Mass


class Cylinder(_Model):
    """Output cylinder. Piston areas are those of the chamber segments at its two faces."""

    kind: Literal["double-ended", "single-ended"] = "double-ended"
    initial_offset: _quantity("length", positive=True, **_LENGTH) | None = None
    """x_il of eq. 2.41: the single-ended cylinder's piston from its equilibrium, which sets
    the spring of the pressure on the rod's unequal areas; a double-ended cylinder has none."""
    volumes: Literal["variable", "fixed"] = "variable"

    @model_validator(mode="after")
    def _offset(self) -> Cylinder:
        if self.kind == "single-ended" and self.initial_offset is None:
            raise ValueError("a single-ended cylinder needs initial_offset (x_il of eq. 2.41), "
                             "e.g. initial_offset = \"2500 um\" in [cylinder]")
        if self.kind == "double-ended" and self.initial_offset is not None:
            raise ValueError("initial_offset (x_il of eq. 2.41) is a single-ended cylinder's; a "
                             "double-ended one has equal areas and no such spring: remove it or "
                             "set kind = \"single-ended\"")
        return self


class Load(_Model):
    """External load on the output piston (spring, damper, constant force)."""

    stiffness: StiffnessNN = 0.0
    damping: DampingNN = 0.0
    force: Force = 0.0


class Friction(_Model):
    """Seal friction on the output piston: Coulomb (smoothed with tanh) plus viscous."""

    coulomb: ForceNN = 0.0
    viscous: DampingNN = 0.0
    smoothing_velocity: Velocity = 1e-4


class Valves(_Model):
    """Active valves (sec. 2.7): transition time of the opening ramp, leakage when closed."""

    transition_time: TransitionTime = 0.05
    motion: Literal["stroke", "rate"] = "stroke"
    """How a partly open valve closes: "stroke" = every transition lasts the transition time
    (thesis fig. 5.59, table 5.3); "rate" = at the full-stroke rate (pzh.valves)."""
    leakage: Annotated[float, Field(ge=0.0, lt=1.0)] = 1e-6
    law: Literal["laminar", "orifice"] = "laminar"
    discharge_coefficient: Annotated[float, Field(gt=0.0, le=1.0)] = 0.61


class Wall(_Model):
    """Elastic wall of a segment, for the compliance term of eq. 3.42."""

    thickness: Length
    modulus: Modulus
    model: Literal["thin", "thick"] = "thin"
    poisson: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.3


def _group_name(value: str) -> str:
    if value.strip() and value != value.strip():
        raise ValueError(f"group {value!r}: spaces around the name; write group = "
                         f"{value.strip()!r}")
    if not value.strip():
        raise ValueError(f"group {value!r}: give the identification group a name (its air is "
                         "air.GROUP), e.g. group = \"pipe_A\", or leave the key out to use the "
                         "component's name")
    return value


GroupName = Annotated[str, AfterValidator(_group_name)]
"""An identification group's name (its air is ``air.GROUP``): not empty, no outer spaces."""


class Fitting(_Model):
    """A fitting of a segment given by geometry; its loss factor comes from ``fluids``.

    ``bend``: the segment turns by ``angle`` (degrees) on a centreline ``radius``.
    ``contraction`` and ``expansion``: a sudden change of section between the segment's
    diameter ``D`` and ``D2``, in the path's flow order (``from`` to ``to``): a
    contraction narrows from ``D`` to ``D2 < D``, an expansion widens to ``D2 > D``
    (checked by :class:`Segment`, which knows ``D``)."""

    kind: Literal["bend", "contraction", "expansion"]
    angle: Annotated[float | None, Field(gt=0.0, le=180.0)] = None
    radius: Length | None = None
    D2: Length | None = None

    @model_validator(mode="after")
    def _keys(self) -> Fitting:
        if self.kind == "bend":
            missing = [k for k in ("angle", "radius") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"a bend needs {' and '.join(missing)}, e.g. {{kind = "
                                 "\"bend\", angle = 90, radius = \"5 mm\"} (angle in degrees)")
            if self.D2 is not None:
                raise ValueError("a bend keeps its diameter: remove D2 (a change of section "
                                 "is a fitting of its own, kind = \"contraction\" or "
                                 "\"expansion\")")
            return self
        if self.D2 is None:
            raise ValueError(f"{'a' if self.kind == 'contraction' else 'an'} {self.kind} "
                             "needs D2, the diameter it "
                             f"{'narrows' if self.kind == 'contraction' else 'widens'} to, "
                             f"e.g. {{kind = \"{self.kind}\", D2 = \"1.5 mm\"}}")
        given = [k for k in ("angle", "radius") if getattr(self, k) is not None]
        if given:
            raise ValueError(f"{'a' if self.kind == 'contraction' else 'an'} {self.kind} "
                             f"has no {' or '.join(given)}: remove "
                             f"{' and '.join(given)} (a bend is a fitting of its own, "
                             "kind = \"bend\")")
        return self

    def section_problem(self, D: float) -> str | None:
        """What is wrong with a contraction's or expansion's ``D2`` on a segment of
        diameter ``D`` (a contraction to a larger diameter, an expansion to a smaller one,
        either to the same), or None."""
        if self.kind == "bend" or self.D2 is None:
            return None
        d, d2 = f"{D * 1e3:.6g} mm", f"{self.D2 * 1e3:.6g} mm"
        if math.isclose(self.D2, D, rel_tol=1e-9):
            return (f"D2 = D = {d}: no change of section and no loss; remove the fitting, "
                    f"or give D2 the diameter the {self.kind} leads to")
        if self.kind == "contraction" and self.D2 > D:
            return (f"a contraction narrows the flow, but D2 = {d2} is larger than the "
                    f"segment's D = {d}; use kind = \"expansion\" (the flow widens from D "
                    f"to D2), or give D2 < D if the diameters are swapped")
        if self.kind == "expansion" and self.D2 < D:
            return (f"an expansion widens the flow, but D2 = {d2} is smaller than the "
                    f"segment's D = {d}; use kind = \"contraction\" (the flow narrows from D "
                    f"to D2), or give D2 > D if the diameters are swapped")
        return None

    def loss_factor(self, D: float, re: float) -> float:
        """Loss factor K referred to the velocity in the segment of diameter ``D``. ``fluids``
        gives a contraction's and an expansion's K referred to the velocity in the smaller
        pipe, so a contraction's is scaled by ``(D/D2)^4`` (the same pressure loss over
        the segment's dynamic pressure)."""
        from fluids import fittings

        if self.kind == "bend":
            return float(fittings.bend_rounded(Di=D, angle=self.angle, rc=self.radius, Re=re))
        problem = self.section_problem(D)
        if problem:
            raise ValueError(problem)
        if self.kind == "contraction":
            return float(fittings.contraction_sharp(Di1=D, Di2=self.D2)) * (D / self.D2) ** 4
        return float(fittings.diffuser_sharp(Di1=D, Di2=self.D2))


class Segment(_Model):
    """A piece of constant section: ``D x L``, minor losses, wall, air, lump count."""

    name: str | None = None
    D: Length
    L: Length
    D_inner: Length | None = None
    A: Area | None = None
    ld: Annotated[float, Field(ge=0.0)] = 0.0
    K: Annotated[float, Field(ge=0.0)] = 0.0
    fittings: list[Fitting] = []
    wall: Wall | None = None
    air_fraction: Fraction | None = None
    lumps: Annotated[int, Field(ge=1, le=1000, strict=True)] = 1
    group: GroupName | None = None
    valve: Literal["A", "B"] | None = None

    @model_validator(mode="after")
    def _area(self) -> Segment:
        if self.D_inner is not None and self.D_inner >= self.D:
            raise ValueError("D_inner must be smaller than D (an annulus)")
        if self.D_inner is not None and self.A is not None:
            raise ValueError("give either D_inner (annulus) or A, not both")
        for i, f in enumerate(self.fittings):
            problem = f.section_problem(self.D)
            if problem:
                raise ValueError(f"fittings[{i}] ({f.kind}): {problem}")
        return self

    @property
    def area(self) -> float:
        if self.A is not None:
            return self.A
        if self.D_inner is not None:
            return fl.annulus_area(self.D, self.D_inner)
        return fl.circle_area(self.D)

    def total_ld(self, re_ref: float) -> float:
        """Equivalent length ratio of all minor losses: ``ld + K/f + sum(fittings K)/f``."""
        K = self.K + sum(f.loss_factor(self.D, re_ref) for f in self.fittings)
        return self.ld + fl.ld_from_K(K, re_ref)


class Component(_Model):
    """A named part of a path (a pipe, a connector, a valve body) made of segments."""

    name: str
    group: GroupName | None = None
    segments: Annotated[list[Segment], Field(min_length=1)]


Terminal = str  # "pump", "cylinder.A", "cylinder.B", "reservoir.NAME", "closed" or a junction


class FluidPath(_Model):
    """Components in flow order from ``from`` to ``to``."""

    name: str
    from_: Terminal = Field(alias="from")
    to: Terminal
    components: Annotated[list[Component], Field(min_length=1)]


class Reservoir(_Model):
    pressure: Pressure


class Rig(_Model):
    """A whole piezohydraulic unit."""

    name: str
    description: str = ""
    reference: str = ""
    fluid: Fluid
    stack: Stack
    mechanics: Mechanics
    cylinder: Cylinder = Cylinder()
    load: Load = Load()
    friction: Friction = Friction()
    valves: Valves = Valves()
    reservoirs: dict[str, Reservoir] = {}
    paths: Annotated[list[FluidPath], Field(min_length=1)]

    @model_validator(mode="after")
    def _topology(self) -> Rig:
        names = [p.name for p in self.paths]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"paths: the name {twice[0]!r} is given to more than one path; "
                             "give each path its own name")
        ends = [p.from_ for p in self.paths] + [p.to for p in self.paths]
        for t in ("pump", "cylinder.A", "cylinder.B"):
            if ends.count(t) > 1:
                raise ValueError(f"paths: terminal {t!r} is used by more than one path end")
        junction_ends = [p.to for p in self.paths]
        for p in self.paths:
            for key, end in (("from", p.from_), ("to", p.to)):
                named = [t for t in ("pump", "cylinder.A", "cylinder.B", "closed")
                         if end != t and end.lower() == t.lower()]
                if named:
                    raise ValueError(f"paths.{p.name}.{key} = {end!r}: write {named[0]!r} "
                                     "(terminal names are case-sensitive; this one would be "
                                     "read as a junction)")
                if end.startswith("reservoir.") and end.split(".", 1)[1] not in self.reservoirs:
                    raise ValueError(f"paths.{p.name}: {end!r} is not defined in [reservoirs]")
                if end.startswith("cylinder.") and end not in ("cylinder.A", "cylinder.B"):
                    raise ValueError(f"paths.{p.name}: unknown cylinder face {end!r}; "
                                     "use cylinder.A or cylinder.B")
            if _is_junction(p.from_) and p.from_ not in junction_ends:
                raise ValueError(
                    f"paths.{p.name}: starts at junction {p.from_!r}, which no path ends at; "
                    "a junction is the last node of the path whose 'to' names it"
                )
        # a unit (a cylinder port reached) needs the pump and both ports, and every junction
        # joins two paths; a rig of lines alone (reservoirs, junctions, closed ends: the
        # analytic cases) needs neither
        # (a rig of lines alone may end one at a named node: the analytic cases' probes)
        if {"cylinder.A", "cylinder.B"} & set(ends):
            for t in ("pump", "cylinder.A", "cylinder.B"):
                if t not in ends:
                    raise ValueError(f"paths: no path reaches {t!r}; every cylinder port and "
                                     "the pump need a path (a port without flow is a path to "
                                     "'closed')")
            for p in self.paths:
                for end in (p.from_, p.to):
                    if _is_junction(end) and ends.count(end) < 2:
                        raise ValueError(
                            f"paths.{p.name}: junction {end!r} has one connection; a junction "
                            "joins two or more paths (check the name, or end the path at a "
                            "cylinder port, a reservoir or 'closed')")
        valves = [s.valve for _, _, s in self.segments() if s.valve]
        for v in set(valves):
            if valves.count(v) > 1:
                raise ValueError(f"valve {v!r} is marked on more than one segment; mark it on "
                                 "its orifice segment only")
        if {"cylinder.A", "cylinder.B"} & set(ends):
            missing = sorted({"A", "B"} - set(valves))
            if missing:
                raise ValueError(f"valve {missing[0]!r} is marked on no segment; set "
                                 "valve = \"A\" and valve = \"B\" on the orifice segments "
                                 "of the unit's two active valves")
        air: dict[str, float] = {}
        for _, comp, seg in self.segments():
            g = group_of(comp, seg)
            a = seg.air_fraction if seg.air_fraction is not None else self.fluid.air_fraction
            if g in air and not math.isclose(air[g], a, rel_tol=1e-12, abs_tol=0.0):
                raise ValueError(
                    f"group {g!r}: its segments have different air fractions ({air[g]} and {a}); "
                    "an identification group shares one air fraction: split the group"
                )
            air[g] = a
        return self

    def segments(self) -> Iterable[tuple[FluidPath, Component, Segment]]:
        for p in self.paths:
            for c in p.components:
                for s in c.segments:
                    yield p, c, s

    def groups(self) -> list[str]:
        out: list[str] = []
        for _, c, s in self.segments():
            g = group_of(c, s)
            if g not in out:
                out.append(g)
        return out

    def group_air_fraction(self, group: str) -> float:
        for _, c, s in self.segments():
            if group_of(c, s) == group:
                return s.air_fraction if s.air_fraction is not None else self.fluid.air_fraction
        raise KeyError(group)


def group_of(component: Component, segment: Segment) -> str:
    """Identification group of a segment: its own, else its component's, else the component name."""
    return segment.group or component.group or component.name


def _is_junction(terminal: str) -> bool:
    return not (terminal in ("pump", "closed") or terminal.startswith(("cylinder.", "reservoir.")))


# --------------------------------------------------------------------------------------
# loading and overrides


def builtin_rigs() -> list[str]:
    """Names of the rigs shipped with pzh."""
    return sorted(
        p.name.removesuffix(".toml")
        for p in resources.files("pzh.rigs").iterdir()
        if p.name.endswith(".toml")
    )


def rig_reference(value: str, base: str | Path | None) -> str:
    """A rig as a file names it: a built-in name stays a name; a path (``*.toml`` or with a
    folder) is made absolute against the folder of ``base``, the file that names it, so the
    same file is meant wherever pzh runs from. An unknown name or a missing file is refused."""
    text = str(value)
    looks_like_path = text.endswith(".toml") or "/" in text or "\\" in text
    if not looks_like_path:
        if text not in builtin_rigs():
            raise RigError(f"unknown rig {text!r}: give a TOML file (relative to "
                           f"{Path(base).name if base else 'this folder'}) or one of "
                           f"{', '.join(builtin_rigs())}")
        return text
    path = Path(text)
    if not path.is_absolute() and base is not None:
        path = Path(base).resolve().parent / path
    path = path.resolve()
    if not path.is_file():
        raise RigError(f"{path}: no such rig file" + (f" (named in {base})" if base else ""))
    return str(path)


def rig_identity(rig: Rig) -> str:
    """The SHA-256 of a rig's validated content: two files with one rig are one rig, two rigs
    under one name are two. Its name, description and reference are words about the rig and
    are left out; so is every value at its schema default, so that a key the schema gains
    with a default leaves the rigs written before it (and the results that record them) the
    rig they were."""
    content = rig.model_dump(mode="json", exclude_defaults=True,
                             exclude={"name", "description", "reference"})
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def _read_toml(rig: str | Path, _seen: tuple[str, ...] = ()) -> tuple[dict[str, Any], str]:
    data, text_source, path = _own_toml(rig)
    if "base" in data:
        data = _with_base(data, path, text_source, _seen)
    return data, text_source


def _own_toml(rig: str | Path) -> tuple[dict[str, Any], str, Path | None]:
    """A rig file's own keys (its base not merged), how to name it, and its path (None for a
    built-in rig)."""
    text_source: str
    path = Path(rig)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise RigError(f"{path}: no such rig file; built-in rigs are "
                           f"{', '.join(builtin_rigs())}")
        if path.is_dir():
            raise RigError(f"{path}: is a folder; give a rig TOML file or one of "
                           f"{', '.join(builtin_rigs())}")
        text_source = str(path)
        if path.suffix.lower() == ".json":
            raise RigError(f"{path}: a JSON file, not a rig (a rig is TOML); a fit's "
                           "result.json is given as --params, which brings its rig")
        raw = path.read_bytes()
    else:
        name = str(rig)
        if name not in builtin_rigs():
            raise RigError(
                f"unknown rig {name!r}: give a TOML file or one of {', '.join(builtin_rigs())}"
            )
        text_source = f"built-in rig {name}"
        raw = resources.files("pzh.rigs").joinpath(f"{name}.toml").read_bytes()
    data = toml_text(raw, text_source, RigError)
    return data, text_source, path if text_source == str(path) else None


def _written_in(rig: str | Path, loc: tuple[Any, ...]) -> str:
    """The file of a rig's chain of bases that writes the key at ``loc`` (a rig file's own
    key wins over its base's; ``paths`` is replaced whole)."""
    seen: set[str] = set()
    while True:
        data, source, path = _own_toml(rig)
        node: Any = data
        for item in loc[:2]:
            if not isinstance(node, dict) or item not in node:
                node = None
                break
            node = node[item]
        if node is not None or "base" not in data or source in seen:
            return source
        seen.add(source)
        try:
            rig = rig_reference(str(data["base"]), path)
        except RigError:
            return source


def _with_base(data: dict[str, Any], path: Path | None, source: str,
               seen: tuple[str, ...]) -> dict[str, Any]:
    """A rig file that starts from another (``base = "NAME"`` or a file relative to it):
    the base's tables with this file's keys in them replaced, a list (``paths``) replaced
    whole. One rig differing in a few keys is written as those keys."""
    ref = data.pop("base")
    if not isinstance(ref, str):
        raise RigError(f"{source}: base: give a built-in rig's name or a rig file, "
                       f"e.g. base = \"{DEFAULT_RIG}\"")
    try:
        target = rig_reference(ref, path)
    except RigError as exc:
        raise RigError(f"{source}: base: {exc}") from None
    if target in seen:
        raise RigError(f"{source}: base: {ref!r} starts from this file again "
                       f"({' -> '.join(seen + (target,))}); remove one base")
    base, _ = _read_toml(target, _seen=seen + (target,))
    out = copy.deepcopy(base)
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _format_errors(source: str, exc: ValidationError, data: Mapping[str, Any],
                   overrides: Mapping[str, Any] | None = None, origin: str | None = None,
                   rig: str | Path | None = None) -> str:
    lines = [f"{source}: invalid rig ({exc.error_count()} problem(s))"]
    own = set(_own_toml(rig)[0]) if rig is not None else set()  # this file's own keys
    for err in exc.errors():
        key = _dotted(err["loc"], data)
        if rig is not None and "base" in own:
            where = _written_in(rig, tuple(err["loc"]))
            if where != source:
                key = f"{key} (in its base, {where})"
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = _unknown_key(err["loc"])
        elif err["type"] == "list_type" and isinstance(err.get("input"), dict):
            name = str(err["loc"][-1])
            msg = (f"written as one table; a segment's {name} is a list of inline tables: "
                   f"write {name} = [{{ kind = \"bend\", angle = 90, radius = \"5 mm\" }}]"
                   if name == "fittings" else
                   f"written as one table [{name}]; each entry is a table of the array "
                   f"[[{name}]], e.g. [[{name}]] with name = ... below it")
        elif err["type"] in ("dict_type", "model_type") and len(err["loc"]) == 2 \
                and err["loc"][0] == "reservoirs" and not isinstance(err.get("input"), dict):
            msg = ("each reservoir is a table named by its key: write [reservoirs.tank] with "
                   f"{err['loc'][1]} = ... below it (a path ends at it as reservoir.tank)")
        elif err["type"] == "dict_type" and isinstance(err.get("input"), list) \
                and tuple(err["loc"]) == ("reservoirs",):
            msg = ("written as an array [[reservoirs]]; each reservoir is a table named by "
                   "its key, e.g. [reservoirs.tank] with pressure = \"2 bar\" below it "
                   "(a path ends at it as reservoir.tank)")
        elif err["type"] in ("dict_type", "model_type") and not isinstance(err.get("input"),
                                                                           dict):
            name = str(err["loc"][-1])
            example = {"wall": '{ thickness = "0.7 mm", modulus = "190 GPa" }'}.get(
                name, "{ KEY = VALUE, ... }")
            msg = (f"must be a table (got {err.get('input')!r}); write {name} = {example}"
                   + (f", or a [{name}] table" if len(err["loc"]) == 1 else ""))
        elif err["type"] in ("int_type", "int_parsing", "int_from_float"):
            msg = (f"give a whole number without quotes, e.g. {err['loc'][-1]} = 4 "
                   f"(got {err['input']!r})")
        if (key.startswith(("paths", "(top level)")) and "path" in msg and rig is not None
                and {"base", "paths"} <= own):
            msg += ("; this file's [[paths]] replace its base's paths whole: list every "
                    "path, not only the one that changes")
        lines.append(f"  {key}: {msg}{_set_by(err['loc'], overrides, origin)}")
    return "\n".join(lines)


def _set_by(loc: tuple[Any, ...], overrides: Mapping[str, Any] | None,
            origin: str | None) -> str:
    """Where a problem of a top-level table came from when overrides set keys in it: the
    rig file alone is valid, so the message names the override too."""
    if not overrides or not loc:
        return ""
    said = [k for k in overrides if k.split(".", 1)[0] == loc[0]]
    if not said:
        return ""
    how = ", ".join(f"--set {k}={overrides[k]}" if origin is None else
                    f"{origin}.{k} = {overrides[k]!r}" for k in said)
    return f" (after {how})"


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The rig schema's model that holds the key at ``loc`` (pydantic's error location), or
    None where the location leaves the declared tables."""
    cls: type[BaseModel] = Rig
    for item in loc[:-1]:
        if isinstance(item, int):
            continue
        field = cls.model_fields.get(item) or next(
            (f for f in cls.model_fields.values() if f.alias == item), None)
        if field is None:
            continue  # a dict key (reservoirs.NAME, paths['B'])
        found = _model_in(field.annotation)
        if found is None:
            return None
        cls = found
    return cls


def _model_in(ann: Any) -> type[BaseModel] | None:
    """The first pydantic model named in a type annotation (through list, dict, Optional)."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in get_args(ann):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _unknown_key(loc: tuple[Any, ...]) -> str:
    """The message for a key the rig schema does not have: a close match and the keys its
    table takes."""
    cls = _model_at(loc)
    if cls is None:
        return "not a key of the rig format; remove it (docs/rig-format.md lists the keys)"
    keys = [f.alias or n for n, f in cls.model_fields.items()]
    if cls is Rig:
        keys = ["base", *keys]
    where = "a rig file's top level" if cls is Rig else f"this table ({cls.__name__.lower()})"
    near = difflib.get_close_matches(str(loc[-1]), keys, n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"not a key of the rig format; {hint}{where} takes: {', '.join(keys)}"


def _dotted(loc: tuple[Any, ...], data: Any) -> str:
    """Turn pydantic's location into a dotted key, naming list items by their 'name'."""
    parts: list[str] = []
    node = data
    for item in loc:
        if isinstance(item, int) and isinstance(node, list) and item < len(node):
            node = node[item]
            label = node.get("name") if isinstance(node, dict) else None
            parts.append(f"[{item}]" if label is None else f"[{label!r}]")
            continue
        if isinstance(item, str) and item.startswith("function-"):
            continue
        parts.append(("." if parts else "") + str(item))
        node = node.get(item) if isinstance(node, dict) else None
    return "".join(parts) or "(top level)"


def _coerce(value: str | float | int | bool) -> Any:
    if not isinstance(value, str):
        return value
    v = value.strip()
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def settable_keys() -> list[str]:
    """Dotted keys that ``--set`` accepts (scalar fields of the top-level tables)."""
    keys = []
    for section, field in Rig.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            for name in ann.model_fields:
                keys.append(f"{section}.{name}")
    return keys


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any],
                    origin: str | None = None) -> dict[str, Any]:
    """Apply ``--set KEY=VALUE`` overrides to raw rig data (before validation).

    ``fluid.air_fraction`` sets a uniform air fraction: it also clears every segment's own.
    ``origin`` names where the values come from in messages (``"FILE: parameters"`` for a
    sweep's ``parameters.KEY``); by default they are ``--set KEY=VALUE``.
    """
    def said(key: str, value: Any = None) -> str:
        if origin is None:
            return f"--set {key}" + ("" if value is None else f"={value}")
        return f"{origin}.{key}" + ("" if value is None else f" = {value!r}")

    out = copy.deepcopy(data)
    allowed = settable_keys()
    for key, value in overrides.items():
        if key not in allowed:
            raise RigError(
                f"{said(key)}: unknown key; settable keys are: {', '.join(allowed)}"
            )
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = _coerce(value)
        if key == "fluid.air_fraction":
            own = []
            for p in out.get("paths", []):
                for c in p.get("components", []):
                    for s in c.get("segments", []):
                        if s.pop("air_fraction", None) is not None:
                            own.append(f"{p.get('name')}/{c.get('name')}")
            if own:
                instead = ("--param air.GROUP=VALUE" if origin is None
                           else f"{origin}.\"air.GROUP\"")
                warnings.warn(f"{said(key, value)} is the air of every segment: "
                              f"it replaces the own air fraction of {len(own)} segment(s) "
                              f"({', '.join(sorted(set(own)))}); set one group's air with "
                              f"{instead} instead", stacklevel=2)
    return out


def load_rig(rig: str | Path = DEFAULT_RIG, overrides: Mapping[str, Any] | None = None,
             origin: str | None = None) -> Rig:
    """Load a built-in rig by name or a TOML rig file, apply overrides and validate it.
    ``origin`` names where the overrides come from (:func:`apply_overrides`)."""
    data, source = _read_toml(rig)
    with warnings.catch_warnings(record=True) as said:  # said only of a rig that validates
        warnings.simplefilter("always")
        if overrides:
            data = apply_overrides(data, overrides, origin)
        _not_an_experiment(data, source)
        try:
            out = Rig.model_validate(data)
        except ValidationError as exc:
            raise RigError(_format_errors(source, exc, data, overrides, origin, rig)) from None
    for w in said:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return out


def _not_an_experiment(data: Mapping[str, Any], source: str) -> None:
    """Refuse an experiment description given where a rig belongs, by its tables; and a
    ``base`` written inside a table, where it would be read as that table's key."""
    inside = next((k for k, v in data.items() if isinstance(v, dict) and "base" in v), None)
    if inside is not None:
        raise RigError(f"{source}: {inside}.base: base is a key of the file's top level; "
                       f"write base = {data[inside]['base']!r} above the first table")
    tables = [k for k in ("experiment", "columns", "conditioning") if k in data]
    if tables and "stack" not in data and "base" not in data:
        raise RigError(f"{source}: an experiment description ([{'], ['.join(tables)}]), not a "
                       "rig; give it to pzh inspect or a fit spec, and the rig as a built-in "
                       "name or a rig file (e.g. --rig nasser2000-double-ended)")


def parse_set(items: Iterable[str]) -> dict[str, str]:
    """Parse CLI ``KEY=VALUE`` strings."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise RigError(f"--set {item!r}: write KEY=VALUE, "
                           "e.g. --set fluid.viscosity='0.03 Pa*s'")
        k, v = item.split("=", 1)
        if k.strip() in out:
            raise RigError(f"--set {k.strip()}: given twice; give each key once")
        v = v.strip()
        if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":  # quotes a shell left in
            v = v[1:-1].strip()
        out[k.strip()] = v
    return out
