"""The one place where a rig becomes a DAE: the whole piezohydraulic unit in CasADi SX.

States (scaled, see :data:`SCALES`), in this order:

- ``q[b]``   flow of every ordinary branch (inertance), upstream to downstream [m^3/s]
- ``p[n]``   pressure of every node, relative to the fill pressure ``p_i`` [Pa]
- ``w``      the drive's integrated state: stack charge ``Q`` [C] (charge or current control)
             or stack voltage ``V`` [V] (voltage control)
- ``x_r, v_r`` input rod, ``x_p, v_p`` pump piston, ``x_c, v_c`` output piston [m, m/s];
  ``x_c > 0`` towards side A (chamber B grows)

Algebraic states: the flows through the two valve orifices [m^3/s] (and through lumps made
quasi-static by ``ModelOptions.inertia_cutoff``).
Inputs ``u`` (constant on each interval of the time grid): ``rate`` (dw/dt: current [A] or
dV/dt [V/s]) and the valve openings as ``s_A = a_A + b_A t``, ``s_B = a_B + b_B t`` (a ramp is
linear in time, so a piecewise-constant input carries it exactly; see :mod:`pzh.valves`).
Parameters: a named vector (:attr:`UnitModel.p_names`), defaults from the rig.

Equations (docs/model.md, Network, Valves, Stack and mechanics; thesis eq. 2.35, 4.1-4.17,
3.74-3.76, 3.42):

- branch:  ``I dq/dt = p_up - p_down - R q``, ``q`` the mass flow over the fill density
- valve:   ``0 = q - (s G_open + G_leak)(p_up - p_down)``
- node:    ``d(phi(p) V)/dt = sum q_in - sum q_out``, i.e.
  ``C(p, V) dp/dt = sum q_in - sum q_out - phi(p) dV/dt``, ``phi = rho/rho_i`` the
  mixture's density ratio of the air law and ``C = V dphi/dp = V/B_e`` (mass is conserved)
- rod:     ``m_r x_r'' = F_pzt - k_r (x_r - x_p)``
- pump:    ``m_p x_p'' = k_r (x_r - x_p) - A_p (p_pump - p_i)``
- output:  ``m_c x_c'' = A_B (p_B - p_i) - A_A (p_A - p_i) - b_L x_c' - (k_L + k_il) x_c
  - F_L - F_friction``
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

from pzh import fluid as fl
from pzh import stack as st
from pzh.compiled import Evaluations
from pzh.errors import InputError
from pzh.memo import Memo
from pzh.network import Network, build_network
from pzh.rig import Rig

# Scale of each kind of state: physical = scale * scaled (pressures also offset by p_i).
SCALES: dict[str, float] = {
    "q": 1e-6,  # m^3/s -> cm^3/s
    "p": 1e6,  # Pa -> MPa
    "charge": 1e-3,  # C -> mC
    "voltage": 1.0,  # V
    "x": 1e-6,  # m -> um
    "v": 1e-3,  # m/s -> mm/s
}


# Scalar rig values that become named model parameters (besides fluid, air and loss groups).
SCALAR_PARAMETERS: dict[str, tuple[str, ...]] = {
    "stack": ("stiffness", "x_o", "capacitance"),
    "mechanics": ("rod_mass", "rod_stiffness", "pump_piston_mass", "output_piston_mass"),
    "load": ("stiffness", "damping", "force"),
    "friction": ("coulomb", "viscous"),
    "valves": ("leakage",),
}


def parameter_defaults(rig: Rig) -> dict[str, float]:
    """The model's parameters of ``rig`` by name, in the order of :attr:`UnitModel.p_names`,
    with the rig's values: the fluid's viscosity, density and bulk modulus, each component
    group's air fraction and loss multiplier, the scalar parameters. The one list of them
    (a fit spec, a sweep and ``--param`` check names against it without building a model)."""
    out = {"fluid.viscosity": rig.fluid.viscosity, "fluid.density": rig.fluid.density,
           "fluid.bulk_modulus": rig.fluid.bulk_modulus}
    groups = rig.groups()
    out.update({f"air.{g}": rig.group_air_fraction(g) for g in groups})
    out.update({f"loss.{g}": 1.0 for g in groups})
    out.update({f"{section}.{name}": float(getattr(getattr(rig, section), name))
                for section, names in SCALAR_PARAMETERS.items() for name in names})
    return out


INPUT_ROWS = ("rate", "a_A", "b_A", "a_B", "b_B")
"""The model's inputs: the drive rate (charge or voltage per second) and each valve's
opening ``s = a + b t`` on the current interval."""
U_ROW = {n: i for i, n in enumerate(INPUT_ROWS)}


@dataclass(frozen=True)
class ModelOptions:
    """Choices made when the DAE is built (they change its structure, not just numbers)."""

    air_law: Literal["linear", "polytropic"] | None = None  # None: the rig's fluid.air_law
    pumping: bool = False  # with fluid.air_law = "auto": polytropic for pumping, else linear
    volumes: Literal["variable", "fixed"] | None = None  # None: the rig's cylinder.volumes
    control: Literal["charge", "current", "voltage"] | None = None  # None: the rig's stack
    lump_factor: int = 1
    line_friction: Literal["steady", "unsteady"] | None = None  # None: the rig's fluid
    inertia_cutoff: float | None = None
    """Hz. Branches whose lump alone resonates above this (``1/(2 pi sqrt(I C))``) lose their
    inertance and become algebraic (``q = dp/R``), as a short pipe with fluid inertia off in
    Simscape. Removes the lightly damped 10-250 kHz modes of short wide lumps that dominate
    the integrator's cost; None keeps every inertance (the thesis's model)."""


@dataclass(eq=False)
class Derived:
    """What is derived from one model's equations and kept with it, a named field per kind,
    each filled by the module that uses it: built once (the explicit ODE, the algebraic map)
    or per grid and parameters (the last four IDAS integrators, :mod:`pzh.simulate`), the
    compiled evaluations (:mod:`pzh.compiled`) and the modal integrator's own store
    (:class:`pzh.modal.ModalStore`, made on its first run)."""

    ode_explicit: ca.SX | None = None
    algebraic: ca.Function | None = None
    integrators: Memo = field(default_factory=lambda: Memo(keep=4))
    evaluations: Evaluations = field(default_factory=Evaluations)
    modal: Any = None

    def clear(self) -> None:
        """Forget everything (a benchmark's cold start)."""
        self.ode_explicit = self.algebraic = self.modal = None
        self.integrators.clear()
        self.evaluations.clear()


@dataclass
class UnitModel:
    """The symbolic DAE of one rig and everything needed to simulate or linearise it."""

    rig: Rig
    network: Network
    options: ModelOptions
    air_law: str
    volumes: str
    control: str
    t: ca.SX
    x: ca.SX
    z: ca.SX
    u: ca.SX
    p: ca.SX
    ode: ca.SX
    alg: ca.SX  # z - z_explicit
    z_explicit: ca.SX  # the valve flows as functions of (x, u, p), scaled
    x_names: list[str]
    z_names: list[str]
    u_names: list[str]
    p_names: list[str]
    p_default: np.ndarray
    x_scale: np.ndarray
    z_scale: np.ndarray
    output_names: list[str]
    output_units: list[str]
    outputs: ca.Function  # (t, x, z, u, p) -> vector of outputs, physical units
    index: dict[str, int] = field(default_factory=dict)
    node_capacitance: ca.SX | None = None  # of the state nodes, in x order [m^3/Pa]
    regions: list = field(default_factory=list)  # network.Region: what the valves separate
    derived: Derived = field(default_factory=Derived, repr=False, compare=False)

    # ---------------------------------------------------------------- parameters
    def params(self, values: dict[str, float] | None = None) -> np.ndarray:
        """Parameter vector: the rig's defaults with ``values`` (by name) replaced."""
        out = self.p_default.copy()
        for k, v in (values or {}).items():
            if k not in self.p_names:
                raise InputError(f"unknown model parameter {k!r}; parameters are: "
                               f"{', '.join(self.p_names)}")
            out[self.p_names.index(k)] = float(v)
        return out

    def dae(self) -> dict[str, ca.SX]:
        """The DAE as the dict CasADi's ``integrator`` takes."""
        return {"t": self.t, "x": self.x, "z": self.z, "u": self.u, "p": self.p,
                "ode": self.ode, "alg": self.alg}

    def rest_state(self, w0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Scaled (x0, z0) of the unit at rest at the fill pressure, drive state ``w0``.

        At rest all pressures are ``p_i``, flows and velocities zero, and the static forces
        ``p_i A`` on the pistons balanced (positions are measured from that equilibrium).
        With ``w0 != 0`` the stack starts charged but the rest of the unit still at rest.
        """
        x0 = np.zeros(self.x.numel())
        x0[self.index["w"]] = w0 / self.x_scale[self.index["w"]]
        return x0, np.zeros(self.z.numel())

    def output(self, name: str) -> int:
        try:
            return self.output_names.index(name)
        except ValueError:
            raise KeyError(f"no output {name!r}; outputs are {self.output_names}") from None

    @property
    def nx(self) -> int:
        return int(self.x.numel())

    @property
    def ode_explicit(self) -> ca.SX:
        """``dx/dt`` with the valve flows eliminated: the algebraic equations are explicit,
        ``z = g(t, x, u, p)`` (:attr:`z_explicit`), so the DAE is an ODE in ``(t, x, u, p)``."""
        if self.derived.ode_explicit is None:
            self.derived.ode_explicit = ca.substitute(self.ode, self.z, self.z_explicit)
        return self.derived.ode_explicit

    def ode_function(self) -> ca.Function:
        """``f(t, x, u, p) -> dx/dt`` (:attr:`ode_explicit`), for scipy baselines."""
        return ca.Function("ode", [self.t, self.x, self.u, self.p], [self.ode_explicit],
                           ["t", "x", "u", "p"], ["xdot"])

    def ode_dae(self) -> dict[str, ca.SX]:
        """The DAE with the algebraic states eliminated (they are explicit), for IDAS/CVODES."""
        return {"t": self.t, "x": self.x, "u": self.u, "p": self.p, "ode": self.ode_explicit}

    def algebraic_function(self) -> ca.Function:
        """``g(t, x, u, p) -> z``, the consistent valve flows (scaled)."""
        if self.derived.algebraic is None:
            self.derived.algebraic = ca.Function("zc", [self.t, self.x, self.u, self.p],
                                                 [self.z_explicit], ["t", "x", "u", "p"],
                                                 ["z"])
        return self.derived.algebraic



def _lump_frequency(rig: Rig, net: Network, li: int) -> float:
    """Natural frequency of one lump alone, ``1/(2 pi sqrt(I C))``, at nominal values [Hz]."""
    lp = net.lumps[li]
    f = rig.fluid
    I = fl.inertance(f.density, lp.length, lp.A)
    B_e = fl.effective_bulk_modulus(lp.air_fraction, f.bulk_modulus,
                                    fl.air_bulk_modulus(f.fill_pressure, f.gamma), lp.C_pv)
    C = fl.capacitance(lp.A, lp.length, B_e)
    return 1.0 / (2.0 * np.pi * np.sqrt(I * C))


def build_model(rig: Rig, options: ModelOptions | None = None) -> UnitModel:
    """Build the DAE of ``rig``. This is the only function that turns a rig into equations."""
    opts = options or ModelOptions()
    air_law = opts.air_law or rig.fluid.air_law
    if air_law == "auto":
        air_law = "polytropic" if opts.pumping else "linear"
    volumes = opts.volumes or rig.cylinder.volumes
    control = opts.control or rig.stack.control
    unsteady = (opts.line_friction or rig.fluid.line_friction) == "unsteady"
    net = build_network(rig, lump_factor=opts.lump_factor)

    # ------------------------------------------------------------ parameters
    pdef = list(parameter_defaults(rig).items())
    p_names = [n for n, _ in pdef]
    p_default = np.array([v for _, v in pdef], dtype=float)
    P = ca.SX.sym("p", len(pdef))
    par = {n: P[i] for i, n in enumerate(p_names)}

    mu = par["fluid.viscosity"]
    rho = par["fluid.density"]
    B_f = par["fluid.bulk_modulus"]
    p_i = rig.fluid.fill_pressure
    gamma = rig.fluid.gamma

    # ------------------------------------------------------------ states
    valves = [b for b in net.branches if b.valve is not None]
    resistive = [b for b in net.branches
                 if b.valve is None and opts.inertia_cutoff is not None
                 and _lump_frequency(rig, net, b.lump) > opts.inertia_cutoff]
    branches = [b for b in net.branches if b.valve is None and b not in resistive]
    algebraic = valves + resistive
    state_nodes = [i for i, n in enumerate(net.nodes) if n.is_state]
    nq, nn = len(branches), len(state_nodes)
    x_names = [f"q:{b.name}" for b in branches] + [f"p:{net.nodes[i].name}" for i in state_nodes]
    w_kind = "voltage" if control == "voltage" else "charge"
    x_names += ["w", "x_r", "v_r", "x_p", "v_p", "x_c", "v_c"]
    terms = fl.UNSTEADY_FRICTION_TERMS if unsteady else ()
    x_names += [f"y{i + 1}:{b.name}" for b in branches for i in range(len(terms))]
    x_scale = np.array(
        [SCALES["q"]] * nq + [SCALES["p"]] * nn + [SCALES[w_kind]]
        + [SCALES["x"], SCALES["v"]] * 3 + [SCALES["q"]] * (nq * len(terms))
    )
    X = ca.SX.sym("x", len(x_names))
    Xp = X * x_scale  # physical (pressures relative to p_i)
    index = {n: i for i, n in enumerate(x_names)}
    z_names = [f"q:{b.name}" for b in algebraic]
    z_scale = np.full(len(algebraic), SCALES["q"])
    Z = ca.SX.sym("z", len(algebraic))
    Zp = Z * z_scale
    u_names = list(INPUT_ROWS)
    U = ca.SX.sym("u", len(INPUT_ROWS))
    tt = ca.SX.sym("t")
    opening = {v: U[U_ROW[f"a_{v}"]] + U[U_ROW[f"b_{v}"]] * tt for v in ("A", "B")}

    q = {id(b): Xp[k] for k, b in enumerate(branches)}
    q.update({id(b): Zp[k] for k, b in enumerate(algebraic)})
    dp_rel = {i: Xp[nq + k] for k, i in enumerate(state_nodes)}

    def p_rel(node: int):
        n = net.nodes[node]
        return dp_rel[node] if n.is_state else n.reservoir_pressure - p_i

    w = Xp[index["w"]]
    x_r, v_r = Xp[index["x_r"]], Xp[index["v_r"]]
    x_p, v_p = Xp[index["x_p"]], Xp[index["v_p"]]
    x_c, v_c = Xp[index["x_c"]], Xp[index["v_c"]]

    # ------------------------------------------------------------ lump elements
    def lump_R(li: int):
        lp = net.lumps[li]
        return fl.resistance(mu, lp.length, lp.D, lp.A, lp.ld * par[f"loss.{lp.group}"])

    f_corr = rig.fluid.inertance_correction_frequency

    def lump_I(li: int):
        lp = net.lumps[li]
        kappa = 1.0
        if f_corr is not None and not unsteady:
            kappa = fl.inertance_factor(f_corr, rig.fluid.viscosity, rig.fluid.density, lp.D)
        return fl.inertance(rho, lp.length, lp.A, kappa)

    B_g = fl.air_bulk_modulus(p_i, gamma)

    def lump_density_ratio(li: int, p_rel):
        """rho/rho_i of a lump's mixture at p_i + p_rel (eq. 3.42; linear or polytropic air)."""
        lp = net.lumps[li]
        x_air = par[f"air.{lp.group}"]
        if air_law == "linear":
            return fl.density_ratio_linear(p_rel, fl.effective_bulk_modulus(x_air, B_f, B_g,
                                                                            lp.C_pv))
        p_abs = p_i + p_rel
        return fl.density_ratio_polytropic(
            x_air, p_abs, p_i, B_f, lp.C_pv, gamma,
            p_air=fl.positive_pressure(p_abs, rig.fluid.pressure_floor))

    A_p = net.piston_area("pump") if "pump" in net.pistons else 0.0
    A_A = net.piston_area("cylinder.A") if "cylinder.A" in net.pistons else 0.0
    A_B = net.piston_area("cylinder.B") if "cylinder.B" in net.pistons else 0.0
    has_pump = "pump" in net.pistons
    piston_disp = {"pump": -x_p, "cylinder.A": -x_c, "cylinder.B": +x_c}

    # ------------------------------------------------------------ fluid equations
    # Frequency-dependent laminar friction (fluid.line_friction = "unsteady"): each term of
    # fluid.unsteady_friction_ratio is a state y_i, the branch flow low-pass filtered at
    # n_i nu/r^2; the lump's straight length adds c_i R_l (q - y_i) to its pressure drop
    # (R_l: Hagen-Poiseuille of that length; the minor losses stay steady).
    y0 = len(x_names) - nq * len(terms)
    ode_q, ode_y = [], []
    for k, b in enumerate(branches):
        lp = net.lumps[b.lump]
        drop = lump_R(b.lump) * q[id(b)]
        if terms:
            R_l = fl.resistance(mu, lp.length, lp.D, lp.A)
            rate = mu / rho / (lp.D / 2.0) ** 2
            for i, (n_i, c_i) in enumerate(terms):
                y_i = Xp[y0 + k * len(terms) + i]
                drop = drop + c_i * R_l * (q[id(b)] - y_i)
                ode_y.append(n_i * rate * (q[id(b)] - y_i))
        ode_q.append((p_rel(b.up) - p_rel(b.down) - drop) / lump_I(b.lump))
    z_expl = []  # valve flows as explicit functions of x, u, p (scaled)
    for k, b in enumerate(valves):
        G_open = 1.0 / lump_R(b.lump)
        G = opening[b.valve] * G_open + par["valves.leakage"] * G_open
        z_expl.append(G * (p_rel(b.up) - p_rel(b.down)) / z_scale[k])
    for k, b in enumerate(resistive, start=len(valves)):
        z_expl.append((p_rel(b.up) - p_rel(b.down)) / lump_R(b.lump) / z_scale[k])

    # Mass balance of every node (docs/model.md, Mass balance). A node's fluid mass is rho_i M with
    # M = sum over its lumps of (rho/rho_i)(p) V; the branch flows q are mass flows over rho_i
    # (their R and I at the fill density, as the thesis's constants), so that
    #     dM/dt = C dp/dt + (rho/rho_i)(p) dV/dt = sum q_in - sum q_out,   C = dM/dp,
    # and the line branches carry between two nodes exactly what one loses and the other
    # gains. C is eq. 3.42's V/B_e (the polytropic B_e at p). With fixed volumes the piston's
    # swept volume enters M linearly (M = (rho/rho_i)(p) V_0 + A x): the linear unit.
    net_flow = {i: 0 for i in state_nodes}
    for b in net.branches:
        if b.down in net_flow:
            net_flow[b.down] = net_flow[b.down] + q[id(b)]
        if b.up in net_flow:
            net_flow[b.up] = net_flow[b.up] - q[id(b)]
    piston_speed = {"pump": -v_p, "cylinder.A": -v_c, "cylinder.B": +v_c}
    p_sym, d_sym = ca.SX.sym("p_node"), ca.SX.sym("x_face")
    ode_p = []
    node_C = []  # capacitance of every state node [m^3/Pa]
    node_M = []  # fluid mass of every state node over rho_i [m^3]
    for i in state_nodes:
        node = net.nodes[i]
        M = 0
        for k, li in enumerate(node.lumps):
            lp = net.lumps[li]
            ratio = lump_density_ratio(li, p_sym)
            if node.piston and k == 0:  # the lump whose end the piston face is
                if volumes == "variable":
                    M = M + ratio * (lp.volume + lp.A * d_sym)
                else:
                    M = M + ratio * lp.volume + lp.A * d_sym
            else:
                M = M + ratio * lp.volume
        C_sym = ca.jacobian(M, p_sym)
        dM_dx = ca.jacobian(M, d_sym)  # the face's area times rho/rho_i (or 1: fixed volumes)
        disp = piston_disp[node.piston] if node.piston else 0.0
        at = [dp_rel[i], disp]
        C, dMx, Mn = ca.substitute([C_sym, dM_dx, M], [p_sym, d_sym], at)
        speed = piston_speed[node.piston] if node.piston else 0.0
        ode_p.append((net_flow[i] - dMx * speed) / C)
        node_C.append(C)
        node_M.append(Mn)

    # ------------------------------------------------------------ stack and mechanics
    k_a = par["stack.stiffness"]
    x_o = par["stack.x_o"]
    C_pzt = par["stack.capacitance"]
    if control == "voltage":
        F_pzt = st.force_from_voltage(w, x_r, k_a, x_o)
        V_stack = w
        Q_stack = st.charge(w, F_pzt, x_o, C_pzt)
        dF = k_a * (x_o * U[0] - v_r)
        I_stack = C_pzt * U[0] - x_o * dF
    else:
        F_pzt = st.force_from_charge(w, x_r, k_a, x_o, C_pzt)
        V_stack = st.voltage(w, F_pzt, x_o, C_pzt)
        Q_stack = w
        I_stack = U[0]
    m_r = par["mechanics.rod_mass"]
    k_r = par["mechanics.rod_stiffness"]
    m_p = par["mechanics.pump_piston_mass"]
    m_c = par["mechanics.output_piston_mass"]
    p_pump = p_rel(net.pistons["pump"]) if has_pump else 0.0
    p_A = p_rel(net.pistons["cylinder.A"]) if "cylinder.A" in net.pistons else 0.0
    p_B = p_rel(net.pistons["cylinder.B"]) if "cylinder.B" in net.pistons else 0.0
    k_il = 0.0
    if rig.cylinder.kind == "single-ended":
        if rig.cylinder.initial_offset is None:
            raise InputError("cylinder.initial_offset (x_il of eq. 2.41) is needed for a "
                             "single-ended cylinder, e.g. initial_offset = \"2500 um\"")
        k_il = abs(p_i * (A_B - A_A)) / rig.cylinder.initial_offset  # eq. 2.41
    F_rod = k_r * (x_r - x_p)
    F_fric = (par["friction.coulomb"] * ca.tanh(v_c / rig.friction.smoothing_velocity)
              + par["friction.viscous"] * v_c)
    F_out = (A_B * p_B - A_A * p_A - par["load.damping"] * v_c
             - (par["load.stiffness"] + k_il) * x_c - par["load.force"] - F_fric)
    ode_mech = [
        U[0],
        v_r,
        (F_pzt - F_rod) / m_r,
        v_p,
        (F_rod - A_p * p_pump) / m_p,
        v_c,
        F_out / m_c,
    ]

    ode_phys = ca.vertcat(*ode_q, *ode_p, *ode_mech, *ode_y)
    ode = ode_phys / x_scale
    z_expl_v = ca.vertcat(*z_expl) if z_expl else ca.SX(0, 1)
    alg_s = Z - z_expl_v

    # ------------------------------------------------------------ outputs
    out: list[tuple[str, str, ca.SX]] = [
        ("xc_um", "um", x_c * 1e6),
        ("vc_mm_s", "mm/s", v_c * 1e3),
        ("xp_um", "um", x_p * 1e6),
        ("xr_um", "um", x_r * 1e6),
        ("charge_mC", "mC", Q_stack * 1e3),
        ("voltage_V", "V", V_stack),
        ("current_A", "A", I_stack),
        ("force_N", "N", F_pzt),
        ("pressure_force_N", "N", A_B * p_B - A_A * p_A),
        ("s_A", "-", opening["A"]),
        ("s_B", "-", opening["B"]),
    ]
    for b in valves:
        out.append((f"q_valve_{b.valve}_cm3_s", "cm^3/s", q[id(b)] * 1e6))
    for i in state_nodes:
        out.append((f"p:{net.nodes[i].name}", "Pa", p_i + dp_rel[i]))
    # the fluid mass of every region the valves bound, and of all of them [kg]
    regions = net.regions()
    row = {n: k for k, n in enumerate(state_nodes)}
    for reg in regions:
        out.append((f"m:{reg.name}", "kg", rho * sum(node_M[row[n]] for n in reg.nodes)))
    out.append(("m:total", "kg", rho * sum(node_M)))
    names = [o[0] for o in out]
    units = [o[1] for o in out]
    outputs = ca.Function("outputs", [tt, X, Z, U, P], [ca.vertcat(*[o[2] for o in out])],
                          ["t", "x", "z", "u", "p"], ["y"])

    return UnitModel(
        rig=rig, network=net, options=opts, air_law=air_law, volumes=volumes, control=control,
        node_capacitance=ca.vertcat(*node_C), regions=regions,
        t=tt, x=X, z=Z, u=U, p=P, ode=ode, alg=alg_s, z_explicit=z_expl_v,
        x_names=x_names, z_names=z_names, u_names=u_names, p_names=p_names,
        p_default=p_default, x_scale=x_scale, z_scale=z_scale,
        output_names=names, output_units=units, outputs=outputs, index=index,
    )
