"""Frequency-dependent laminar friction in lines (fluid.line_friction = "unsteady").

Reference: the exact series impedance of fully developed laminar flow oscillating in a round
pipe (Womersley's profile, Bessel functions), its analytic limits, and the exact distributed
line built from it; the model's five-state exponential sum is judged against them.
"""

import math

import numpy as np
import pytest

from pzh import fluid as fl
from pzh.linear import line_input_impedance, line_rig, linearize
from pzh.model import build_model
from pzh.rig import RigError, load_rig


def test_exact_impedance_has_the_laminar_limits():
    """Low frequency: R_0 + (4/3) rho s / A (eq. 3.53's 4/3). High frequency: the inertance
    rho/A and a boundary-layer resistance sqrt(w r^2/nu)/(4 sqrt 2) + 1/2 times R_0."""
    lo = fl.womersley_impedance_ratio(1e-4j)
    assert lo.real == pytest.approx(1.0, abs=1e-8)
    assert lo.imag / 1e-4 == pytest.approx(1 / 8 + 1 / 24, rel=1e-5)  # sigma/8 is rho s/A
    w = 1e6
    hi = fl.womersley_impedance_ratio(1j * w)
    assert hi.real == pytest.approx(math.sqrt(w) / (4 * math.sqrt(2)) + 0.5, rel=2e-3)
    assert hi.imag / w == pytest.approx(1 / 8, rel=2e-3)


def test_five_terms_follow_the_exact_impedance_within_one_percent():
    w = np.logspace(-2, 4, 300)
    exact = fl.womersley_impedance_ratio(1j * w)
    approx = fl.unsteady_friction_ratio(1j * w)
    assert np.abs(approx.real / exact.real - 1).max() < 0.01
    assert np.abs(approx.imag / exact.imag - 1).max() < 0.01
    assert approx.real[-1] > 15  # and it is not the steady R_0 in disguise
    # steady flow is untouched and the low-frequency inertance is the 4/3 one
    assert fl.unsteady_friction_ratio(0j) == 1.0
    n, c = np.array(fl.UNSTEADY_FRICTION_TERMS).T
    assert (c / n).sum() == pytest.approx(1 / 24, rel=0.01)


def test_line_with_unsteady_friction_converges_to_the_exact_laminar_line():
    """A dead-ended 1.75 mm x 1 m line (the thesis's pipes) flow-driven at its closed end: the
    model's input impedance approaches the exact distributed line with Womersley's impedance
    as the lumps are doubled, while the steady model stays 60-140 % away from it."""
    D, L, mu, rho, B = 1.7526e-3, 1.0, 0.03, 860.0, 1.5e9
    A = math.pi * D**2 / 4
    R, I, C = 128 * mu / (math.pi * D**4), rho / A, A / B
    f1 = 1 / (2 * L * math.sqrt(I * C))
    f = np.array([0.25, 1.25, 2.25]) * f1
    sigma = 2j * np.pi * f * (D / 2) ** 2 * rho / mu
    exact = line_input_impedance(f, R, I, C, L, series=R * fl.womersley_impedance_ratio(sigma))

    def error(n: int, friction: str) -> np.ndarray:
        m = build_model(line_rig(D, L, n, mu, rho, B, line_friction=friction))
        inlet = next(x for x in m.x_names if x.startswith("p:"))[2:]
        Z = np.ravel(linearize(m, "none", f"flow:{inlet}", [f"p:{inlet}"]).freqresp(f)) * 1e6
        return np.abs(Z - exact) / np.abs(exact)

    e40, e80 = error(40, "unsteady"), error(80, "unsteady")
    assert np.all(e80 < 0.7 * e40)
    assert e80[0] < 0.015 and e80[1] < 0.07
    assert error(80, "steady")[1] > 0.5


def test_a_rig_file_can_start_from_another(tmp_path):
    (tmp_path / "one.toml").write_text('base = "nasser2000-double-ended"\nname = "one"\n'
                                       '[fluid]\nline_friction = "unsteady"\n'
                                       'viscosity = "0.03 Pa*s"\n')
    (tmp_path / "two.toml").write_text('base = "one.toml"\nname = "two"\n')
    two = load_rig(tmp_path / "two.toml")
    ref = load_rig(overrides={"fluid.line_friction": "unsteady", "fluid.viscosity": "0.03 Pa*s"})
    assert two.fluid == ref.fluid and two.paths == ref.paths and two.name == "two"
    (tmp_path / "loop.toml").write_text('base = "loop.toml"\nname = "loop"\n')
    with pytest.raises(RigError, match="starts from this file again"):
        load_rig(tmp_path / "loop.toml")
    (tmp_path / "bad.toml").write_text('base = "nope"\nname = "bad"\n')
    with pytest.raises(RigError, match="bad.toml: base: unknown rig 'nope'"):
        load_rig(tmp_path / "bad.toml")


def test_unsteady_friction_and_the_inertance_correction_are_one_or_the_other():
    with pytest.raises(RigError, match="remove inertance_correction_frequency"):
        load_rig(overrides={"fluid.line_friction": "unsteady",
                            "fluid.inertance_correction_frequency": "50 Hz"})
