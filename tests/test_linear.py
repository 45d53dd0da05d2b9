"""Linear analysis: exact Jacobians at rest, poles, frequency responses, convergence."""

import math

import numpy as np
import pytest

from pzh.drives import sampled
from pzh.linear import (
    bode_summary,
    chain_convergence,
    first_converged,
    line_convergence,
    line_input_impedance,
    linear_model,
    linearize,
    lumped_line_input_impedance,
    rig_convergence,
)
from pzh.model import ModelOptions, build_model
from pzh.simulate import TIGHT, simulate


def test_thesis_chain_converges_after_11_lumps():
    """Sec. 3.6.3, fig. 3.13-3.14: 'After the 11th lump, the percent change ... is less than 1%'."""
    rows = chain_convergence(20)
    assert first_converged(rows) == 11
    f = [r["slowest_pole_hz"] for r in rows]
    assert all(a < b for a, b in zip(f, f[1:], strict=False))  # rises towards convergence
    # one lump: m x'' + b x' + (k_o + k_in) x = k_in x_in, overdamped; slow root by hand
    a, w2 = 48.9 / 8.74e-3, (1.26e4 + 1e4) / 8.74e-3
    slow = (a - math.sqrt(a * a - 4 * w2)) / 2
    assert f[0] == pytest.approx(slow / (2 * math.pi), rel=1e-9)
    assert 80 < f[0] < 82  # the bottom of fig. 3.13's axis
    assert 50 < rows[1]["change_pct"] < 60  # the top of fig. 3.14


@pytest.mark.parametrize("freq", [10.0, 50.0, 90.0])
def test_linearisation_matches_small_amplitude_simulation(rig, freq):
    """The fundamental by FFT over whole cycles, against the linearisation: to 0.05 % in
    amplitude and 0.05 degree in phase. The drive is linear between its 64 samples a cycle,
    which scales its fundamental by sinc^2(pi/64) (1 - 8e-4) against the sampled sine that
    the FFT of the charge sees, in phase (a symmetric kernel)."""
    m = build_model(rig, ModelOptions(air_law="linear"))
    lm = linearize(m, "B-open", "charge")
    n, cycles = 64, 12
    t = np.arange(cycles * n + 1) / (n * freq)
    q = 0.05e-3 * np.sin(2 * np.pi * freq * t)  # 0.05 mC: small signal
    r = simulate(m, sampled(t, q, "charge"), valves="one-sided-B", solver=TIGHT)
    keep = slice((cycles - 6) * n, cycles * n)  # the last 6 cycles, transient gone
    X = np.fft.rfft(r.xc_um[keep])[6]
    Q = np.fft.rfft(r["charge_mC"][keep])[6]
    H_sim = X / Q
    H_lin = lm.freqresp(np.array([freq]))[0] * np.sinc(1 / n) ** 2  # np.sinc(x): sin(pi x)/(pi x)
    assert abs(H_sim) == pytest.approx(abs(H_lin), rel=5e-4)
    assert abs(np.degrees(np.angle(H_sim / H_lin))) < 0.05


def test_flow_driven_line_is_the_lumped_formula_and_converges_to_telegraph():
    """pzh's lumped line (network -> DAE -> Jacobian) equals the recurrence for n lumps to
    machine precision, and its resonances converge to the exact k c / 2L at second order."""
    from pzh.linear import line_rig

    D, L, mu, rho, B = 4e-3, 1.0, 0.03, 860.0, 1.5e9
    A = math.pi * D**2 / 4
    R, I, C = 128 * mu / (math.pi * D**4), rho / A, A / B
    f = np.linspace(50, 6000, 50)
    m = build_model(line_rig(D, L, 12, mu, rho, B))
    inlet = next(x for x in m.x_names if x.startswith("p:"))[2:]
    lm = linearize(m, "none", f"flow:{inlet}", [f"p:{inlet}"])
    Z = lm.freqresp(f) * 1e6
    Zl = lumped_line_input_impedance(f, R, I, C, L, 12)
    assert np.abs(Z - Zl).max() < 1e-10 * np.abs(Zl).max()
    rows = line_convergence(D, L, mu, rho, B, lumps=(10, 20, 40))
    e1 = [r["res1_err_pct"] for r in rows]
    assert e1[0] / e1[1] == pytest.approx(4, rel=0.05) and e1[1] / e1[2] == pytest.approx(4,
                                                                                          rel=0.05)
    assert rows[-1]["res5_err_pct"] < 1.0
    # the impedance at a quarter of the first resonance converges too (first order)
    z = [r["Z_err_pct_at_0.25f1"] for r in rows]
    assert z[2] < z[1] < z[0] < 5
    # sanity of the reference: a lossless line's impedance is that of a closed tube
    Z0 = line_input_impedance(np.array([100.0]), 0.0, I, C, L)
    k = 2 * math.pi * 100 / math.sqrt(B / rho)
    assert Z0[0] == pytest.approx(-1j * math.sqrt(I / C) / math.tan(k * L), rel=1e-9)


def test_models_a_and_b_are_alike_at_low_frequency(rig):
    """Fig. 5.28: the symmetric cylinder makes A-open and B-open responses nearly equal."""
    f = np.logspace(0, 2, 30)
    Hb = linear_model(rig, "B-open").freqresp(f)
    Ha = linear_model(rig, "A-open").freqresp(f)
    assert np.abs(np.abs(Ha) - np.abs(Hb)).max() < 0.05 * np.abs(Hb).max()
    assert np.real(Ha[0]) < 0 < np.real(Hb[0])  # opposite directions


def test_air_softens_the_unit(rig):
    """Fig. 5.63: air first cuts the high frequencies, then ever lower ones; at 5 Hz, 5 %
    air lowers the magnitude and adds phase lag. (The static gain rises slightly: the softer
    fluid lets the stack stroke further, and the piston gets the low side's volume share.)"""
    from pzh.rig import load_rig

    f = np.logspace(0, 3, 120)
    H = []
    for air in (1e-5, 0.01, 0.05):
        r = load_rig(overrides={"fluid.air_fraction": air})
        H.append(linear_model(r, "B-open").freqresp(f))
    bw = [bode_summary(f, h).bandwidth_hz for h in H]
    assert bw[0] > 5 * bw[1] > 5 * bw[2]
    k50 = int(np.argmin(np.abs(f - 50)))
    assert abs(H[0][k50]) > abs(H[1][k50]) > abs(H[2][k50])
    k5 = int(np.argmin(np.abs(f - 5)))
    assert abs(H[2][k5]) < abs(H[0][k5])
    assert np.angle(H[2][k5]) < np.angle(H[0][k5]) - np.radians(10)


def test_current_and_charge_inputs_agree(rig):
    f = np.array([5.0, 40.0, 200.0])
    Hq = linear_model(rig, "B-open", "charge").freqresp(f)
    Hi = linear_model(rig, "B-open", "current").freqresp(f)  # um per A
    # charge [mC] = current [A] / (j w) * 1e3
    assert Hi == pytest.approx(Hq * 1e3 / (2j * np.pi * f), rel=1e-8)


def test_voltage_input_dc_gain_against_charge(rig):
    """Static, eq. 2.24-2.37: against a load of stiffness k_L the stack strokes
    x = k_a x_o V / (k_a + k_L) under voltage and x = F1 Q / (F2 + k_L) under charge, so the
    DC gains differ by (k_a C_pzt + C_blkd k_L) / (k_a + k_L): C_pzt for a free stack,
    C_blkd for a blocked one. With B open and A closed the piston balances the two sides'
    pressures, so the pump sees all the unit's fluid: k_L is the rod in series with
    A_p^2 / sum(V / B_e) over every segment (eq. 3.42), which gives 0.960 C_pzt."""
    f, s = rig.fluid, rig.stack
    B_g = f.gamma * f.fill_pressure
    C_fluid, A_p = 0.0, None
    for path in rig.paths:
        for comp in path.components:
            for seg in comp.segments:
                x = seg.air_fraction if seg.air_fraction is not None else f.air_fraction
                C_pv = seg.D / (seg.wall.thickness * seg.wall.modulus) if seg.wall else 0.0
                C_fluid += seg.area * seg.L * ((1 - x) / f.bulk_modulus + x / B_g + C_pv)
                A_p = seg.area if A_p is None else A_p  # the pumping chamber's face
    assert A_p == pytest.approx(math.pi * 15.875e-3**2 / 4)
    k_L = 1 / (1 / rig.mechanics.rod_stiffness + C_fluid / A_p**2)
    k_a, C_pzt = s.stiffness, s.capacitance
    x_o = s.free_stroke / s.rated_voltage
    C_blkd = C_pzt - k_a * x_o**2
    ratio = (k_a * C_pzt + C_blkd * k_L) / (k_a + k_L)  # [F]
    assert ratio / C_pzt == pytest.approx(0.960, abs=1e-3)
    f_hz = np.array([0.01])
    Hv = linear_model(rig, "B-open", "voltage").freqresp(f_hz)[0]  # um/V
    Hq = linear_model(rig, "B-open", "charge").freqresp(f_hz)[0]  # um/mC
    assert abs(Hv / Hq) == pytest.approx(ratio * 1e3, rel=1e-6)  # mC/V
    assert abs(np.angle(Hv / Hq)) < 1e-4  # 0.01 Hz is static: both gains in phase


def test_control_export(rig):
    lm = linear_model(rig, "B-open")
    sys = lm.to_control()
    H = lm.freqresp(np.array([20.0]))[0]
    Hc = sys(2j * np.pi * 20.0)
    assert complex(np.asarray(Hc).ravel()[0]) == pytest.approx(H, rel=1e-8)


def test_rig_convergence_shows_decreasing_change(rig):
    """Multiplying the lump count of every segment but the two valve seats (34 of the 36
    lumps) adds a pressure and a flow state per new lump, 2 x 34 per factor step; the
    response changes less with every step (more than halving from x1-x2 to x2-x3, where a
    first-order convergence in 1/N gives a third) and the slowest pole settles likewise."""
    rows = rig_convergence(rig, factors=(1, 2, 3), band_hz=200.0)
    lumps = [s.lumps for p in rig.paths for c in p.components for s in c.segments
             if s.valve is None]
    assert sum(lumps) == 34
    assert [r["states"] - rows[0]["states"] for r in rows] == [0, 2 * 34, 4 * 34]
    c12, c23 = rows[0]["response_change_pct"], rows[1]["response_change_pct"]
    assert 0 < c23 < 0.5 * c12 and c12 < 0.1  # per cent of the DC gain, up to 200 Hz
    f = [r["slowest_poles_hz"][0] for r in rows]
    assert 0 < abs(f[2] - f[1]) < 0.5 * abs(f[1] - f[0]) < 0.5
