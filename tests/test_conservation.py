"""Mass conservation: a closed, leak-free volume keeps its fluid, so a piston cannot creep.

The node equations balance mass (docs/model.md, Mass balance); these tests compute the
trapped mass from the pressures and the piston position by hand, with the equation of state
the air law states (fluid.density_ratio_*), and hold it constant to the integrator's
tolerance.
"""

import casadi as ca
import numpy as np
import pytest

from pzh import fluid as fl
from pzh.drives import triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import TIGHT, SolverOptions, simulate

LEAK_FREE = {"fluid.air_fraction": 0.005, "fluid.viscosity": "0.19 Pa*s",
             "valves.leakage": 0.0}


def _region_mass_by_hand(model, r, region: str) -> np.ndarray:
    """rho_i sum (rho/rho_i)(p) V over the region's lumps [kg]; V of the chamber lump moves
    with its piston face (``V_0 + A x_c`` on side B, ``V_0 - A x_c`` on side A)."""
    net, rig = model.network, model.rig
    f = rig.fluid
    reg = next(g for g in net.regions() if g.name == region)
    p = r.node_pressures()
    x_c = r.state("x_c")
    total = np.zeros_like(r.t)
    for n in reg.nodes:
        node = net.nodes[n]
        for k, li in enumerate(node.lumps):
            lp = net.lumps[li]
            V = lp.volume
            if node.piston == "cylinder.A" and k == 0:
                V = V - lp.A * x_c
            if node.piston == "cylinder.B" and k == 0:
                V = V + lp.A * x_c
            x_air = r.params[f"air.{lp.group}"]
            if model.air_law == "linear":
                B_e = fl.effective_bulk_modulus(x_air, f.bulk_modulus,
                                                f.gamma * f.fill_pressure, lp.C_pv)
                ratio = fl.density_ratio_linear(p[node.name] - f.fill_pressure, B_e)
            else:
                ratio = fl.density_ratio_polytropic(
                    x_air, p[node.name], f.fill_pressure, f.bulk_modulus, lp.C_pv, f.gamma,
                    p_air=fl.positive_pressure(p[node.name], f.pressure_floor))
            total = total + f.density * ratio * V
    return total


def _cycle_means(r, freq: float, cycles: int) -> np.ndarray:
    T = 1.0 / freq
    return np.array([r.xc_um[(r.t >= k * T) & (r.t < (k + 1) * T)].mean()
                     for k in range(cycles)])


@pytest.mark.parametrize("law,friction", [("linear", "steady"), ("polytropic", "steady"),
                                          ("linear", "unsteady")])
def test_trapped_side_keeps_its_mass_to_solver_tolerance(law, friction):
    """One-sided B, valve A closed and tight: the fluid between valve A's seat and the piston
    is trapped. Its mass by hand is constant to 1e-11 under tight IDAS (rtol 1e-8; the
    volumetric node equation lost 4e-8 of it per cycle), the model's own diagnostic agrees,
    and the unit's total mass holds to 1e-9; the frequency-dependent friction's states act
    on the momentum of the lines only."""
    rig = load_rig(overrides={**LEAK_FREE, "fluid.air_law": law,
                              "fluid.line_friction": friction})
    m = build_model(rig)
    r = simulate(m, triangular_charge(50.0, 6.5e-3, cycles=10), "one-sided-B", solver=TIGHT)
    assert np.ptp(r.xc_um) > 20  # the piston strokes and squeezes side A
    hand = _region_mass_by_hand(m, r, "cylinder.A")
    trapped = r.trapped_mass()
    assert np.allclose(trapped["cylinder.A"], hand, rtol=1e-12, atol=0)
    assert np.ptp(hand) / hand[0] < 1e-11
    assert trapped["cylinder.B"].isna().all()  # valve B is open: side B is not trapped
    total = trapped["total"].to_numpy()  # the pump side trades fluid through the open valve
    assert np.ptp(total) / total[0] < 1e-9
    # the pump side and side B trade fluid through valve B: their masses move, their sum not
    swing = np.ptp(r.fluid_mass()["cylinder.B"])
    assert swing / total[0] > 1e-4


@pytest.mark.parametrize("law,solver", [("linear", "idas"), ("linear", "modal"),
                                        ("polytropic", "idas"), ("polytropic", "auto")])
def test_piston_does_not_creep_against_a_closed_volume(law, solver):
    """100 cycles at 50 Hz, 0.5 % air, leak-free, variable volumes, the solver's default
    tolerances: after the first cycles the per-cycle mean of x_c moves by less than 1e-3 um
    per cycle (the volumetric node equation: 0.11 um per cycle, 11 um over the run).
    Polytropic under "auto": the modal remainder does not contract there and IDAS runs."""
    cycles = 100
    rig = load_rig(overrides={**LEAK_FREE, "fluid.air_law": law})
    m = build_model(rig)
    r = simulate(m, triangular_charge(50.0, 6.5e-3, cycles=cycles), "one-sided-B",
                 solver=SolverOptions(method=solver))
    if solver == "modal":
        assert r.method == "modal"
    means = _cycle_means(r, 50.0, cycles)
    k = np.arange(5, cycles)
    slope = np.polyfit(k, means[5:], 1)[0]
    assert abs(slope) < 1e-3, slope
    assert np.ptp(means[5:]) < 0.1  # and no excursion on the way


def test_pumping_keeps_the_total_mass_and_the_closed_chamber_its_own():
    """offset25 pumping at 5 Hz, 10 ms transitions: valves open and close, fluid moves
    from side to side, and the total mass is constant to tight IDAS's tolerance (1e-9 of
    it); while both valves are closed the pump side holds its mass (both-closed compression
    of the pumping chamber)."""
    rig = load_rig(overrides={"valves.leakage": 0.0, "fluid.air_fraction": 0.009,
                              "fluid.air_law": "polytropic"})
    m = build_model(rig, ModelOptions(pumping=True))
    r = simulate(m, triangular_charge(5.0, 6.5e-3, cycles=2), "offset25", solver=TIGHT,
                 transition_time=0.01)
    assert np.ptp(r.xc_um) > 20  # it pumps
    mass = r.trapped_mass()
    total = mass["total"].to_numpy()
    assert np.ptp(total) / total[0] < 1e-9
    pump = mass["pump"].dropna()
    assert 0.3 * r.t.size < pump.size < 0.6 * r.t.size  # both closed 40 % of the cycle
    # each closed stretch separately (between stretches the pump side trades fluid)
    gaps = np.flatnonzero(np.diff(pump.index.to_numpy()) > 2 * np.diff(r.t).max())
    for part in np.split(pump.to_numpy(), gaps + 1):
        assert np.ptp(part) / part[0] < 1e-10
    free = r.fluid_mass()["cylinder.B"].to_numpy()
    assert np.ptp(free) / free[0] > 1e-3  # side B gains and loses real fluid


@pytest.mark.parametrize("volumes", ["variable", "fixed"])
def test_linearisation_at_rest_is_the_volumetric_one(rig, volumes):
    """At rest the mass balance linearises to C dp/dt = sum q - dV/dt: every pressure row's
    Jacobian is +-1/C in its branch flows, -+A/C in its piston's velocity, zero elsewhere,
    with C = V/B_e from the segments by hand (eq. 3.42, 3.75)."""
    m = build_model(rig, ModelOptions(volumes=volumes))
    x0, _ = m.rest_state()
    dae = m.ode_dae()
    J = np.asarray(ca.Function("J", [m.t, m.x, m.u, m.p], [ca.jacobian(dae["ode"], m.x)])(
        0.0, x0, np.zeros(5), m.params()))
    net, f = m.network, rig.fluid
    scale = m.x_scale
    J = J * scale[:, None] / scale[None, :]  # physical units
    col = {n: i for i, n in enumerate(m.x_names)}
    checked = 0
    for n_i, node in enumerate(net.nodes):
        if not node.is_state:
            continue
        row = col[f"p:{node.name}"]
        C = sum(net.lumps[li].volume * ((1 - net.lumps[li].air_fraction) / f.bulk_modulus
                                        + net.lumps[li].air_fraction
                                        / (f.gamma * f.fill_pressure) + net.lumps[li].C_pv)
                for li in node.lumps)
        expect = np.zeros(m.nx)
        for b in net.branches:
            if b.valve is not None or f"q:{b.name}" not in col:
                continue
            if b.down == n_i:
                expect[col[f"q:{b.name}"]] += 1 / C
            if b.up == n_i:
                expect[col[f"q:{b.name}"]] -= 1 / C
        if node.piston:
            A = net.piston_area(node.piston)
            v, sign = {"pump": ("v_p", 1), "cylinder.A": ("v_c", 1),
                       "cylinder.B": ("v_c", -1)}[node.piston]
            expect[col[v]] += sign * A / C
        # valve flows are eliminated: they add pressure couplings; compare the rest
        mask = np.array([not n.startswith("p:") for n in m.x_names])
        assert np.allclose(J[row, mask], expect[mask], rtol=1e-12, atol=1e-9 * abs(1 / C)), \
            node.name
        checked += 1
    assert checked == sum(1 for n in net.nodes if n.is_state)
