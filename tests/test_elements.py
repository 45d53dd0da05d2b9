"""Element formulas against hand calculations and the thesis's printed numbers."""

import math

import pytest

from pzh import fluid as fl
from pzh import stack as st
from pzh.network import lump_table


def test_resistance_is_hagen_poiseuille_for_a_round_pipe():
    mu, L, D = 0.38, 0.15, 1.7526e-3
    hp = 128 * mu * L / (math.pi * D**4)
    assert fl.resistance(mu, L, D, fl.circle_area(D)) == pytest.approx(hp, rel=1e-12)


def test_thesis_mechanical_analogue_of_pipe_b():
    """app. D: Kpb = A Bpb/L, bpb = 8 pi mu (L + D ld), Mpb = rho A L for the 280 mm pipe PB."""
    D, L, ld, mu, rho = 1.7526e-3, 0.280, 90.0, 0.38, 860.1
    A = math.pi * D**2 / 4
    Bf, Bg = 6895 * 220000, 6895 * 1.4 * 100
    x = 0.001 / 100
    Bpb = 1 / (D / (0.7112e-3 * 190e9) + (1 - x) / Bf + x / Bg)
    R = fl.resistance(mu, L, D, A, ld)
    I = fl.inertance(rho, L, A)
    C = fl.capacitance(A, L, fl.effective_bulk_modulus(x, Bf, Bg,
                                                       fl.thin_wall_compliance(D, 0.7112e-3,
                                                                               190e9)))
    ma = fl.mechanical_analogue(R, I, C, A)
    assert ma["k"] == pytest.approx(A * Bpb / L, rel=1e-12)
    assert ma["b"] == pytest.approx(8 * math.pi * mu * (L + D * ld), rel=1e-12)
    assert ma["m"] == pytest.approx(rho * A * L, rel=1e-12)


def test_air_dominates_bulk_modulus():
    """Sec. 3.4, eq. 3.42: 1 % air at 100 psi (B_g = 1.4 x 100 psi, app. D) in 220000 psi oil
    leaves B_f / B_e = (1 - x) + x B_f / B_g = 0.99 + 2200/140 = 16.704: the oil keeps about
    1/17 of its stiffness (13170.27 psi); a wall adds its compliance C_pv to 1/B_e."""
    psi = 6894.757
    Bf = 220000.0 * psi
    Bg = fl.air_bulk_modulus(100 * psi)
    assert Bg == pytest.approx(140 * psi, rel=1e-12)
    B1 = fl.effective_bulk_modulus(0.01, Bf, Bg)
    assert Bf / B1 == pytest.approx(0.99 + 0.01 * 220000 / 140, rel=1e-12)
    assert B1 / psi == pytest.approx(13170.27, abs=0.01)
    C_pv = fl.thin_wall_compliance(1.7526e-3, 0.7112e-3, 190e9)  # D/(t E), eq. 3.39
    assert C_pv == pytest.approx(1.7526e-3 / (0.7112e-3 * 190e9), rel=1e-12)
    B2 = fl.effective_bulk_modulus(0.01, Bf, Bg, C_pv)
    assert 1 / B2 - 1 / B1 == pytest.approx(C_pv, rel=1e-9)


def test_polytropic_law_matches_linear_at_fill_pressure_and_stiffens_with_pressure():
    p_i, Bf = 689475.7, 1.5e9
    lin = fl.effective_bulk_modulus(0.01, Bf, fl.air_bulk_modulus(p_i))
    assert fl.effective_bulk_modulus_polytropic(0.01, p_i, p_i, Bf) == pytest.approx(lin)
    assert fl.effective_bulk_modulus_polytropic(0.01, 10 * p_i, p_i, Bf) > 5 * lin


def test_thick_wall_tends_to_thin_wall_and_exceeds_it_for_thick_pipes():
    """Lame: the hoop stress at the bore, P (b^2+a^2)/(b^2-a^2), exceeds the mean P D/(2t)."""
    D, E = 2e-3, 200e9
    assert fl.thick_wall_compliance(D, 1e-6, E, nu=0.0) == pytest.approx(
        fl.thin_wall_compliance(D, 1e-6, E), rel=2e-3)
    a, b = 1e-3, 1.7e-3
    assert fl.thick_wall_compliance(D, 0.7e-3, E, nu=0.0) == pytest.approx(
        2 / E * (b**2 + a**2) / (b**2 - a**2), rel=1e-12)
    assert fl.thick_wall_compliance(D, 0.7e-3, E, nu=0.0) > fl.thin_wall_compliance(D, 0.7e-3, E)


def test_ld_conversion_uses_thesis_reynolds_number():
    assert fl.ld_from_K(0.5) == pytest.approx(0.5 / (64 / 1800))


def test_stack_charge_law_reproduces_voltage_law():
    """Eq. 2.35 and 2.26 are the same stack: F(Q, x) = k_a (x_o V - x) with V from eq. 2.24."""
    k_a, x_o, C = 37e6, 110e-6 / 150, 39e-6
    Q, x = 4e-3, 30e-6
    F = st.force_from_charge(Q, x, k_a, x_o, C)
    V = st.voltage(Q, F, x_o, C)
    assert st.force_from_voltage(V, x, k_a, x_o) == pytest.approx(F, rel=1e-12)


def test_lump_table_natural_frequencies(rig):
    """A quarter of pipe SPB (150 mm of 1.7526 mm bore, 0.7112 mm steel wall at 190 GPa,
    0.001 % air, a quarter of its 45.625 diameters of bends) by hand in the mechanical
    analogue of app. D: k = A B_e/L with eq. 3.42, m = rho A L, b = 8 pi mu (L + D ld),
    f_n = sqrt(k/m)/(2 pi), zeta = b/(2 sqrt(k m))."""
    psi = 6894.757293168
    D, L, ld, mu, rho, x = 1.7526e-3, 0.150 / 4, 45.625 / 4, 0.38, 860.1, 1e-5
    A = math.pi * D**2 / 4
    B_e = 1 / ((1 - x) / (220000 * psi) + x / (1.4 * 100 * psi) + D / (0.7112e-3 * 190e9))
    k, m, b = A * B_e / L, rho * A * L, 8 * math.pi * mu * (L + D * ld)
    df = lump_table(rig)
    row = df[df.lump == "B/SPB[1/4]"].iloc[0]
    assert row.l_mm == pytest.approx(37.5, rel=1e-12) and row.ld == pytest.approx(ld)
    assert row.Be_psi == pytest.approx(B_e / psi, rel=1e-9)
    assert row.k_N_um == pytest.approx(k * 1e-6, rel=1e-9)
    assert row.m_g == pytest.approx(m * 1e3, rel=1e-9)
    assert row.b_kg_s == pytest.approx(b, rel=1e-9)
    assert row.fn_Hz == pytest.approx(math.sqrt(k / m) / (2 * math.pi), rel=1e-9)
    assert row.zeta == pytest.approx(b / (2 * math.sqrt(k * m)), rel=1e-9)
    assert set(df.role) == {"line", "valve A", "valve B", "with piston"}
