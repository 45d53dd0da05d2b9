"""The ``pzh`` command: rigs, simulation, linear analysis, measurements, fits, predictions
and sweeps.

One parser and one function per command, each thin over a library call; it is one module
(longer than 600 lines) so that the shared options (``--rig``, ``--set``, ``--params``,
``--solver``, ``--jobs``) are defined once and read the same in every command's ``--help``.
Bad input ends in one line naming the file or key and the fix, and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import typing
import warnings
from collections.abc import Sequence
from pathlib import Path

from pzh.identify.spec import DRIVES
from pzh.rig import DEFAULT_RIG, Rig, RigError, builtin_rigs, load_rig, parse_set
from pzh.schema import MAX_JOBS, MAX_MULTISTART
from pzh.units import UnitError, parse_quantity


def _warning_line(message: Warning | str, category: type[Warning], *_: object,
                  **__: object) -> str:
    """A warning as the command prints it: one line, no source location."""
    return f"pzh: warning: {message}\n"


def _whole(lo: int, hi: int, example: int) -> typing.Callable[[str], int]:
    """A whole-number flag in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = lo - 1
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: give a whole number in [{lo}, {hi}], "
                                             f"e.g. {example}")
        return n
    parse.__name__ = "whole number"  # argparse's word for the type in its messages
    return parse


def _number(lo: float, hi: float, unit: str, example: str,
            open_lo: bool = True) -> typing.Callable[[str], float]:
    """A finite number flag in (lo, hi], or [lo, hi] when not ``open_lo``."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi):
            low = f"> {lo:g}" if open_lo else f">= {lo:g}"
            raise argparse.ArgumentTypeError(f"{text!r}: give a number {low} and <= {hi:g}"
                                             f"{unit}, e.g. {example}")
        return v
    parse.__name__ = "number"
    return parse


def _frequency(text: str) -> float:
    """A drive frequency flag: a number of Hz, or a frequency with its unit ("0.5 kHz",
    "180 rpm"), in the drives' range."""
    from pzh.drives import FREQ_RANGE

    lo, hi = FREQ_RANGE
    try:
        f = float(text)
    except ValueError:
        try:
            f = parse_quantity(text, "frequency", "--freq")
        except UnitError as exc:
            what = str(exc).removeprefix("--freq: ").split("; write")[0]
            raise argparse.ArgumentTypeError(
                f"{what}; give a number of Hz from {lo:g} to {hi:g}, e.g. 50, or a frequency "
                "with its unit, e.g. '50 Hz'") from None
    if not (math.isfinite(f) and lo <= f <= hi):
        raise argparse.ArgumentTypeError(f"{text!r}: give a drive frequency from {lo:g} to "
                                         f"{hi:g} Hz, e.g. 50")
    return f


class _Renamed(argparse.Action):
    """A renamed flag, kept for one release: it sets the new flag's value and says so."""

    def __init__(self, option_strings: list[str], dest: str, new: str, **kw: object) -> None:
        super().__init__(option_strings, dest, **kw)
        self.new = new

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        print(f"pzh: {option_string} is now {self.new}; the old name goes in the next release",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its usage errors one line (the usage is a --help away)."""

    def error(self, message: str) -> typing.NoReturn:
        self.exit(2, f"{self.prog}: error: {message}; see {self.prog} --help\n")


def _add_rig_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default=None,
                   help=f"built-in rig name or TOML file (default {DEFAULT_RIG}, or the rig "
                        "of the result given to --params)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a rig value, e.g. --set fluid.viscosity='0.03 Pa*s'")


def cmd_rig_list(args: argparse.Namespace) -> int:
    for name in builtin_rigs():
        rig = load_rig(name)
        mark = " (default)" if name == DEFAULT_RIG else ""
        print(f"{name}{mark}: {rig.description}")
    return 0


def cmd_rig_show(args: argparse.Namespace) -> int:
    import pandas as pd

    from pzh.network import build_network, lump_table

    if args.rig_name and args.rig:
        raise RigError(f"pzh rig show {args.rig_name} --rig {args.rig}: two rigs named; give "
                       "one, as RIG or as --rig")
    args.rig = args.rig_name or args.rig
    rig = _rig(args)
    net = build_network(rig)
    print(f"rig {rig.name}: {rig.description}")
    if rig.reference:
        print(f"  reference: {rig.reference}")
    f, s, m = rig.fluid, rig.stack, rig.mechanics
    print(f"  fluid: rho {f.density:g} kg/m^3, mu {f.viscosity:g} Pa s, "
          f"B_f {f.bulk_modulus:.4g} Pa,"
          f" p_i {f.fill_pressure:.4g} Pa, air {f.air_fraction*100:g} % ({f.air_law} law)")
    print(f"  stack: k_a {s.stiffness*1e-6:g} N/um, x_o {s.x_o*1e6:.4g} um/V, "
          f"C_pzt {s.capacitance*1e6:g} uF, {s.control} control")
    print(f"  masses: m_r {m.rod_mass:g} kg, m_p {m.pump_piston_mass:g} kg, "
          f"m_c {m.output_piston_mass:g} kg; k_r {m.rod_stiffness:.3g} N/m")
    print(f"  cylinder: {rig.cylinder.kind}, {rig.cylinder.volumes} chamber volumes; "
          f"A_p {net.piston_area('pump')*1e6:.2f} mm^2, "
          + ", ".join(f"{k} {net.piston_area(k)*1e6:.2f} mm^2" for k in ("cylinder.A", "cylinder.B")
                      if k in net.pistons))
    print(f"  network: {len(net.lumps)} lumps, {len(net.nodes)} nodes, "
          f"{len(net.branches)} branches ({len(net.valve_branches)} valves)\n")
    df = lump_table(rig, net)
    with pd.option_context("display.max_rows", None, "display.width", 200,
                           "display.max_columns", None):
        print(df.drop(columns=["R_Pa_s_m3", "I_kg_m4", "C_m3_Pa"]).to_string(
            index=False, float_format=lambda v: f"{v:.4g}"))
        print("\n  R [Pa s/m^3], I [kg/m^4], C [m^3/Pa] per lump:")
        print(df[["lump", "R_Pa_s_m3", "I_kg_m4", "C_m3_Pa"]].to_string(
            index=False, float_format=lambda v: f"{v:.4e}"))
    print("\n  total volume per path:")
    for p in rig.paths:
        print(f"    {p.name:10s} {net.path_volume(p.name)*1e9:10.1f} mm^3")
    return 0


MAX_RANGE = 10_000
"""The most points a FROM:TO:COUNT range flag takes (each is a simulation or a response)."""
def _set_item(overrides: Sequence[str], key: str) -> str | None:
    """The ``--set KEY=VALUE`` item of ``key`` among ``overrides``, or None."""
    return next((item for item in overrides if item.split("=", 1)[0].strip() == key), None)


def _drive_from_args(args: argparse.Namespace, stack):
    """The triangular drive of ``--amplitude``: a charge p-p for a charge- or
    current-controlled stack (fig. 2.5), a voltage p-p for a voltage-controlled one."""
    from pzh.drives import check_request, triangular_charge

    set_control = _set_item(args.overrides, "stack.control")
    control = (f"--set {set_control}" if set_control else
               f"the rig's stack.control = {stack.control!r}")
    voltage = stack.control == "voltage"
    if args.amplitude is None:  # the default: fig. 5.6's charge, or 80 % of the voltage range
        args.amplitude = f"{0.8 * stack.max_voltage:g}V" if voltage else "6.5mC"
    try:
        amplitude = parse_quantity(args.amplitude, "voltage" if voltage else "charge",
                                   "--amplitude")
    except UnitError as exc:
        other = "charge" if voltage else "voltage"
        try:
            parse_quantity(args.amplitude, other, "--amplitude")
        except UnitError:
            raise RigError(str(exc)) from None
        raise RigError(
            f"--amplitude {args.amplitude}: a {other}, but {control} drives the stack by "
            + ("voltage; give a voltage p-p, e.g. --amplitude 120V" if voltage else
               "charge; give a charge p-p, e.g. --amplitude 6.5mC, or --set "
               "stack.control=voltage")) from None
    cycles = None if args.duration is not None else args.cycles
    if voltage:
        if not (0 < amplitude <= stack.max_voltage):
            raise RigError(f"--amplitude {args.amplitude}: the triangle runs from 0 V to its "
                           f"p-p value, which must be > 0 and at most the stack's max_voltage "
                           f"({stack.max_voltage:g} V), e.g. --amplitude 120V")
        check_request(stack, 1e-3, args.freq, cycles=cycles, duration=args.duration,
                      points_per_cycle=args.points_per_cycle)
        d = triangular_charge(args.freq, amplitude, cycles=cycles, duration=args.duration,
                              points_per_cycle=args.points_per_cycle)
        return dataclasses.replace(d, kind="voltage", label=f"triangular voltage "
                                   f"{amplitude:.4g} V p-p at {args.freq:g} Hz")
    check_request(stack, amplitude, args.freq, cycles=cycles, duration=args.duration,
                  points_per_cycle=args.points_per_cycle)
    return triangular_charge(args.freq, amplitude, cycles=cycles, duration=args.duration,
                             points_per_cycle=args.points_per_cycle)


def _add_param_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default=None, metavar="FILE",
                   help="parameters from a result.json of pzh fit, or a TOML file of "
                        "NAME = VALUE (SI units)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set one parameter, a number in SI units or a quantity with its unit, "
                        "named as in fit specs (e.g. "
                        "--param air.pipe_A=0.02, --param valves.transition_time=0.05); "
                        "applied after --params")


def _param_values(args: argparse.Namespace) -> dict[str, float]:
    """The parameters of ``--params FILE`` and ``--param NAME=VALUE`` (the latter last), by
    the names of fit specs: model parameters and valve timing. Unknown names are refused
    where the values are used (the model lists its names)."""
    from pzh.parameters import check_parameter

    if args.params is not None and not args.params.strip():
        raise RigError("--params '': give the result.json written by pzh fit or a TOML file "
                       "of NAME = VALUE")
    values = _params_file(args.params) if args.params else {}
    if args.params:
        _known_names(values, f"--params {args.params}", args)
    given: list[str] = []
    set_keys = {item.split("=", 1)[0].strip() for item in getattr(args, "overrides", [])}
    for item in args.param:
        if "=" not in item:
            raise RigError(f"--param {item!r}: write NAME=VALUE, e.g. --param air.pipe_A=0.02")
        k, v = (part.strip() for part in item.split("=", 1))
        if k in given:
            raise RigError(f"--param {k}: given twice; give each parameter once")
        if k == "valves.transition_time" and getattr(args, "transition_time", None):
            raise RigError(f"--param {k}: also given as --transition-time; give the "
                           "transition time once")
        if k in set_keys:
            raise RigError(f"--param {k}: also given to --set; give the value once, with "
                           "--param or with --set")
        try:
            number: float | str = float(v)
        except ValueError:
            number = v  # a quantity with its unit, or refused by the check
        values[k] = check_parameter(k, number, "--param")
        given.append(k)
    if given:
        _known_names(dict.fromkeys(given), "--param", args)
    return values


def _linear(linear_model, rig, valves: str, input: str, params: dict | None):
    """The linearised unit, or one line where the parameters leave it without a finite
    linearisation (a viscosity of 1e308 overflows its resistances)."""
    import numpy as np

    try:
        lm = linear_model(rig, valves, input, params=params)
        lm.pole_table(1)
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError) as exc:
        raise RigError(f"--param/--params: the unit has no finite linearisation at these "
                       f"parameters ({exc}); give values of the order the rig's are") from None
    return lm


def _covariance_result(path: str) -> None:
    """A result.json whose estimates, standard errors and correlation a band can be drawn
    from, else refused naming the file and what is wrong."""
    import json

    import numpy as np

    fix = "give the result.json pzh fit wrote (--bands draws from its covariance)"
    if Path(path).suffix.lower() == ".toml":
        raise RigError(f"--params {path}: a TOML parameter file holds values, not their "
                       f"covariance; {fix}, or leave out --bands")
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        names = doc["correlation"]["names"]
        C = np.array(doc["correlation"]["matrix"], dtype=float)
        est = [doc["parameters"][n]["estimate"] for n in names]
        se = [doc["parameters"][n]["std_error"] for n in names]
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise RigError(f"--params {path}: no covariance to draw from ({type(exc).__name__}: "
                       f"{exc!s:.60}); {fix}") from None
    bad = [n for n, e, s_ in zip(names, est, se, strict=True)
           if isinstance(e, bool) or isinstance(s_, bool)
           or not isinstance(e, int | float) or not isinstance(s_, int | float)
           or not (np.isfinite(e) and (np.isfinite(s_) or s_ == np.inf) and s_ >= 0)]
    if bad:
        raise RigError(f"--params {path}: parameters.{bad[0]}: its estimate must be a finite "
                       "number and its std_error >= 0 (Infinity where the fit could not "
                       f"determine it); {fix}")
    if C.shape != (len(names), len(names)) or not np.all(np.isfinite(C)) or \
            not np.allclose(C, C.T) or np.linalg.eigvalsh(C).min() < -1e-8 or \
            not np.allclose(np.diag(C), 1.0, atol=1e-6) or np.abs(C).max() > 1 + 1e-6:
        raise RigError(f"--params {path}: correlation.matrix is not a {len(names)}x{len(names)} "
                       "correlation matrix (symmetric, positive semi-definite, ones on its "
                       f"diagonal); {fix}")


def _known_names(values: dict, source: str, args: argparse.Namespace) -> None:
    """Every name of ``values`` a parameter of the command's rig (its air and loss groups,
    the scalar parameters, the valve timing), else refused naming ``source``."""
    from pzh.model import parameter_defaults
    from pzh.valves import TIMING_PARAMS

    with warnings.catch_warnings():  # (the rig's own warnings come where it is used)
        warnings.simplefilter("ignore")
        rig = load_rig(_rig_source(args) if hasattr(args, "rig") else DEFAULT_RIG)
    names = list(parameter_defaults(rig)) + list(TIMING_PARAMS)
    unknown = [k for k in values if k not in names]
    if unknown:
        raise RigError(f"{source}: {unknown[0]!r} is not a parameter of rig {rig.name}; use one "
                       f"of {', '.join(names)}")


def _params_file(path: str) -> dict[str, float]:
    """A ``result.json`` of pzh fit (estimates and fixed values) or a TOML file of numbers,
    each value checked as a rig value would be."""
    from pzh.parameters import check_parameters
    from pzh.predict import params_from_result

    if Path(path).is_dir():
        raise RigError(f"--params {path}: is a folder; give the result.json in it "
                       f"({Path(path) / 'result.json'}) or a TOML file of NAME = VALUE")
    if not Path(path).exists():
        raise RigError(f"--params {path}: no such file; give the result.json written by "
                       "pzh fit or a TOML file of NAME = VALUE")
    if Path(path).suffix.lower() == ".toml":
        from pzh.tomlfile import read_toml

        doc = read_toml(path, RigError, "parameter file (TOML)")
        kind = next((what for keys, what in (
            (("experiment", "columns"), "an experiment description"),
            (("fit", "experiments", "summaries"), "a fit spec"),
            (("stack", "mechanics", "paths", "base"), "a rig file"),
            (("operating", "method", "samples"), "a sweep spec")) if any(k in doc for k in keys)),
            None)
        if kind:
            raise RigError(f"--params {path}: {kind}, not a parameter file; give the result.json "
                           "pzh fit wrote or a TOML file of NAME = VALUE lines, e.g. "
                           "\"air.pipe_A\" = 0.02" + (", and the rig as --rig FILE"
                                                        if kind == "a rig file" else ""))
        nested = [k for k, v in doc.items() if isinstance(v, dict)]
        if nested:
            import re

            inner = next(iter(doc[nested[0]]), "NAME")
            header = re.search(rf"^\s*\[{re.escape(nested[0])}\]", Path(path).read_text(
                encoding="utf-8", errors="replace"), re.M)
            how = (f"[{nested[0]}] is a table" if header else
                   f"{nested[0]}.{inner} is read by TOML as a table [{nested[0]}] (unquoted "
                   "dots nest)")
            raise RigError(f"--params {path}: {how}; write each parameter as one line with "
                           f"its name quoted, \"{nested[0]}.{inner}\" = 0.02, in SI units")
        if not doc:
            raise RigError(f"--params {path}: the file sets no parameter; write NAME = VALUE "
                           "lines, e.g. \"air.pipe_A\" = 0.02")
        return check_parameters(doc, f"--params {path}")
    try:
        values = params_from_result(path)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RigError(f"--params {path}: not a result.json of pzh fit ({exc!s:.80}); give "
                       "the file pzh fit wrote, or a TOML file of NAME = VALUE") from None
    return check_parameters(values, f"--params {path}")


def _rig(args: argparse.Namespace) -> Rig:
    """The rig a command runs on (:func:`_rig_source`), ``--set`` overrides applied."""
    return _with_set(_rig_source(args), getattr(args, "overrides", []))


def _with_set(source: str, items: list[str]) -> Rig:
    """The rig ``source`` with the ``--set`` items applied; a refusal that only the
    overrides cause names ``--set``."""
    overrides = parse_set(items)
    try:
        return load_rig(source, overrides)
    except RigError as exc:
        if not overrides or not _loads(source):
            raise
        raise RigError(f"--set: {exc}") from None


def _loads(source: str) -> bool:
    """Whether the rig ``source`` loads without overrides (to blame --set, or the rig)."""
    try:
        load_rig(source)
    except RigError:
        return False
    return True


def _rig_source(args: argparse.Namespace) -> str:
    """``--rig``, else the rig of the fit whose result is given to ``--params`` (result.json's
    ``rig``, a path relative to its folder, checked against its ``rig_identity``), else the
    default rig. A ``--rig`` other than the result's warns."""
    from pzh.rig import rig_identity

    if args.rig is not None and not args.rig.strip():
        raise RigError("--rig '': give a built-in rig name (pzh rig list) or a rig file")
    result = _result_rig(args.params) if getattr(args, "params", None) else None
    if args.rig is None:
        return DEFAULT_RIG if result is None else result[0]
    if result is not None and rig_identity(load_rig(args.rig)) != result[1]:
        warnings.warn(f"--rig {args.rig} is not the rig the fit in --params {args.params} used "
                      f"({result[0]}); its parameters are applied to a different rig",
                      stacklevel=2)
    return args.rig


def _result_rig(path: str) -> tuple[str, str] | None:
    """The rig of a result.json (its reference and identity), None for a TOML parameter file
    or a result that does not record one. A rig file that is missing or has changed since
    the fit is refused, with ``--rig`` as the fix."""
    import json

    from pzh.rig import rig_identity

    p = Path(path)
    if p.suffix.lower() == ".toml" or not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError):
        return None  # not a result; _params_file says so
    if not isinstance(doc, dict) or "parameters" not in doc:
        return None
    if not isinstance(doc.get("rig"), str):
        raise RigError(f"--params {path}: the result records no rig; give the rig the fit "
                       "used with --rig FILE")
    if "rig_identity" not in doc:  # written before results recorded it
        warnings.warn(f"--params {path} records no rig_identity: its rig {doc['rig']} is "
                      "taken as named, unchecked", stacklevel=2)
        ref = doc["rig"]
        if (ref.endswith(".toml") or "/" in ref) and not Path(ref).is_absolute():
            ref = str((p.resolve().parent / ref).resolve())
        return ref, rig_identity(load_rig(ref))
    try:
        ref, identity = doc["rig"], doc["rig_identity"]["sha256"]
    except (KeyError, TypeError):
        raise RigError(f"--params {path}: its rig_identity is not one pzh fit writes; give "
                       "the rig the fit used with --rig FILE") from None
    if not isinstance(ref, str) or not isinstance(identity, str) or len(identity) != 64:
        raise RigError(f"--params {path}: its rig and rig_identity are not those pzh fit "
                       "writes; give the rig the fit used with --rig FILE")
    looks_like_path = ref.endswith(".toml") or "/" in ref or "\\" in ref
    if looks_like_path and not Path(ref).is_absolute():
        ref = str((p.resolve().parent / ref).resolve())
    try:
        rig = load_rig(ref)
    except RigError:
        raise RigError(f"--params {path}: the fit's rig {ref} cannot be read; give the rig "
                       "with --rig FILE") from None
    if rig_identity(rig) != identity:
        raise RigError(f"--params {path}: the fit's rig {ref} has changed since the fit "
                       "(its rig_identity differs); give the rig the fit used with --rig FILE")
    return ref, identity


def _model_params(args: argparse.Namespace) -> tuple[dict[str, float], float | None]:
    """The model parameters and the common transition time of ``--params``/``--param``."""
    from pzh.valves import split_timing

    model, timing = split_timing(_param_values(args))
    others = sorted(set(timing) - {"valves.transition_time"})
    if others:
        given = {item.split("=", 1)[0].strip() for item in args.param}
        where = (f"--param {others[0]}" if others[0] in given else
                 f"--params {args.params}: {others[0]}")
        raise RigError(f"{where}: this command takes the common "
                       "valves.transition_time only")
    return model, timing.get("valves.transition_time")


def _check_default_out(path: Path, flag: str = "--out", folder: bool = True) -> None:
    """A default output path, checked as a given one is, before the work; the message says
    it is the default and how to give another."""
    from pzh.files import OutputError, check_writable

    try:
        check_writable(path, folder=folder, flag=flag)
    except OutputError as exc:
        text = str(exc)
        head = f"{flag} {path}"
        raise OutputError(text.replace(head, f"{head} (the default; give {flag} "
                                             f"{'FOLDER' if folder else 'FILE'} for another)", 1)
                          if text.startswith(head) else f"{head} (the default): {text}") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from pzh.metrics import displacement_per_cycle, pumping_speed, return_per_cycle
    from pzh.model import ModelOptions, build_model
    from pzh.simulate import SolverOptions, simulate
    from pzh.twostage import simulate_two_stage
    from pzh.valves import PatternError, make_schedule

    rig = _rig(args)
    drive = _drive_from_args(args, rig.stack)
    t_tr = None
    if args.transition_time is not None:
        try:
            t_tr = parse_quantity(args.transition_time, "time", "--transition-time")
        except UnitError as exc:
            raise RigError(str(exc)) from None
        if t_tr < 0:
            raise RigError("--transition-time must be >= 0 s")
    fitted, fitted_t_tr = _model_params(args)
    t_tr = t_tr if t_tr is not None else fitted_t_tr
    try:
        schedule = make_schedule(args.pattern, rig, args.freq, float(drive.t[-1]), t_tr)
    except PatternError as exc:
        raise RigError(f"--pattern {args.pattern!r} at --freq {args.freq:g} Hz: {exc}") from None
    if args.solver == "modal" and schedule.is_pumping:
        raise RigError(f"--solver modal integrates a fixed valve state only, and --pattern "
                       f"{args.pattern} switches the valves; use --solver idas or auto")
    air_law = None if args.air_law == "auto" else args.air_law
    model = build_model(rig, ModelOptions(air_law=air_law, pumping=schedule.is_pumping))
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        if args.model == "two-stage":
            if args.solver != "auto":
                raise RigError(f"--solver {args.solver} is for the DAE model; the two-stage "
                               "model has its own integration: remove --solver")
            if not schedule.is_pumping:
                raise RigError("--model two-stage needs a pumping pattern "
                               "(onset50, offset25, their -AB forms or duty:...)")
            res = simulate_two_stage(model, drive, args.pattern, args.freq, t_tr,
                                     params=fitted or None)
        else:
            res = simulate(model, drive, valves=schedule, params=fitted or None,
                           solver=SolverOptions(method=args.solver))
    x = res.xc_um
    print(res.label)
    print(f"  {drive.duration:.4g} s simulated, {x.size} samples, air law {model.air_law}, "
          f"model {args.model}" + (f", solver {res.solver}" if res.solver else ""))
    if schedule.is_pumping:
        direction = +1.0 if schedule.pattern.direction == "BA" else -1.0
        dx = displacement_per_cycle(res.t, x, args.freq)
        ret = return_per_cycle(res.t, x, args.freq, direction)
        print("  displacement per cycle [um]: " + " ".join(f"{v:.2f}" for v in dx))
        print("  return per cycle [um]:       " + " ".join(f"{v:.2f}" for v in ret))
        if dx.size:
            print(f"  speed (last cycle): {pumping_speed(res.t, x, args.freq):.3f} mm/s")
    else:
        n = args.points_per_cycle
        last = x[-(n + 1):] if x.size > n else x
        print(f"  piston x_c: last-cycle peak-to-peak {np.ptp(last):.3f} um, final {x[-1]:.3f} um")
    if args.model == "dae":
        v = res["voltage_V"]
        print(f"  stack: voltage {v.min():.1f} to {v.max():.1f} V, {np.ptp(v):.1f} V p-p "
              f"(range {rig.stack.min_voltage:g}..{rig.stack.max_voltage:g} V), max |current| "
              f"{np.abs(res['current_A']).max():.3f} A (limit {rig.stack.max_current:.2f} A)")
        lo = min(res.min_pressures().items(), key=lambda kv: kv[1])
        hi = max(((k, float(v.max())) for k, v in res.node_pressures().items()),
                 key=lambda kv: kv[1])
        print(f"  pressure: lowest {lo[1] / 1e3:.1f} kPa absolute in {lo[0]}, "
              f"highest {hi[1] / 1e6:.2f} MPa in {hi[0]}")
        modes = {m for _, _, m in res.modes}
        print(f"  valve modes visited: {', '.join(sorted(modes))}")
    for w in res.warnings:
        print(f"  warning: {w}")
    if args.out:
        print(f"  wrote {res.to_csv(args.out)}")
    if args.plot:
        res.plot(args.plot)
        print(f"  wrote {args.plot}")
    return 0


RESPONSE_RANGE = (1e-4, 1e7)
"""The frequencies [Hz] a frequency response is evaluated at (the unit's poles lie within)."""


def _range(text: str, flag: str = "--freqs", log: bool = False,
           bounds: tuple[float, float] | None = None):
    """FROM:TO:COUNT, log-spaced (frequency responses, 0 < FROM < TO, COUNT >= 2) or linearly
    spaced (drive frequencies in Hz, forces in N; 0 <= FROM <= TO, COUNT >= 1), both ends
    within ``bounds`` where given."""
    import numpy as np

    example = "1:1000:200" if log else "1:10:19"
    try:
        lo, hi, n = text.split(":")
        lo, hi, n = float(lo), float(hi), int(n)
    except ValueError:
        unit = " in Hz" if log else ""
        raise RigError(f"{flag} {text!r}: write FROM:TO:COUNT{unit}, e.g. {example}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or n > MAX_RANGE:
        raise RigError(f"{flag} {text!r}: give finite ends and COUNT <= {MAX_RANGE}")
    if log:
        if not (0 < lo < hi) or n < 2:
            raise RigError(f"{flag} {text!r}: need 0 < FROM < TO and COUNT >= 2")
    elif not (0 <= lo <= hi) or n < 1:
        ends = (f"both ends from {bounds[0]:g} to {bounds[1]:g} Hz" if bounds is not None
                else "FROM >= 0")
        raise RigError(f"{flag} {text!r}: need FROM <= TO, {ends}, and COUNT >= 1, e.g. "
                       f"{example}")
    if bounds is not None and not (bounds[0] <= lo and hi <= bounds[1]):
        raise RigError(f"{flag} {text!r}: both ends must lie from {bounds[0]:g} to "
                       f"{bounds[1]:g} Hz, e.g. {example}")
    return np.logspace(np.log10(lo), np.log10(hi), n) if log else np.linspace(lo, hi, n)


def cmd_bode(args: argparse.Namespace) -> int:
    import numpy as np
    import pandas as pd

    from pzh.files import write_csv
    from pzh.linear import bode_summary, linear_model

    rig = _rig(args)
    freqs = _range(args.freqs, log=True, bounds=RESPONSE_RANGE)
    lm = _linear(linear_model, rig, args.valves, args.input, _model_params(args)[0] or None)
    H = lm.freqresp(freqs)
    unit = f"um_per_{lm.input_unit}"
    summ = bode_summary(freqs, H)
    print(f"{lm.label}: x_c / {args.input} [um/{lm.input_unit}], {lm.n} states")
    print(f"  DC gain {summ.dc_gain:.4g} um/{lm.input_unit}; peak {summ.resonance_gain:.4g} at "
          f"{summ.resonance_hz:.4g} Hz; -3 dB bandwidth {summ.bandwidth_hz:.4g} Hz; "
          f"roll-off {summ.rolloff_db_per_decade:.3g} dB/decade over the decade above it")
    for f in (10.0, 50.0, 90.0):
        if freqs[0] <= f <= freqs[-1]:
            h = lm.freqresp(np.array([f]))[0]
            print(f"  at {f:g} Hz: {abs(h):.4g} um/{lm.input_unit}, "
                  f"phase {np.degrees(np.angle(h)):.2f} deg")
    df = pd.DataFrame({"freq_hz": freqs, f"mag_{unit}": np.abs(H),
                       "phase_deg": np.degrees(np.unwrap(np.angle(H)))})
    if args.out:
        print(f"  wrote {write_csv(df, args.out)}")
    if args.plot:
        from pzh.plots import bode_plot

        bode_plot({lm.label: (freqs, H)}, args.plot, f"um/{lm.input_unit}")
        print(f"  wrote {args.plot}")
    return 0


def cmd_poles(args: argparse.Namespace) -> int:
    from pzh.linear import linear_model

    rig = _rig(args)
    lm = _linear(linear_model, rig, args.valves, "charge", _model_params(args)[0] or None)
    print(f"{lm.label}: slowest {args.count} poles of {lm.n} states")
    print(f"  {'f_n [Hz]':>12s} {'zeta':>8s} {'real [1/s]':>12s} {'imag [rad/s]':>13s}")
    for r in lm.pole_table(args.count):
        print(f"  {r['fn_hz']:12.2f} {r['zeta']:8.4f} {r['real']:12.4g} {r['imag']:13.4g}")
    return 0


def cmd_convergence(args: argparse.Namespace) -> int:
    import pandas as pd

    from pzh.files import write_csv
    from pzh.linear import TABLE_3_3, chain_convergence, first_converged, rig_convergence

    rig_flags = [flag for flag, given in (("--max-factor", args.max_factor is not None),
                                          ("--valves", args.valves is not None),
                                          ("--band", args.band is not None),
                                          ("--rig", args.rig is not None),
                                          ("--set", bool(args.overrides))) if given]
    if args.chain and rig_flags:
        raise RigError(f"{rig_flags[0]} is used only for a rig, not with --chain; remove "
                       f"{rig_flags[0]} or --chain")
    if not args.chain and args.max_lumps is not None:
        raise RigError("--max-lumps is used only with --chain; remove it, or give "
                       "--chain thesis-table-3.3")
    if args.chain:
        if args.chain != "thesis-table-3.3":
            raise RigError(f"--chain {args.chain!r}: the only chain is thesis-table-3.3")
        rows = chain_convergence(args.max_lumps or 20)
        c = TABLE_3_3
        print(f"generic chain of sec. 3.6.3 (table 3.3: k_o {c['k_o']:g} N/m, b_o "
              f"{c['b_o']:g} kg/s, m_o {c['m_o']:g} kg, k_in {c['k_in']:g} N/m)")
        print(f"  {'lumps':>5s} {'slowest pole [Hz]':>18s} {'change [%]':>11s}")
        for r in rows:
            print(f"  {r['lumps']:5d} {r['slowest_pole_hz']:18.3f} {r['change_pct']:11.3f}")
        n1 = first_converged(rows)
        print(f"  first lump count with a change under 1 %: {n1}")
    else:
        rig = _rig(args)
        args.max_factor = args.max_factor or 6
        args.valves = args.valves or "B-open"
        args.band = args.band or 200.0
        rows = rig_convergence(rig, factors=tuple(range(1, args.max_factor + 1)),
                               valves=args.valves, band_hz=args.band)
        print(f"{rig.name}, valves {args.valves}: every segment's lumps multiplied")
        print(f"  {'x lumps':>7s} {'states':>6s} {'slowest poles [Hz]':>40s} "
              f"{'max |H| change to next [%]':>28s}")
        for r in rows:
            poles = " ".join(f"{v:8.1f}" for v in r["slowest_poles_hz"])
            print(f"  {r['factor']:7d} {r['states']:6d} {poles:>40s} "
                  f"{r['response_change_pct']:28.3f}")
        rec = next((r["factor"] for r in rows if r["response_change_pct"] < 1.0), None)
        print(f"  recommendation for a {args.band:g} Hz bandwidth: lump factor {rec} "
              "(response within 1 % of the next refinement)" if rec else
              "  no refinement converged to 1 %: raise --max-factor")
        rows = [{k: (" ".join(f"{x:.3f}" for x in v) if isinstance(v, list) else v)
                 for k, v in r.items()} for r in rows]
    if args.out:
        print(f"  wrote {write_csv(pd.DataFrame(rows), args.out)}")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    import shlex

    import numpy as np

    from pzh.drives import check_request
    from pzh.synth import SynthSettings, daq_points_per_cycle, synthesize
    from pzh.valves import PatternError, parse_pattern

    def q(v, dim, key):
        try:
            return parse_quantity(v, dim, key)
        except UnitError as exc:
            raise RigError(str(exc)) from None

    if not args.name or Path(args.name).name != args.name or args.name in (".", ".."):
        raise RigError(f"--name {args.name!r}: give a file name without folders (the files go "
                       "into --out)")
    params = _param_values(args)
    tau = q(args.amplifier_lag, "time", "--amplifier-lag")
    mains_f = q(args.mains, "frequency", "--mains")
    mains_a = q(args.mains_amplitude, "current", "--mains-amplitude")
    for flag, v, lo in (("--amplifier-lag", tau, 0.0), ("--mains-amplitude", mains_a, 0.0)):
        if not (np.isfinite(v) and v >= lo):
            raise RigError(f"{flag} must be finite and >= 0")
    if not (np.isfinite(mains_f) and 40.0 <= mains_f <= 70.0):
        raise RigError("--mains is the mains frequency: 50 Hz or 60 Hz")
    if tau > 0.1 / args.freq:
        raise RigError(f"--amplifier-lag {args.amplifier_lag} is beyond a tenth of the "
                       f"{args.freq:g} Hz period: give at most {100 / args.freq:.3g} ms")
    if args.mains != "50 Hz" and mains_a == 0:
        raise RigError("--mains sets the pickup's frequency; give --mains-amplitude too")
    rate = q(args.rate, "frequency", "--rate")
    noise = q(args.current_noise, "current", "--current-noise")
    offset = q(args.current_offset, "current", "--current-offset")
    half = q(args.vibrometer_range, "length", "--vibrometer-range")
    amplitude = q(args.amplitude, "charge", "--amplitude")
    for flag, v, ok, fix in (
            ("--rate", rate, rate >= 8 * args.freq, f"at least 8 samples a period, "
                                                    f"{8 * args.freq:g} Hz"),
            ("--current-noise", noise, 0 <= noise <= 10.0, "a current from 0 to 10 A"),
            ("--current-offset", offset, abs(offset) <= 10.0, "a current within +-10 A"),
            ("--mains-amplitude", mains_a, mains_a <= 10.0, "a current from 0 to 10 A"),
            ("--displacement-noise", args.displacement_noise, args.displacement_noise >= 0,
             "um >= 0"),
            ("--vibrometer-range", half, 0 < half <= 0.1, "a half range above 0 and at "
                                                          "most 100 mm"),
            ("--amplitude", amplitude, amplitude > 0, "a charge > 0")):
        if not (np.isfinite(v) and ok):
            raise RigError(f"{flag} {v:g}: give {fix}")
    from pzh.drives import MAX_CYCLES, MAX_POINTS

    if args.cycles + args.settle_cycles > MAX_CYCLES:
        raise RigError(f"--cycles {args.cycles} with --settle-cycles {args.settle_cycles}: "
                       f"{args.cycles + args.settle_cycles} cycles simulated, more than "
                       f"{MAX_CYCLES:.0f}; give fewer of either")
    samples = (args.cycles + args.settle_cycles) * daq_points_per_cycle(rate, args.freq)
    if samples > MAX_POINTS:
        raise RigError(f"--rate {args.rate}: {args.cycles + args.settle_cycles} cycles at "
                       f"{args.freq:g} Hz would hold {samples:.3g} samples, more than "
                       f"{MAX_POINTS:.0e}; give a lower --rate or fewer --cycles")
    try:
        parse_pattern(args.pattern)
    except PatternError as exc:
        raise RigError(f"--pattern {args.pattern}: {exc}") from None
    settings = SynthSettings(
        rate=rate,
        current_noise=noise,
        current_offset=offset,
        displacement_noise=args.displacement_noise,
        vibrometer_half_range=half,
        seed=args.seed, amplifier_time_constant=tau, mains_frequency=mains_f,
        mains_amplitude=mains_a, settle_cycles=args.settle_cycles,
    )
    t_tr = q(args.transition_time, "time", "--transition-time") if args.transition_time else None
    try:  # a transition time matters only where the valves switch
        switching = parse_pattern(args.pattern).is_pumping
    except PatternError:
        switching = False  # (refused by synthesize, naming --pattern)
    check_request(_rig(args).stack, amplitude, args.freq,
                  cycles=args.cycles + args.settle_cycles,
                  points_per_cycle=daq_points_per_cycle(rate, args.freq),
                  transition_time=t_tr if switching else None)
    paths = synthesize(args.out, args.name, rig=_rig_source(args), pattern=args.pattern,
                       freq=args.freq, cycles=args.cycles, amplitude=amplitude,
                       transition_time=t_tr, rig_overrides=parse_set(args.overrides),
                       params=params, settings=settings,
                       command="pzh " + " ".join(shlex.quote(a) for a in args.argv),
                       file_format=args.format)
    for k, p in paths.items():
        print(f"wrote {k}: {p}")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    import numpy as np

    from pzh.io import load_experiment
    from pzh.metrics import (
        displacement_per_cycle,
        harmonics,
        pumping_speed,
        return_per_cycle,
    )

    if not args.simulate:
        used = [flag for flag, given in (("--param", args.param),
                                         ("--params", args.params is not None),
                                         ("--set", args.overrides),
                                         ("--drive", args.drive != "auto")) if given]
        if used:
            raise RigError(f"{used[0]} is used only with --simulate; add --simulate, or "
                           f"remove {used[0]}")
    e = load_experiment(args.experiment)
    print(f"experiment {e.name}: {e.kind}, rig {e.rig}, pattern {e.pattern}, "
          f"f = {e.freq} Hz")
    print(f"  file {e.csv} (sha256 {e.sha256[:16]}), {e.t.size} samples at {e.rate:.6g} Hz, "
          f"{e.t[-1] - e.t[0]:.4g} s")
    if e.metadata:
        print("  header: " + ", ".join(f"{k}={v}" for k, v in e.metadata.items()))
    print("  conditioning:")
    for line in e.report:
        if not line.startswith("warning: "):
            print(f"    - {line}")
    for w in e.warnings:
        print(f"  warning: {w}")
    x = e.xc_um
    print("  metrics:")
    if e.freq:  # (a record shorter than a period is refused by load_experiment)
        h = harmonics(e.t, x, e.freq, orders=(1, 2, 3, 5))
        print("    harmonics [um]: " + ", ".join(f"{k}f {v:.3f}" for k, v in h.items()))
        n = int(round(e.rate / e.freq))
        print(f"    peak-to-peak of the last cycle: {np.ptp(x[-n:]):.3f} um")
        if e.kind == "pumping":
            d = displacement_per_cycle(e.t, x, e.freq)
            direction = 1.0 if (d.size and d[-1] >= 0) else -1.0
            r = return_per_cycle(e.t, x, e.freq, direction)
            print("    displacement per cycle [um]: " + " ".join(f"{v:.2f}" for v in d))
            print("    return per cycle [um]: " + " ".join(f"{v:.2f}" for v in r))
            if d.size:
                print(f"    speed (last cycle): {pumping_speed(e.t, x, e.freq):.4f} mm/s")
    if e.charge is not None:
        print(f"    charge: {e.charge.min() * 1e3:.3f} to {e.charge.max() * 1e3:.3f} mC")
    if "current" in e.raw and e.freq:
        from pzh.identify.spec import (
            DriveContradictionError,
            ExperimentSpec,
            SpecError,
            resolve_drive,
        )

        try:  # what a fit of this test alone takes as its drive
            es = resolve_drive(ExperimentSpec(path=e.source), e, str(e.source))
            if es.drive_estimate is not None:
                print(f"    drive as a fit takes it ({es.drive}): "
                      f"{es.drive_estimate.describe()}")
        except DriveContradictionError:
            raise
        except SpecError as exc:
            print(f"  warning: no drive estimated from the current: {exc}")
    if args.simulate:
        import pandas as pd

        from pzh.identify.experiments import predict_test

        rig = _with_set(e.rig, args.overrides)
        result = _result_rig(args.params) if args.params else None
        if result is not None:
            from pzh.rig import rig_identity

            if rig_identity(load_rig(e.rig)) != result[1]:
                warnings.warn(f"--params {args.params}: the fit used rig {result[0]}, this "
                              f"recording is on {e.rig}; its parameters are applied to the "
                              "recording's rig", stacklevel=2)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            pred = predict_test(e, rig, _param_values(args), drive=args.drive)
        for w in caught:
            print(f"  warning: {w.message}")
        row = pred.row
        print(f"  simulated on {rig.name} with the drive {pred.prepared.spec.drive!r} and the "
              f"recorded commands: rms {row.rms_um:.3g} um = "
              f"{row.rms_um / row.noise_um:.2f}x the noise ({row.noise_um:.3g} um), "
              f"offset {row.offset_um:.3g} um")
        if row.table_5_1_5_2 is not None:
            table = pd.DataFrame([dataclasses.asdict(row.table_5_1_5_2)])
            print("  tables 5.1/5.2 layout (simulated/measured - 1 in %):")
            with pd.option_context("display.width", 160):
                print("    " + table.round(2).to_string(index=False).replace("\n", "\n    "))
    plot = args.plot or str(Path("out") / f"inspect-{Path(args.experiment).stem}.png")
    if args.plot is None:
        _check_default_out(Path(plot), flag="--plot", folder=False)
    from pzh.plots import experiment_plot

    experiment_plot(e, plot)
    print(f"  wrote {plot}")
    return 0


DEFAULT_SPEC = Path(__file__).resolve().parents[1] / "identification" / "lab.toml"
"""The README's main job: the lab-like recordings of measurements/lab."""


def _default_spec() -> Path:
    here = Path("identification/lab.toml")
    if here.exists():
        return here
    if DEFAULT_SPEC.exists():
        return DEFAULT_SPEC
    raise RigError("no fit specification given and the bundled identification/lab.toml "
                   "is not found (run pzh fit from a checkout, or give SPEC.toml)")


def cmd_fit(args: argparse.Namespace) -> int:
    from pzh.identify import SpecError, fit, load_spec, write_report, write_result
    from pzh.schema import check_fit_option

    if args.scheduler is not None:  # before the spec's experiments are loaded
        _scheduler_answers(args.scheduler)
    spec_path = Path(args.spec) if args.spec else _default_spec()
    try:
        spec = load_spec(spec_path)
    except SpecError as exc:
        raise RigError(str(exc)) from None
    if args.multistart is not None:
        spec.multistart = check_fit_option("multistart", args.multistart, "--multistart")
    if args.profile is not None:
        spec.profile = check_fit_option("profile", args.profile, "--profile",
                                        free=len(spec.free))
    print(f"fit {spec.name}: {len(spec.experiments)} experiment(s) on {spec.rig}, "
          f"{len(spec.free)} free parameter(s): {', '.join(p.name for p in spec.free)}")
    drives = [(e.path.stem, e.drive_estimate) for e in spec.experiments + spec.validation
              if e.drive_estimate is not None]
    if drives:
        print("drives estimated from the shunt currents:")
    for name, est in drives:
        print(f"  {name}: {est.describe()}")
    for note in spec.notes:
        print(f"  {note}")
    out = Path(args.out or f"out/fit-{spec.name}")
    if args.out is None:  # a given --out was checked before the command ran
        _check_default_out(out)
    result = fit(spec, progress=not args.quiet, jobs=args.jobs, scheduler=args.scheduler)
    path = write_result(result, out)
    rep = write_report(path)
    print()
    print(result.summary())
    print(f"wrote {path} and {rep}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from pzh.identify import write_report

    given = Path(args.dir)
    path = given if given.is_file() else given / "result.json"  # a folder, or the file
    args.dir = str(path.parent)
    if not path.exists():
        raise RigError(f"{path}: no result.json in {args.dir}; give the folder pzh fit --out "
                       "wrote, or run pzh fit --out FOLDER")
    import json

    from pzh.predict import params_from_result

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise RigError(f"{path}: not a readable result.json ({exc!s:.60}); run pzh fit "
                       f"--out {args.dir} again") from None
    if not isinstance(doc, dict) or "parameters" not in doc:
        raise RigError(f"{path}: not a result.json of pzh fit (no parameters); run pzh fit "
                       f"--out {args.dir} again")
    try:  # the checks --params makes: a status, estimates and fixed values pzh fit writes
        params_from_result(path)
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RigError(f"{path}: not a result.json of pzh fit ({exc!s:.80}); run pzh fit "
                       f"--out {args.dir} again") from None
    for target in (path.parent / "report.md", *path.parent.glob("trace_*.png")):
        if target.is_dir():  # refused before any figure is written
            raise RigError(f"{target}: is a folder where pzh report writes a file; move the "
                           "folder away")
    try:
        written = write_report(path)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise RigError(f"{path}: incomplete result.json ({type(exc).__name__}: {exc!s:.60}); "
                       f"run pzh fit --out {args.dir} again") from None
    print(f"wrote {written}")
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from pzh.files import write_csv
    from pzh.predict import (
        performance_bands,
        performance_curve,
        plot_performance,
    )

    rig = _rig(args)
    from pzh.drives import FREQ_RANGE

    freqs = _range(args.freqs, bounds=FREQ_RANGE)
    patterns = args.pattern or ["offset25", "onset50"]
    for name in patterns:
        _pumping_pattern(name)
    cols = ["pattern", "freq_hz", "speed_mm_s", "dx_per_cycle_um", "return_um", "overlap",
            "overlap_free_limit_hz", "max_voltage_V", "max_current_A", "limits_exceeded"]
    if args.bands:
        if not args.params:
            raise RigError("--bands N needs --params result.json (the fit's covariance)")
        _covariance_result(args.params)
        df = performance_bands(rig, args.params, patterns, freqs, samples=args.bands,
                               cycles=args.cycles)
        cols[3:3] = ["speed_mm_s_lo", "speed_mm_s_hi"]
    else:
        params = _param_values(args) or None
        _valves_follow(rig, params, freqs, overrides=args.overrides)
        df = performance_curve(rig, patterns, freqs, params, cycles=args.cycles)
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    flagged = df[df.limits_exceeded.astype(str) != ""]
    if len(flagged):
        print(f"note: {len(flagged)} point(s) pass the amplifier's limits "
              f"({rig.stack.max_voltage:.0f} V, {rig.stack.max_current:.2f} A): "
              "see limits_exceeded")
    if args.out:
        df = df[cols + [c for c in df.columns if c not in cols]]
        print(f"wrote {write_csv(df, args.out)}")
    if args.plot:
        print(f"wrote {plot_performance(df, args.plot)}")
    return 0


def cmd_timing(args: argparse.Namespace) -> int:
    from pzh.predict import optimise_timing

    rig = _rig(args)
    try:
        t_tr = parse_quantity(args.transition_time, "time", "--transition-time") \
            if args.transition_time else None
    except UnitError as exc:
        raise RigError(str(exc)) from None
    if t_tr is not None and not (math.isfinite(t_tr) and 0 <= t_tr < 0.5 / args.freq):
        raise RigError(f"--transition-time {args.transition_time}: give a time >= 0 and "
                       f"shorter than half the period, {500 / args.freq:.4g} ms at "
                       f"{args.freq:g} Hz")
    params = _param_values(args) or None
    _valves_follow(rig, params, [args.freq], t_tr, overrides=args.overrides)
    if t_tr is None and params and "valves.transition_time" in params:
        t_tr = params["valves.transition_time"]  # a fitted value applies here too
    opt = optimise_timing(rig, args.freq, t_tr, params, direction=args.direction)
    print(f"best symmetric timing at {opt.freq_hz:g} Hz, transition time "
          f"{opt.transition_time_s * 1e3:.1f} ms ({opt.evaluations} simulations):")
    print(f"  phase {opt.phase:.3f} T, duty {opt.duty:.3f} T -> {opt.speed_mm_s:.4g} mm/s")
    print(f"  pattern: {opt.pattern}")
    return 0


def _valves_follow(rig: Rig, params: dict | None, freqs, t_tr: float | None = None,
                   overrides: Sequence[str] = ()) -> None:
    """A transition time (``t_tr``, else ``--param``/``--params``', else the rig's, which a
    ``--set`` in ``overrides`` may have given) shorter than half the period at one frequency
    at least: at none, no pumping pattern can run and every result would be empty."""
    source = "--transition-time" if t_tr is not None else None
    if t_tr is None and params and "valves.transition_time" in params:
        t_tr, source = params["valves.transition_time"], "--param/--params valves.transition_time"
    if t_tr is None:
        t_tr = rig.valves.transition_time
        said = _set_item(overrides, "valves.transition_time")
        source = (f"--set {said}, so valves.transition_time" if said else
                  f"rig {rig.name}'s valves.transition_time")
    lowest = float(min(freqs))
    if t_tr >= 0.5 / lowest:
        raise RigError(f"{source} = {t_tr * 1e3:.4g} ms: not shorter than half the period at "
                       f"any frequency asked for ({500 / lowest:.4g} ms at {lowest:g} Hz), so "
                       "the valves cannot follow a pumping pattern; give a shorter transition "
                       "time or a lower frequency")


def _pumping_pattern(name: str) -> None:
    """A ``--pattern`` that pumps (speed and force need the valves to rectify)."""
    from pzh.valves import PatternError, parse_pattern

    try:
        pattern = parse_pattern(name)
    except PatternError as exc:
        raise RigError(f"--pattern {name!r}: {exc}") from None
    if not pattern.is_pumping:
        raise RigError(f"--pattern {name!r} holds the valves fixed and pumps nothing; give a "
                       "pumping pattern: onset50, offset25, their -AB forms or duty:...")


def cmd_force(args: argparse.Namespace) -> int:
    from pzh.files import write_csv
    from pzh.predict import blocked_force, force_curve

    _pumping_pattern(args.pattern)
    rig = _rig(args)
    params = _param_values(args) or None
    _valves_follow(rig, params, [args.freq], overrides=args.overrides)
    forces = _range(args.forces, "--forces")
    stack_force = rig.stack.stiffness * rig.stack.free_stroke  # the stack's blocked force
    if forces.max() > 100 * stack_force:
        raise RigError(f"--forces {args.forces}: beyond 100 times the stack's blocked force "
                       f"({stack_force:.4g} N); give loads of that order, e.g. 0:400:5")
    lim = blocked_force(rig, args.pattern, args.freq, params, cycles=args.cycles)
    print(f"largest load at {args.freq:g} Hz, {args.pattern}: {lim.force:.1f} N "
          f"(limited by {lim.limited_by}; {lim.dx_free_um:.3g} um per cycle unloaded)")
    df = force_curve(rig, args.pattern, args.freq, forces, params, cycles=args.cycles)
    cols = ["load_force_N", "speed_mm_s", "dx_per_cycle_um", "load_power_mW",
            "hydraulic_work_mJ", "electrical_energy_mJ", "efficiency"]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if args.out:
        print(f"wrote {write_csv(df, args.out)}")
    return 0


def _scheduler_answers(address: str) -> None:
    """A ``--scheduler`` address a TCP connection reaches (tcp:// and tls:// addresses are
    probed before any case is sent; others are left to dask)."""
    import socket
    from urllib.parse import urlsplit

    fix = "start one (dask scheduler) and give its address, e.g. tcp://127.0.0.1:8786"
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if not host or port is None:
        raise RigError(f"--scheduler {address!r}: write HOST:PORT or tcp://HOST:PORT; {fix}")
    try:
        socket.create_connection((host, port), timeout=5).close()
    except OSError as exc:
        raise RigError(f"--scheduler {address}: no dask scheduler answers there "
                       f"({exc.strerror or exc}); {fix}, or leave out --scheduler") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from pzh.sweep import load_sweep, run_sweep

    spec = load_sweep(args.spec)
    if args.scheduler is not None:
        _scheduler_answers(args.scheduler)
    out = Path(args.out or Path("out") / f"sweep-{Path(args.spec).stem}")
    if args.out is None:
        _check_default_out(out)
    backend = "dask" if args.scheduler else args.backend
    run = run_sweep(spec, out, backend=backend, jobs=args.jobs, scheduler=args.scheduler,
                    progress=not args.quiet)
    ok = (run.table.status == "ok").sum()
    print(f"{len(run.table)} cases ({run.ran} run now, {run.resumed} from before) in "
          f"{run.wall_s:.1f} s on {backend}; {ok} ok")
    print(f"wrote {out / 'results.csv'} and results.parquet")
    if run.indices is not None and len(run.indices):
        key = "ST" if spec.method == "sobol" else "mu_star"
        print(f"{key} of {spec.outputs[0]} (rows: parameter; all outputs in indices.csv):")
        first = run.indices[run.indices.output == spec.outputs[0]]
        piv = first.pivot_table(index="parameter", columns=["pattern", "freq_hz"],
                                values=key, aggfunc="first")
        print(piv.to_string(float_format=lambda v: f"{v:.3f}"))
        print(f"wrote {out / 'indices.csv'}")
    return 0


_FOLDER_OUTPUT = (cmd_fit, cmd_sweep, cmd_synth)
"""Commands whose ``--out`` is a folder."""


def build_parser() -> argparse.ArgumentParser:
    from pzh import __version__

    parser = _Parser(prog="pzh", description=__doc__)
    parser.add_argument("--version", action="version", version=f"pzh {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    rig = sub.add_parser("rig", help="list or show rigs")
    rsub = rig.add_subparsers(dest="rig_command", required=True)
    rl = rsub.add_parser("list", help="list the built-in rigs")
    rl.set_defaults(func=cmd_rig_list)
    rs = rsub.add_parser("show", help="print a rig's lumps (R, I, C and mechanical analogue)")
    rs.add_argument("rig_name", nargs="?", default=None, metavar="RIG")
    _add_rig_args(rs)
    rs.set_defaults(func=cmd_rig_show)

    sim = sub.add_parser(
        "simulate", help="simulate the unit (default: offset25 BA pumping at 3 Hz, 3 cycles)")
    _add_rig_args(sim)
    sim.add_argument("--pattern", default="offset25",
                     help="one-sided-B|one-sided-A|both|none (fixed valves), "
                          "onset50|onset50-AB|offset25|offset25-AB (pumping; plain = BA) or "
                          "duty:B=0.2-0.45,A=0.7-0.95 (default offset25)")
    sim.add_argument("--freq", type=_frequency, default=3.0, help="drive frequency [Hz] (3)")
    g = sim.add_mutually_exclusive_group()
    g.add_argument("--cycles", type=_number(0, 1e4, "", "3"), default=3,
                   help="number of drive cycles (3)")
    g.add_argument("--duration", type=_number(0, 1e6, " s", "2"), default=None,
                   help="duration [s]")
    sim.add_argument("--amplitude", default=None,
                     help="peak-to-peak charge of the triangular drive (6.5mC, fig. 5.6); for "
                          "a voltage-controlled stack a voltage (80 %% of max_voltage)")
    sim.add_argument("--transition-time", default=None,
                     help="valve transition time, e.g. 0.05s (default: the rig's)")
    sim.add_argument("--model", default="dae", choices=["dae", "two-stage"],
                     help="dae: the whole-unit model; two-stage: the thesis's ch. 4 baseline")
    sim.add_argument("--method", dest="model", choices=["dae", "two-stage"], action=_Renamed,
                     new="--model", help=argparse.SUPPRESS)
    sim.add_argument("--air-law", default="auto", choices=["auto", "linear", "polytropic"],
                     help="auto: polytropic for pumping, linear (the thesis) otherwise")
    sim.add_argument("--solver", default="auto", choices=["auto", "idas", "modal"],
                     help="auto: modal integration at a fixed valve state (IDAS if it does "
                          "not converge), IDAS for pumping; see docs/numerics.md")
    _add_param_args(sim)
    sim.add_argument("--points-per-cycle", type=_whole(4, 100_000, 200), default=200,
                     help="grid points per drive cycle, even (200)")
    sim.add_argument("--out", default="out/simulate.csv",
                     help="CSV file (time_s, xc_um, ...); default out/simulate.csv")
    sim.add_argument("--plot", default="out/simulate.png", help="PNG file (out/simulate.png)")
    sim.set_defaults(func=cmd_simulate)

    bode = sub.add_parser("bode", help="frequency response x_c / input at rest")
    _add_rig_args(bode)
    bode.add_argument("--valves", default="B-open", choices=["B-open", "A-open", "both", "none"])
    bode.add_argument("--input", default="charge", choices=["charge", "current", "voltage"])
    bode.add_argument("--freqs", default="1:1000:200", help="FROM:TO:COUNT [Hz], log-spaced")
    bode.add_argument("--out", default=None, help="CSV: freq_hz, mag_um_per_mC, phase_deg")
    bode.add_argument("--plot", default=None, help="PNG file")
    _add_param_args(bode)
    bode.set_defaults(func=cmd_bode)

    poles = sub.add_parser("poles", help="slowest poles of the unit at rest")
    _add_rig_args(poles)
    poles.add_argument("--valves", default="B-open", choices=["B-open", "A-open", "both", "none"])
    poles.add_argument("--count", type=_whole(1, 100_000, 10), default=10,
                       help="poles listed (>= 1)")
    _add_param_args(poles)
    poles.set_defaults(func=cmd_poles)

    conv = sub.add_parser("convergence", help="lump convergence (thesis chain or a rig)")
    _add_rig_args(conv)
    conv.add_argument("--chain", default=None, help="thesis-table-3.3: the chain of sec. 3.6.3")
    conv.add_argument("--max-lumps", type=_whole(1, 200, 20), default=None,
                      help="chain: up to this many lumps (20)")
    conv.add_argument("--max-factor", type=_whole(1, 20, 6), default=None,
                      help="rig: lump factors 1..N (6)")
    conv.add_argument("--valves", default=None, choices=["B-open", "A-open", "both", "none"],
                      help="rig: the valve state (B-open)")
    conv.add_argument("--band", type=_number(0, 1e6, " Hz", "200"), default=None,
                      help="rig: bandwidth of interest [Hz] for the recommendation (200)")
    conv.add_argument("--out", default=None, help="CSV (lumps, slowest_pole_hz, change_pct)")
    conv.set_defaults(func=cmd_convergence)

    syn = sub.add_parser("synth", help="write a synthetic lab file (CSV + description + truth)")
    syn.add_argument("--rig", default=None,
                     help=f"built-in rig name or TOML file (default {DEFAULT_RIG}, or the rig "
                          "of the result given to --params)")
    syn.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a rig value (see pzh simulate)")
    _add_param_args(syn)
    syn.add_argument("--pattern", default="one-sided-B")
    syn.add_argument("--freq", type=_frequency, default=50.0)
    syn.add_argument("--cycles", type=_whole(1, 10_000, 5), default=5,
                     help="recorded drive cycles, a whole number (5)")
    syn.add_argument("--settle-cycles", type=_whole(0, 10_000, 0), default=0,
                     help="cycles run before the recording starts (0: recorded from rest; "
                          "the description then states the piston's start_position)")
    syn.add_argument("--amplitude", default="6.5mC")
    syn.add_argument("--transition-time", default=None)
    syn.add_argument("--rate", default="10 kHz", help="DAQ sample rate")
    syn.add_argument("--current-noise", default="10 mA")
    syn.add_argument("--current-offset", default="15 mA")
    syn.add_argument("--displacement-noise", type=_number(0, 0.5, "", "0.01", open_lo=False),
                     default=0.01,
                     help="standard deviation as a fraction of the trace's range (0.01)")
    syn.add_argument("--vibrometer-range", default="2500 um", help="half range (wraps beyond)")
    syn.add_argument("--amplifier-lag", default="0 ms",
                     help="the amplifier's first-order time constant (0 ms: ideal)")
    syn.add_argument("--mains", default="50 Hz", help="mains frequency of the pickup")
    syn.add_argument("--mains-amplitude", default="0 mA",
                     help="mains pickup on the recorded current (0 mA: none)")
    syn.add_argument("--seed", type=_whole(0, 2**32 - 1, 0), default=0)
    syn.add_argument("--name", default="synthetic")
    syn.add_argument("--format", default="csv", choices=["csv", "tdms", "mat"],
                     help="the recording's file: CSV, LabVIEW TDMS or MATLAB MAT (csv)")
    syn.add_argument("--out", default="out/synth")
    syn.set_defaults(func=cmd_synth)

    ins = sub.add_parser("inspect", help="load an experiment, show conditioning and metrics")
    ins.add_argument("experiment", help="experiment description (TOML)")
    ins.add_argument("--plot", default=None, help="PNG (default out/inspect-NAME.png)")
    ins.add_argument("--simulate", action="store_true",
                     help="also simulate the experiment's rig on the recorded drive and "
                          "commands and print the table 5.1/5.2 comparison")
    ins.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="with --simulate: override a rig value")
    ins.add_argument("--drive", default="auto", choices=list(DRIVES),
                     help="with --simulate: the model's drive, as in fit specs (auto: a "
                          "current by its square-wave estimate, a charge as recorded)")
    _add_param_args(ins)
    ins.set_defaults(func=cmd_inspect)

    ft = sub.add_parser("fit", help="identify parameters from experiments (default: the "
                                    "bundled lab set, identification/lab.toml)")
    ft.add_argument("spec", nargs="?", default=None, help="fit specification (TOML)")
    ft.add_argument("--out", default=None, help="result folder (out/fit-NAME)")
    ft.add_argument("--multistart", type=_whole(0, MAX_MULTISTART, 8), default=None,
                    help="extra starts from a seeded Latin hypercube")
    ft.add_argument("--profile", type=_whole(0, 100, 3), default=None, metavar="K",
                    help="profile likelihood for the K worst-determined parameters")
    ft.add_argument("--jobs", type=_whole(0, MAX_JOBS, 2), default=0,
                    help="worker processes simulating experiments in parallel (default 0: "
                         "all cores; 1: serial, in this process)")
    ft.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="address of a running dask scheduler: the experiments of each "
                         "evaluation run on its workers (which must see the recordings at "
                         "the same paths); --jobs is then unused")
    ft.add_argument("--quiet", action="store_true", help="no progress lines")
    ft.set_defaults(func=cmd_fit)

    pr = sub.add_parser("predict", help="speed and displacement per cycle vs frequency")
    _add_rig_args(pr)
    _add_param_args(pr)
    pr.add_argument("--pattern", action="append", default=None,
                    help="timing pattern (repeat; default offset25 and onset50, BA)")
    pr.add_argument("--freqs", default="1:9:9", help="FROM:TO:COUNT [Hz], linear")
    pr.add_argument("--cycles", type=_whole(1, 10_000, 4), default=4)
    pr.add_argument("--out", default=None, help="CSV: pattern, freq_hz, speed_mm_s, ...")
    pr.add_argument("--plot", default=None, help="PNG file")
    pr.set_defaults(func=cmd_predict)

    pr.add_argument("--bands", type=_whole(2, 10_000, 200), default=None, metavar="N",
                    help="2.5-97.5 %% bands from N samples of the fit's covariance "
                         "(needs --params)")
    tm = sub.add_parser("timing", help="valve phase and duty that maximise speed")
    _add_rig_args(tm)
    tm.add_argument("--freq", type=_frequency, default=5.0, help="drive frequency [Hz]")
    tm.add_argument("--transition-time", default=None, help="e.g. 50ms (default: the rig's)")
    tm.add_argument("--direction", choices=["BA", "AB"], default="BA")
    _add_param_args(tm)
    tm.set_defaults(func=cmd_timing)
    fo = sub.add_parser("force", help="speed against an opposing load and the blocked force")
    _add_rig_args(fo)
    fo.add_argument("--pattern", default="offset25-BA")
    fo.add_argument("--freq", type=_frequency, default=5.0, help="drive frequency [Hz]")
    fo.add_argument("--forces", default="0:400:5", help="FROM:TO:COUNT [N]")
    fo.add_argument("--cycles", type=_whole(1, 10_000, 4), default=4)
    _add_param_args(fo)
    fo.add_argument("--out", default=None, help="CSV file")
    fo.set_defaults(func=cmd_force)
    sw = sub.add_parser("sweep", help="parameter grid or Sobol/Morris sensitivity study")
    sw.add_argument("spec", help="sweep specification (TOML; see pzh.sweep)")
    sw.add_argument("--out", default=None, help="result folder (default out/sweep-NAME); "
                                                "rerun to resume an interrupted sweep")
    sw.add_argument("--backend", choices=["local", "dask", "serial"], default="local",
                    help="local processes (default), a dask LocalCluster, or in-process")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="address of a running dask scheduler (implies --backend dask)")
    sw.add_argument("--jobs", type=_whole(0, MAX_JOBS, 2), default=0,
                    help="worker processes (default 0: all cores; 1: serial)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser("report", help="re-render the report of a fit folder")
    rp.add_argument("dir", help="the folder pzh fit --out wrote, or its result.json (the report is "
                    "written beside it)")
    rp.set_defaults(func=cmd_report)
    return parser


def _interrupted_note(args: argparse.Namespace) -> str:
    """What an interruption left behind: every output is written whole or not at all, and a
    fit keeps its best point in its folder as it goes."""
    if args.func is cmd_fit:
        return "the fit's folder holds what it had written (its best point so far, if any)"
    if args.func is cmd_sweep:
        return "the finished runs are kept; run the same command again to resume"
    return "nothing written"


def _negative_values(argv: list[str]) -> list[str]:
    """``--flag -6.5mC`` as ``--flag=-6.5mC``: argparse takes a value that starts with a
    minus and is not a plain number for another flag, and says the flag has no value."""
    out: list[str] = []
    for tok in argv:
        if (out and out[-1].startswith("--") and "=" not in out[-1]
                and len(tok) > 1 and tok[0] == "-" and (tok[1].isdigit() or tok[1] == ".")):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _unrecognized(parser: argparse.ArgumentParser, args: argparse.Namespace,
                  extra: list[str]) -> typing.NoReturn:
    """Arguments the command does not take, refused by the command's own parser (its help
    is the one to read), with the nearest of its flags."""
    import difflib

    def command_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                chosen = getattr(args, action.dest, None)
                if chosen in action.choices:
                    return command_parser(action.choices[chosen])
        return p

    p = command_parser(parser)
    flags = [o for a in p._actions for o in a.option_strings if o.startswith("--")]
    near = [difflib.get_close_matches(e.split("=")[0], flags, n=1, cutoff=0.7) for e in extra
            if e.startswith("-")]
    hint = next((f" (did you mean {m[0]}?)" for m in near if m), "")
    p.error(f"unrecognized arguments: {' '.join(extra)}{hint}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args, extra = parser.parse_known_args(_negative_values(argv))
    if extra:
        _unrecognized(parser, args, extra)
    args.argv = argv
    shown, warnings.formatwarning = warnings.formatwarning, _warning_line
    from pzh.errors import InputError
    from pzh.files import check_writable
    from pzh.simulate import SimulationError

    try:
        out, plot = getattr(args, "out", None), getattr(args, "plot", None)
        if out and plot and Path(out).absolute() == Path(plot).absolute():
            raise InputError(f"--out and --plot name the same file, {out}; give each its own")
        for flag in ("out", "plot"):
            target = getattr(args, flag, None)
            if target is not None:
                folder = flag == "out" and args.func in _FOLDER_OUTPUT
                check_writable(target, folder=folder, flag=f"--{flag}",
                               suffix=".csv" if flag == "out" and not folder else None)
        return int(args.func(args) or 0)
    except BrokenPipeError:  # output piped into head & co.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (InputError, SimulationError) as exc:  # any other exception is pzh's fault
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        print(f"pzh: error: {'; '.join(lines)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pzh: interrupted; {_interrupted_note(args)}", file=sys.stderr)
        return 130
    except OSError as exc:  # a file that cannot be read or written
        name = f"{exc.filename}: " if exc.filename else ""
        fix = ("a file stands where pzh makes a folder; move it away or give another --out"
               if isinstance(exc, (FileExistsError, NotADirectoryError)) else
               "check the path, its permissions and the free space")
        print(f"pzh: error: {name}{exc.strerror or exc}; {fix}", file=sys.stderr)
        return 2
    except MemoryError:
        print("pzh: error: out of memory; shorten the record, lower conditioning.resample or "
              "the points per cycle", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = shown


if __name__ == "__main__":
    sys.exit(main())
