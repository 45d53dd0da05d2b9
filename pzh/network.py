"""The fluid network of a rig: segments cut into lumps, lumps into branches and nodes.

A segment of length ``L`` is cut into ``n`` equal lumps; a lump is a *branch* (resistance and
inertance, flow ``q`` from upstream to downstream) followed by a *node* (capacitance,
pressure ``p``), in the flow order of its path::

    from --[R I]-- (C) --[R I]-- (C) -- ... --[R I]-- (C) -- to
           lump 1          lump 2                lump n

At the ends of a path:

- ``from = "pump"`` or ``"cylinder.A"`` / ``"cylinder.B"``: the piston face bounds the first
  lump's node directly (that lump's branch is dropped: its fluid moves with the piston);
- ``to = "cylinder.A"`` / ``"cylinder.B"``: the piston face bounds the last lump's node;
- ``to = JUNCTION``: the last lump's node *is* the junction; a second path ending at the same
  junction merges its last node into it (capacitances add); ``from = JUNCTION`` starts the
  path with a branch out of that node;
- ``reservoir.NAME``: a node at fixed pressure (no state); a path ending there loses its last
  lump's node, whose branch discharges into the reservoir;
- ``from = "closed"``: a dead end; the first lump's node is bounded by a wall (its branch is
  dropped, as at a piston).

A segment marked ``valve = "A"`` or ``"B"`` is the valve's orifice: its branch is the switched
valve branch (no inertance; flow is an algebraic state), its node an ordinary one.
Everything here is plain numbers; the symbolic DAE is built from it in :mod:`pzh.model`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pzh import fluid as fl
from pzh.errors import InputError
from pzh.rig import Rig, Segment, group_of


@dataclass(frozen=True)
class Lump:
    """One lump: the geometry that both its branch and its node are made from."""

    name: str
    path: str
    component: str
    segment: str
    group: str
    D: float
    A: float
    length: float
    ld: float  # equivalent length ratio of this lump's share of the minor losses
    C_pv: float  # wall compliance [1/Pa] (0 for a rigid wall)
    air_fraction: float  # the rig's value; the model takes the group's parameter instead
    valve: str | None

    @property
    def volume(self) -> float:
        return self.A * self.length


@dataclass
class Node:
    """A fluid volume at one pressure. ``lumps`` are the lumps whose volume it holds."""

    name: str
    lumps: list[int] = field(default_factory=list)
    piston: str | None = None  # "pump", "cylinder.A" or "cylinder.B"
    reservoir_pressure: float | None = None

    @property
    def is_state(self) -> bool:
        return self.reservoir_pressure is None


@dataclass(frozen=True)
class Branch:
    """A flow path from node ``up`` to node ``down`` made of one lump's resistance and inertance."""

    name: str
    lump: int
    up: int
    down: int
    valve: str | None = None


@dataclass
class Network:
    """Nodes, branches and lumps of a rig, with the piston faces attached to nodes."""

    lumps: list[Lump]
    nodes: list[Node]
    branches: list[Branch]
    pistons: dict[str, int]  # terminal -> node index
    dropped_branches: list[int]  # lumps whose branch moves with a piston (not in the model)

    def node_index(self, name: str) -> int:
        for i, n in enumerate(self.nodes):
            if n.name == name:
                return i
        raise InputError(f"no node named {name!r}; nodes are {[n.name for n in self.nodes]}")

    def piston_area(self, terminal: str) -> float:
        """Area of the piston face at ``terminal``: the area of the lump it bounds [m^2]."""
        return self.lumps[self.nodes[self.pistons[terminal]].lumps[0]].A

    def path_volume(self, path: str) -> float:
        return sum(lp.volume for lp in self.lumps if lp.path == path)

    @property
    def valve_branches(self) -> dict[str, int]:
        return {b.valve: i for i, b in enumerate(self.branches) if b.valve}

    def regions(self) -> list[Region]:
        """The fluid volumes the valves separate: the state nodes joined by line branches.

        A region is named after the piston face it holds (``pump``, ``cylinder.A``,
        ``cylinder.B``), else after its first node. With every valve in ``valves`` closed and
        no leakage, and no reservoir, its fluid mass cannot change.
        """
        parent = list(range(len(self.nodes)))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for b in self.branches:
            if b.valve is None and self.nodes[b.up].is_state and self.nodes[b.down].is_state:
                parent[root(b.up)] = root(b.down)
        members: dict[int, list[int]] = {}
        for i, n in enumerate(self.nodes):
            if n.is_state:
                members.setdefault(root(i), []).append(i)
        faces = {node: name for name, node in self.pistons.items()}
        out = []
        for nodes in members.values():
            inside = set(nodes)
            valves = sorted({b.valve for b in self.branches
                             if b.valve and (b.up in inside) != (b.down in inside)})
            reservoir = any((b.up in inside) != (b.down in inside) for b in self.branches
                            if b.valve is None)
            named = [faces[i] for i in nodes if i in faces]
            out.append(Region(name=named[0] if named else self.nodes[nodes[0]].name,
                              nodes=nodes, valves=tuple(valves), reservoir=reservoir))
        return out


@dataclass(frozen=True)
class Region:
    """State nodes that line branches join; ``valves`` bound it, ``reservoir`` if a line
    branch joins it to a reservoir (then its mass is never trapped)."""

    name: str
    nodes: list[int]
    valves: tuple[str, ...]
    reservoir: bool


def _segment_lumps(rig: Rig, path: str, comp, seg: Segment, k_seg: int) -> list[Lump]:
    n = seg.lumps
    single = len(comp.segments) == 1
    seg_name = seg.name or (comp.name if single else f"{comp.name}.{k_seg + 1}")
    if seg.wall is None:
        C_pv = 0.0
    elif seg.wall.model == "thin":
        C_pv = fl.thin_wall_compliance(seg.D, seg.wall.thickness, seg.wall.modulus)
    else:
        C_pv = fl.thick_wall_compliance(seg.D, seg.wall.thickness, seg.wall.modulus,
                                        seg.wall.poisson)
    air = seg.air_fraction if seg.air_fraction is not None else rig.fluid.air_fraction
    ld = seg.total_ld(rig.fluid.re_ref)
    return [
        Lump(
            name=f"{path}/{seg_name}" + (f"[{i + 1}/{n}]" if n > 1 else ""),
            path=path,
            component=comp.name,
            segment=seg_name,
            group=group_of(comp, seg),
            D=seg.D,
            A=seg.area,
            length=seg.L / n,
            ld=ld / n,
            C_pv=C_pv,
            air_fraction=air,
            valve=seg.valve,
        )
        for i in range(n)
    ]


def build_network(rig: Rig, lump_factor: int = 1) -> Network:
    """Cut every segment of ``rig`` into lumps and connect them into nodes and branches.

    ``lump_factor`` multiplies every segment's lump count (for convergence studies); the valve
    orifice stays one lump (it is a switched conductance, not a line).
    """
    if lump_factor < 1:
        raise ValueError("lump_factor must be >= 1")
    lumps: list[Lump] = []
    nodes: list[Node] = []
    branches: list[Branch] = []
    pistons: dict[str, int] = {}
    dropped: list[int] = []
    junctions: dict[str, int] = {}

    for name, res in rig.reservoirs.items():
        junctions[f"reservoir.{name}"] = len(nodes)
        nodes.append(Node(name=f"reservoir.{name}", reservoir_pressure=res.pressure))

    # paths that end at a junction create it; build them before the paths that start there
    order = sorted(range(len(rig.paths)), key=lambda i: _depends_rank(rig, i))
    for ip in order:
        path = rig.paths[ip]
        plumps: list[Lump] = []
        for comp in path.components:
            for k, seg in enumerate(comp.segments):
                if lump_factor > 1 and seg.valve is None:
                    seg = seg.model_copy(update={"lumps": seg.lumps * lump_factor})
                plumps.extend(_segment_lumps(rig, path.name, comp, seg, k))
        first = len(lumps)
        lumps.extend(plumps)

        upstream: int | None
        if path.from_ in ("pump", "cylinder.A", "cylinder.B", "closed"):
            upstream = None
        elif path.from_ in junctions:
            upstream = junctions[path.from_]
        else:
            raise ValueError(f"paths.{path.name}: junction {path.from_!r} is not built yet")

        for j, lp in enumerate(plumps):
            li = first + j
            last = j == len(plumps) - 1
            # the node of this lump
            if last and path.to.startswith("reservoir."):
                node_i = junctions[path.to]
            elif last and path.to not in ("cylinder.A", "cylinder.B") and path.to in junctions:
                node_i = junctions[path.to]
                nodes[node_i].lumps.append(li)
            else:
                node_i = len(nodes)
                node_name = path.to if (last and path.to not in ("cylinder.A", "cylinder.B")) \
                    else lp.name
                nodes.append(Node(name=node_name, lumps=[li]))
                if last and path.to not in ("cylinder.A", "cylinder.B"):
                    junctions[path.to] = node_i
            if last and path.to in ("cylinder.A", "cylinder.B"):
                nodes[node_i].piston = path.to
                pistons[path.to] = node_i
            # the branch of this lump
            if upstream is None:
                dropped.append(li)
                if path.from_ != "closed":
                    nodes[node_i].piston = path.from_
                    pistons[path.from_] = node_i
            else:
                branches.append(Branch(name=lp.name, lump=li, up=upstream, down=node_i,
                                       valve=lp.valve))
            upstream = node_i
    return Network(lumps=lumps, nodes=nodes, branches=branches, pistons=pistons,
                   dropped_branches=dropped)


def _depends_rank(rig: Rig, i: int) -> int:
    """0 for paths that start at a piston or a reservoir, 1 + rank of the creator otherwise."""
    path = rig.paths[i]
    seen = 0
    frm = path.from_
    while frm not in ("pump", "cylinder.A", "cylinder.B", "closed") \
            and not frm.startswith("reservoir."):
        creators = [j for j, p in enumerate(rig.paths) if p.to == frm]
        if not creators or seen > len(rig.paths):
            break
        seen += 1
        frm = rig.paths[creators[0]].from_
    return seen


def lump_table(rig: Rig, network: Network | None = None):
    """Each lump's elements and mechanical analogue, as ``thesis_fluidparam02.m`` prints them.

    Columns: R [Pa s/m^3], I [kg/m^4], C [m^3/Pa]; stiffness k [N/um], damping b [kg/s],
    mass m [g], effective bulk modulus B_e [psi] at the fill pressure (linear air law),
    natural frequency f_n [Hz] and damping ratio zeta of the lump alone. ``role`` says what
    the lump's branch is in the model (``line``, ``valve A``/``valve B`` or ``with piston``
    where the piston face bounds its node and its branch is dropped).
    """
    import pandas as pd

    net = network or build_network(rig)
    f = rig.fluid
    psi = 6894.757293168361
    roles = {b.lump: (f"valve {b.valve}" if b.valve else "line") for b in net.branches}
    rows = []
    for i, lp in enumerate(net.lumps):
        R = fl.resistance(f.viscosity, lp.length, lp.D, lp.A, lp.ld)
        I = fl.inertance(f.density, lp.length, lp.A)
        B_e = fl.effective_bulk_modulus(lp.air_fraction, f.bulk_modulus,
                                        fl.air_bulk_modulus(f.fill_pressure, f.gamma), lp.C_pv)
        C = fl.capacitance(lp.A, lp.length, B_e)
        ma = fl.mechanical_analogue(R, I, C, lp.A)
        rows.append({
            "lump": lp.name, "group": lp.group, "role": roles.get(i, "with piston"),
            "D_mm": lp.D * 1e3, "l_mm": lp.length * 1e3, "A_mm2": lp.A * 1e6,
            "ld": lp.ld, "air_pct": lp.air_fraction * 100,
            "R_Pa_s_m3": R, "I_kg_m4": I, "C_m3_Pa": C,
            "k_N_um": ma["k"] * 1e-6, "b_kg_s": ma["b"], "m_g": ma["m"] * 1e3,
            "Be_psi": B_e / psi, "fn_Hz": ma["f_n"], "zeta": ma["zeta"],
        })
    return pd.DataFrame(rows)
