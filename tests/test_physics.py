"""Physics of the whole-unit DAE: conservation, equilibrium, analytic cases, thesis trends."""

import math
import warnings

import numpy as np
import pytest

from pzh.drives import Drive, triangular_charge
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import TIGHT, SolverOptions, simulate


def _node_capacitances(rig, model):
    """C of every state node from the rig's segments, by hand (eq. 3.42, 3.75)."""
    f = rig.fluid
    B_g = 1.4 * f.fill_pressure
    out = []
    for node in model.network.nodes:
        if not node.is_state:
            continue
        C = 0.0
        for li in node.lumps:
            lp = model.network.lumps[li]
            x = lp.air_fraction
            C += lp.A * lp.length * ((1 - x) / f.bulk_modulus + x / B_g + lp.C_pv)
        out.append(C)
    return np.array(out)


@pytest.mark.parametrize("valves", ["one-sided-B", "none", "both"])
def test_volume_balance_swept_equals_compression(rig, valves):
    """Fixed volumes, linear law: sum_k C_k dp_k = A_p dx_p + (A_A - A_B) dx_c at all times."""
    m = build_model(rig, ModelOptions(volumes="fixed"))
    d = triangular_charge(50.0, 6.5e-3, cycles=1.5)
    r = simulate(m, d, valves=valves, solver=TIGHT)
    C = _node_capacitances(rig, m)
    nq = sum(1 for n in m.x_names if n.startswith("q:"))
    dp = r.x[nq:nq + len(C)] * 1e6  # relative pressures [Pa]
    compression = C @ dp
    net = m.network
    A_p, A_A, A_B = (net.piston_area(k) for k in ("pump", "cylinder.A", "cylinder.B"))
    swept = A_p * r.state("x_p") + (A_A - A_B) * r.state("x_c")
    scale = np.abs(A_p * r.state("x_p")).max()
    assert scale > 1e-9  # the pump really moved fluid (~2e-8 m^3)
    assert np.abs(compression - swept).max() < 1e-6 * scale


@pytest.mark.parametrize("law", ["linear", "polytropic"])
def test_rig_at_rest_stays_at_rest(rig, law):
    m = build_model(rig, ModelOptions(air_law=law))
    t = np.linspace(0, 0.05, 101)
    r = simulate(m, Drive(t=t, w=np.zeros_like(t), kind="charge"), valves="one-sided-B")
    for name, p in r.node_pressures().items():
        assert np.abs(p - rig.fluid.fill_pressure).max() < 1e-3, name
    assert np.abs(r.xc_um).max() < 1e-9
    assert np.abs(r["force_N"]).max() < 1e-6


def test_slow_charge_gives_hand_computed_static_displacement():
    """Valve B open, A closed and tight: stack, rod, fluid and piston in static equilibrium."""
    rig = load_rig(overrides={"valves.leakage": 0.0, "cylinder.volumes": "fixed"})
    m = build_model(rig)
    Q0 = 3e-3
    t = np.concatenate([np.linspace(0, 0.02, 41), np.linspace(0.02, 0.3, 200)[1:]])
    w = np.minimum(t / 0.02, 1.0) * Q0
    r = simulate(m, Drive(t=t, w=w, kind="charge"), valves="one-sided-B", solver=TIGHT)

    # by hand: compliances of the two sides from the segment volumes (eq. 3.42)
    f = rig.fluid
    B_g = 1.4 * f.fill_pressure
    C_hi = C_lo = 0.0
    for path in rig.paths:
        low = path.name == "A"
        for comp in path.components:
            for seg in comp.segments:
                if path.name == "A" and seg.valve == "A":
                    low = False  # the valve's own lump node is on the pump side
                x = seg.air_fraction if seg.air_fraction is not None else f.air_fraction
                C_pv = seg.wall.thickness and seg.D / (seg.wall.thickness * seg.wall.modulus) \
                    if seg.wall else 0.0
                C = seg.area * seg.L * ((1 - x) / f.bulk_modulus + x / B_g + C_pv)
                if low:
                    C_lo += C
                else:
                    C_hi += C
    A_p = math.pi * 15.875e-3**2 / 4
    A_c = math.pi * (19.05e-3**2 - 6.35e-3**2) / 4
    k_a, x_o, C_pzt = 37e6, 110e-6 / 150, 39e-6
    C_blkd = C_pzt - k_a * x_o**2
    F1, F2 = k_a * x_o / C_blkd, k_a * C_pzt / C_blkd
    k_r = 1e8
    # unknowns: x_r, x_p, x_c, dp_hi, dp_lo
    M = np.array([
        [F2 + k_r, -k_r, 0, 0, 0],  # F1 Q - F2 x_r = k_r (x_r - x_p)
        [k_r, -k_r, 0, -A_p, 0],  # k_r (x_r - x_p) = A_p dp_hi
        [0, A_p, -A_c, -C_hi, 0],  # A_p x_p = C_hi dp_hi + A_c x_c
        [0, 0, A_c, 0, -C_lo],  # A_c x_c = C_lo dp_lo
        [0, 0, 0, A_c, -A_c],  # piston: A_c dp_hi = A_c dp_lo
    ])
    rhs = np.array([F1 * Q0, 0, 0, 0, 0])
    x_r, x_p, x_c, dp_hi, dp_lo = np.linalg.solve(M, rhs)
    assert r.state("x_c")[-1] == pytest.approx(x_c, rel=1e-5)
    assert r.state("x_p")[-1] == pytest.approx(x_p, rel=1e-5)
    p_pump = r.node_pressures()["pump/PCY.1"][-1] - f.fill_pressure
    assert p_pump == pytest.approx(dp_hi, rel=1e-5)
    assert 10e-6 < x_c < 100e-6  # a real displacement, tens of micrometres


def test_single_lump_matches_analytic_rlc_step(line_rig):
    """Reservoir at p_i + dP, one lump (R, I, C), dead end: a series RLC step response."""
    D, L, mu, rho, B, p_i, dP = 2e-3, 0.5, 0.002, 860.0, 1.5e9, 1e6, 1e5
    rig = line_rig(f"""
[reservoirs.tank]
pressure = "{p_i + dP} Pa"
[[paths]]
name = "line"
from = "reservoir.tank"
to = "end"
[[paths.components]]
name = "pipe"
segments = [{{ D = "{D} m", L = "{L} m" }}]
""", rho=rho, mu=mu, B=B, p_i=p_i)
    m = build_model(rig)
    t = np.linspace(0, 0.02, 2001)
    r = simulate(m, Drive(t=t, w=np.zeros_like(t), kind="charge"), valves="none", solver=TIGHT)
    A = math.pi * D**2 / 4
    R, I, C = 128 * mu * L / (math.pi * D**4), rho * L / A, A * L / B
    alpha, w0 = R / (2 * I), 1 / math.sqrt(I * C)
    wd = math.sqrt(w0**2 - alpha**2)
    exact = dP * (1 - np.exp(-alpha * t) * (np.cos(wd * t) + alpha / wd * np.sin(wd * t)))
    p = r.node_pressures()["end"] - p_i
    assert wd / (2 * math.pi) > 200  # several oscillation periods in the window
    assert np.abs(p - exact).max() < 1e-4 * dP


@pytest.mark.parametrize("friction", ["steady", "unsteady"])
def test_steady_laminar_flow_is_hagen_poiseuille(line_rig, friction):
    """Also with frequency-dependent friction: its states vanish at steady flow."""
    D, L, mu, p_i, dP = 1e-3, 0.1, 0.38, 1e6, 2e5
    rig = line_rig(f"""
[reservoirs.high]
pressure = "{p_i + dP} Pa"
[reservoirs.low]
pressure = "{p_i} Pa"
[[paths]]
name = "line"
from = "reservoir.high"
to = "reservoir.low"
[[paths.components]]
name = "pipe"
segments = [{{ D = "{D} m", L = "{L} m", lumps = 5 }}]
""", mu=mu, p_i=p_i)
    m = build_model(rig, ModelOptions(line_friction=friction))
    assert sum(n.startswith("y") for n in m.x_names) == (5 * 5 if friction == "unsteady" else 0)
    t = np.linspace(0, 0.05, 101)
    r = simulate(m, Drive(t=t, w=np.zeros_like(t), kind="charge"), valves="none", solver=TIGHT)
    q_hp = dP * math.pi * D**4 / (128 * mu * L)
    flows = [r.state(n)[-1] for n in m.x_names if n.startswith("q:")]
    assert len(flows) == 5
    for q in flows:
        assert q == pytest.approx(q_hp, rel=1e-6)
    # pressure falls linearly along the pipe: node k at p_i + dP (1 - k/5)
    pressures = list(r.node_pressures().values())
    for k, p in enumerate(pressures, start=1):
        assert p[-1] - p_i == pytest.approx(dP * (1 - k / 5), rel=1e-6)


VAPOUR = r"^\d+ node\(s\) fall below the vapour pressure "


def test_a_node_below_the_vapour_pressure_is_warned_about(rig, model):
    """6.5 mC at 50 Hz, one-sided B: the stack's return stroke pulls the pumping chamber far
    below zero absolute, which the lumped liquid does not cavitate to stop (thesis sec.
    6.1). The run warns, in Python and in ``result.warnings``, with the count and the lowest
    node and pressure that the result's own traces give; a tenth of the charge stays above
    the vapour pressure and is silent, until the vapour pressure is set 1 Pa above its
    lowest node."""
    p_v = rig.fluid.vapour_pressure
    assert p_v == 1e3
    with pytest.warns(UserWarning, match=VAPOUR) as caught:
        r = simulate(model, triangular_charge(50.0, 6.5e-3, cycles=1))
    low = {k: float(v.min()) for k, v in r.node_pressures().items() if v.min() < p_v}
    worst = min(low, key=low.get)
    assert worst == "pump/PCY.1" and low[worst] < 0  # the chamber, below zero absolute
    said = [w for w in r.warnings if "vapour pressure" in w]
    assert len(said) == 1
    assert said[0].startswith(f"{len(low)} node(s) fall below the vapour pressure 1e+03 Pa "
                              f"(lowest: {worst} at {low[worst]:.3g} Pa absolute)")
    assert [str(w.message) for w in caught if "vapour" in str(w.message)] == said

    small = triangular_charge(50.0, 0.65e-3, cycles=1)
    with warnings.catch_warnings(record=True) as quiet:
        warnings.simplefilter("always")
        r = simulate(model, small)
    lowest = min(r.node_pressures().items(), key=lambda kv: kv[1].min())
    assert lowest[1].min() > p_v
    assert not [w for w in quiet if "vapour" in str(w.message)]
    assert not [w for w in r.warnings if "vapour" in w]
    near = load_rig(overrides={"fluid.vapour_pressure": f"{lowest[1].min() + 1.0} Pa"})
    with pytest.warns(UserWarning, match=VAPOUR + r"\S+ Pa \(lowest: " + lowest[0]):
        simulate(build_model(near), small)


def _harmonic(x, k):
    X = np.fft.rfft(x - x.mean())
    return abs(X[k])


def test_one_sided_response_goes_from_triangular_to_sinusoidal(rig, model):
    """Fig. 5.7-5.8: at 10 Hz the piston follows the triangular charge; by 90 Hz it is sinusoidal.

    A triangle has |Q3/Q1| = 1/9; the piston's |X3/X1| is that times |H(3f)/H(f)| of the
    unit's linearisation (an independent computation: Jacobians at rest, one solve per
    frequency) to 0.5 %, and falls with frequency as the unit's dynamics filter the odd
    harmonics.
    """
    from pzh.linear import linear_model

    lm = linear_model(rig, "B-open")
    ratios = []
    for f in (10, 30, 50, 70, 90):
        n = 200
        r = simulate(model, triangular_charge(f, 6.5e-3, cycles=4, points_per_cycle=n))
        x = r.xc_um[-2 * n - 1:-1]  # last two cycles
        ratios.append(_harmonic(x, 6) / _harmonic(x, 2))  # 3rd over 1st harmonic
        H1, H3 = np.abs(np.ravel(lm.freqresp(np.array([f, 3.0 * f]))))
        assert ratios[-1] == pytest.approx(H3 / H1 / 9, rel=5e-3), f
    assert ratios[0] == pytest.approx(1 / 9, rel=0.05)
    assert all(a > b for a, b in zip(ratios, ratios[1:], strict=False))
    assert ratios[-1] < 0.5 * ratios[0]


def test_default_solver_agrees_with_tight_reference(model):
    """The default solver (modal at a fixed valve state) holds x_c, scaled in um, to its
    absolute tolerance against a tight IDAS run: 1e-3 um on a 40 um stroke."""
    d = triangular_charge(50.0, 6.5e-3, cycles=2)
    fast = simulate(model, d)
    ref = simulate(model, d, solver=SolverOptions(rtol=1e-9, atol=1e-9, max_order=5))
    assert fast.method == "modal"
    assert SolverOptions().atol == 1e-3 and np.ptp(ref.xc_um) > 30
    assert np.abs(fast.xc_um - ref.xc_um).max() < SolverOptions().atol


def test_inertia_cutoff_keeps_the_response_and_conserves_volume(rig, model):
    """Dropping the inertance of lumps resonating above 20 kHz changes x_c by < 1 % at 50 Hz,
    and the fluid the now algebraic branches carry is conserved: the unit's mass by hand,
    sum rho_i (rho/rho_i)(p) V over every lump (eq. 3.42's linear law; the chamber lumps'
    V moves with their piston faces), holds to 1e-10 of itself under tight IDAS while
    0.05 % of it moves in and out of the cylinder's side B."""
    from pzh import fluid as fl

    cut = build_model(rig, ModelOptions(inertia_cutoff=20e3))
    assert cut.z.numel() > model.z.numel() + 5  # some branches really became algebraic
    d = triangular_charge(50.0, 6.5e-3, cycles=2)
    full = simulate(model, d, solver=TIGHT).xc_um
    r = simulate(cut, d, solver=TIGHT)
    assert np.abs(full - r.xc_um).max() < 0.01 * np.ptp(full)

    f, net = rig.fluid, cut.network
    assert cut.air_law == "linear"
    p = r.node_pressures()
    x_c, x_p = r.state("x_c"), r.state("x_p")
    face = {"pump": -x_p, "cylinder.A": -x_c, "cylinder.B": x_c}
    total, side_b = np.zeros_like(r.t), np.zeros_like(r.t)
    for node in net.nodes:
        for k, li in enumerate(node.lumps):
            lp = net.lumps[li]
            V = lp.volume + (lp.A * face[node.piston] if node.piston and k == 0 else 0.0)
            B_e = fl.effective_bulk_modulus(lp.air_fraction, f.bulk_modulus,
                                            f.gamma * f.fill_pressure, lp.C_pv)
            m = f.density * fl.density_ratio_linear(p[node.name] - f.fill_pressure, B_e) * V
            total += m
            if node.name.startswith("B/SCB"):
                side_b += m
    assert np.ptp(total) / total[0] < 1e-10
    assert np.ptp(side_b) / total[0] > 5e-4
