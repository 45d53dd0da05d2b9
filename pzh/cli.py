"""The ``pzh`` command: rig inspection and simulation (more subcommands as the issues land)."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from pzh.rig import DEFAULT_RIG, RigError, builtin_rigs, load_rig, parse_set
from pzh.units import UnitError, parse_quantity


def _add_rig_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default=DEFAULT_RIG,
                   help=f"built-in rig name or TOML file (default {DEFAULT_RIG})")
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

    rig = load_rig(args.rig_name or args.rig, parse_set(args.overrides))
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


def _drive_from_args(args: argparse.Namespace):
    from pzh.drives import triangular_charge

    try:
        amplitude = parse_quantity(args.amplitude, "charge", "--amplitude")
    except UnitError as exc:
        raise RigError(str(exc)) from None
    if amplitude <= 0:
        raise RigError("--amplitude must be > 0, e.g. --amplitude 6.5mC")
    if args.freq <= 0:
        raise RigError("--freq must be > 0 Hz")
    if args.duration is not None and args.duration <= 0:
        raise RigError("--duration must be > 0 s")
    cycles = None if args.duration is not None else args.cycles
    if cycles is not None and cycles <= 0:
        raise RigError("--cycles must be > 0")
    return triangular_charge(args.freq, amplitude, cycles=cycles, duration=args.duration,
                             points_per_cycle=args.points_per_cycle)


def cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from pzh.metrics import displacement_per_cycle, return_per_cycle
    from pzh.model import ModelOptions, build_model
    from pzh.simulate import make_schedule, simulate
    from pzh.twostage import simulate_two_stage

    rig = load_rig(args.rig, parse_set(args.overrides))
    drive = _drive_from_args(args)
    t_tr = None
    if args.transition_time is not None:
        try:
            t_tr = parse_quantity(args.transition_time, "time", "--transition-time")
        except UnitError as exc:
            raise RigError(str(exc)) from None
        if t_tr < 0:
            raise RigError("--transition-time must be >= 0 s")
    schedule = make_schedule(args.pattern, rig, args.freq, float(drive.t[-1]), t_tr)
    air_law = None if args.air_law == "auto" else args.air_law
    model = build_model(rig, ModelOptions(air_law=air_law, pumping=schedule.is_pumping))
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        if args.method == "two-stage":
            if not schedule.is_pumping:
                raise RigError("--method two-stage needs a pumping pattern "
                               "(onset50, offset25, their -AB forms or duty:...)")
            res = simulate_two_stage(model, drive, args.pattern, args.freq, t_tr)
        else:
            res = simulate(model, drive, valves=schedule)
    x = res.xc_um
    print(res.label)
    print(f"  {drive.duration:.4g} s simulated, {x.size} samples, air law {model.air_law}, "
          f"method {args.method}")
    if schedule.is_pumping:
        direction = +1.0 if schedule.pattern.direction == "BA" else -1.0
        dx = displacement_per_cycle(res.t, x, args.freq)
        ret = return_per_cycle(res.t, x, args.freq, direction)
        print("  displacement per cycle [um]: " + " ".join(f"{v:.2f}" for v in dx))
        print("  return per cycle [um]:       " + " ".join(f"{v:.2f}" for v in ret))
        if dx.size:
            print(f"  speed (last cycle): {dx[-1] * args.freq / 1e3:.3f} mm/s")
    else:
        n = args.points_per_cycle
        last = x[-(n + 1):] if x.size > n else x
        print(f"  piston x_c: last-cycle peak-to-peak {np.ptp(last):.3f} um, final {x[-1]:.3f} um")
    if args.method == "dae":
        print(f"  stack: max voltage {res['voltage_V'].max():.1f} V "
              f"(limit {rig.stack.max_voltage:.0f} V), max |current| "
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
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        res.plot(args.plot)
        print(f"  wrote {args.plot}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from pzh import __version__

    parser = argparse.ArgumentParser(prog="pzh", description=__doc__)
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
    sim.add_argument("--freq", type=float, default=3.0, help="drive frequency [Hz] (3)")
    g = sim.add_mutually_exclusive_group()
    g.add_argument("--cycles", type=float, default=3, help="number of drive cycles (3)")
    g.add_argument("--duration", type=float, default=None, help="duration [s]")
    sim.add_argument("--amplitude", default="6.5mC",
                     help="peak-to-peak charge of the triangular drive (6.5mC, fig. 5.6)")
    sim.add_argument("--transition-time", default=None,
                     help="valve transition time, e.g. 0.05s (default: the rig's)")
    sim.add_argument("--method", default="dae", choices=["dae", "two-stage"],
                     help="dae: the whole-unit model; two-stage: the thesis's ch. 4 baseline")
    sim.add_argument("--air-law", default="auto", choices=["auto", "linear", "polytropic"],
                     help="auto: polytropic for pumping, linear (the thesis) otherwise")
    sim.add_argument("--points-per-cycle", type=int, default=200)
    sim.add_argument("--out", default="out/simulate.csv",
                     help="CSV file (time_s, xc_um, ...); default out/simulate.csv")
    sim.add_argument("--plot", default="out/simulate.png", help="PNG file (out/simulate.png)")
    sim.set_defaults(func=cmd_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (RigError, UnitError, ValueError, KeyError) as exc:
        print(f"pzh: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
