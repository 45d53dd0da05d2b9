"""Pumping through every valve mode with one state: the DAE against the two-stage method, the
thesis's observations, timing and its exact derivative."""

import os

import numpy as np
import pytest

from pzh.drives import triangular_charge
from pzh.metrics import displacement_per_cycle, return_per_cycle
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.sensitivity import final_output_gradient
from pzh.simulate import TIGHT, SolverOptions, simulate
from pzh.twostage import simulate_two_stage
from pzh.valves import PatternError

FULL = os.environ.get("PZH_FULL") == "1"


@pytest.fixture(scope="module")
def pump_model(rig):
    return build_model(rig, ModelOptions(pumping=True))


@pytest.mark.parametrize("freq", [1.0, 3.0])
def test_dae_matches_two_stage_with_instant_valves(rig, freq):
    """Instant valves, no overlap, linear air law, fixed volumes: each stage starts near an
    equilibrium, so the thesis's zero initial conditions nearly hold and both methods agree
    to 1 % per cycle (0.2 % at 1 Hz, 0.6 % at 3 Hz: the faster the cycle, the less the
    unit settles before a valve switches)."""
    m = build_model(rig, ModelOptions(air_law="linear", volumes="fixed"))
    d = triangular_charge(freq, 6.5e-3, cycles=3)
    dae = simulate(m, d, valves="onset50", transition_time=0.0)
    base = simulate_two_stage(m, d, "onset50", transition_time=0.0)
    dx = displacement_per_cycle(dae.t, dae.xc_um, freq)
    dxb = displacement_per_cycle(base.t, base.xc_um, freq)
    assert dxb[-1] > 50  # it really pumps, tens of micrometres per cycle
    assert dx[-1] == pytest.approx(dxb[-1], rel=0.01)


def test_onset50_shows_a_return_that_the_baseline_cannot(pump_model):
    d = triangular_charge(5.0, 6.5e-3, cycles=3)
    dae = simulate(pump_model, d, valves="onset50")
    base = simulate_two_stage(pump_model, d, "onset50")
    ret = return_per_cycle(dae.t, dae.xc_um, 5.0, +1)
    assert ret[-1] > 1.0
    assert np.all(return_per_cycle(base.t, base.xc_um, 5.0, +1) == 0.0)
    assert any(m == "overlap" for _, _, m in dae.modes)


def test_no_switch_is_missed(pump_model):
    """The openings seen by the DAE follow the command windows at every sample, and every
    mode of offset25 at 3 Hz appears, in order, once per cycle."""
    f, t_tr = 3.0, 0.05
    d = triangular_charge(f, 6.5e-3, cycles=2)
    r = simulate(pump_model, d, valves="offset25", transition_time=t_tr)
    T = 1 / f

    def opening(t, a, b):  # independent formula: one window per period, full ramps
        s = np.zeros_like(t)
        for k in range(0, 3):  # the valves start closed at t = 0
            t_open, t_close = (k + a) * T, (k + b) * T
            up = np.clip((t - t_open) / t_tr, 0, 1)
            down = np.where(t < t_close, 1.0, np.clip(1 - (t - t_close) / t_tr, 0, 1))
            s = np.maximum(s, np.minimum(up, down))
        return s

    assert np.abs(r["s_B"] - opening(r.t, 0.2, 0.45)).max() < 1e-9
    assert np.abs(r["s_A"] - opening(r.t, 0.7, 0.95)).max() < 1e-9
    seq = [m for _, _, m in r.modes]
    cycle = ["both closed", "B opening", "B open", "B closing", "both closed", "A opening",
             "A open", "A closing"]
    assert seq[:8] == cycle
    assert seq.count("B open") == 2 and seq.count("A open") == 2
    # a closed valve passes only its leakage
    closed_A = r["s_A"] == 0
    q_open = np.abs(r["q_valve_B_cm3_s"]).max()
    assert np.abs(r["q_valve_A_cm3_s"][closed_A]).max() < 1e-4 * q_open


def test_volume_is_conserved_across_switches(rig):
    m = build_model(rig, ModelOptions(air_law="linear", volumes="fixed"))
    d = triangular_charge(5.0, 6.5e-3, cycles=2)
    r = simulate(m, d, valves="onset50", solver=TIGHT)
    f = rig.fluid
    C = []
    for node in m.network.nodes:
        C.append(sum(m.network.lumps[i].volume * ((1 - m.network.lumps[i].air_fraction)
                                                  / f.bulk_modulus
                                                  + m.network.lumps[i].air_fraction
                                                  / (1.4 * f.fill_pressure)
                                                  + m.network.lumps[i].C_pv)
                     for i in node.lumps))
    nq = sum(1 for n in m.x_names if n.startswith("q:"))
    comp = np.array(C) @ (r.x[nq:nq + len(C)] * 1e6)
    net = m.network
    swept = (net.piston_area("pump") * r.state("x_p")
             + (net.piston_area("cylinder.A") - net.piston_area("cylinder.B")) * r.state("x_c"))
    assert np.abs(comp - swept).max() < 1e-6 * np.abs(swept).max()


def test_leakage_does_not_change_the_result(pump_model):
    """docs/model.md, Valves: the default leakage 1e-6 G_open is a numerical device, not physics."""
    d = triangular_charge(3.0, 6.5e-3, cycles=2)
    so = SolverOptions(rtol=1e-7, atol=1e-7)
    a = simulate(pump_model, d, valves="offset25", solver=so).xc_um
    b = simulate(pump_model, d, valves="offset25", params={"valves.leakage": 0.0}, solver=so)
    assert np.abs(a - b.xc_um).max() < 5e-4 * np.ptp(a)


def test_single_ended_ba_slows_down_and_ab_barely_moves():
    """Fig. 5.16 and sec. 5.4.2: the bore side grows faster than the annulus side shrinks."""
    rig = load_rig("nasser2000-single-ended")
    m = build_model(rig, ModelOptions(pumping=True))
    d = triangular_charge(3.0, 6.5e-3, cycles=4)
    ba = displacement_per_cycle(*(lambda r: (r.t, r.xc_um))(simulate(m, d, "onset50")), 3.0)
    ab = displacement_per_cycle(*(lambda r: (r.t, r.xc_um))(simulate(m, d, "onset50-AB")), 3.0)
    assert np.all(np.diff(ba) < 0) and ba[-1] < 0.6 * ba[0]
    assert np.all(np.abs(ab[1:]) < 0.05 * ba[0])


def test_impossible_timing_fails_before_simulating(pump_model):
    d = triangular_charge(9.0, 6.5e-3, cycles=1)
    with pytest.raises(PatternError, match="longer than half a period"):
        simulate(pump_model, d, valves="onset50", transition_time=0.06)


@pytest.mark.slow
def test_transition_time_derivative_matches_central_differences(rig):
    """Exact d x_c(3 cycles) / d t_tr against central differences, to 1e-5 relative.

    CI runs it on the model with quasi-static short lumps (ModelOptions.inertia_cutoff,
    10x cheaper); PZH_FULL=1 runs it on the full model (about 3 minutes)."""
    m = build_model(rig, ModelOptions(pumping=True, inertia_cutoff=None if FULL else 5e3))
    so = SolverOptions(rtol=1e-9, atol=1e-9, max_order=5)
    d = triangular_charge(5.0, 6.5e-3, cycles=3, points_per_cycle=40)
    x, g = final_output_gradient(m, d, "onset50", wrt=["valves.transition_time"], solver=so)
    h = 0.05 * 1e-3
    xp = simulate(m, d, "onset50", solver=so, transition_time=0.05 + h).xc_um[-1]
    xm = simulate(m, d, "onset50", solver=so, transition_time=0.05 - h).xc_um[-1]
    fd = (xp - xm) / (2 * h)
    assert abs(g["valves.transition_time"]) > 100  # um/s: the timing matters
    assert g["valves.transition_time"] == pytest.approx(fd, rel=1e-5)
