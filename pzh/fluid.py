"""Element formulas of a fluid lump (Nasser 2000, chapter 3).

Each function is one formula, with the thesis's equation number. They take plain floats or
CasADi symbols alike (only arithmetic and ``**`` are used), so the same formula serves the
`pzh rig show` table and the symbolic DAE in :mod:`pzh.model`.

Conventions: SI units throughout; pressures absolute; a lump of length ``l`` is a branch
(resistance ``R``, inertance ``I``) followed by a node (capacitance ``C``).
"""

from __future__ import annotations

import math
from typing import Any

Num = Any  # float or casadi.SX/MX: the formulas only use arithmetic

RE_REF_THESIS = 1800.0
"""Reynolds number the thesis uses to turn loss factors into equivalent lengths (app. D)."""


def circle_area(D: float) -> float:
    r"""Flow area of a round bore, :math:`A = \pi D^2/4` [m^2].

    >>> round(circle_area(1.7526e-3) * 1e6, 4)
    2.4124
    """
    return math.pi * D**2 / 4.0


def annulus_area(D: float, D_inner: float) -> float:
    r"""Flow area of an annulus (cylinder side with a rod), :math:`A = \pi (D^2-d^2)/4` [m^2].

    >>> round(annulus_area(19.05e-3, 6.35e-3) * 1e6, 2)
    253.35
    """
    return math.pi * (D**2 - D_inner**2) / 4.0


def laminar_friction_factor(re: float) -> float:
    r"""Darcy friction factor of laminar pipe flow, :math:`f = 64/Re` (app. D, ``f=64/reb``).

    >>> laminar_friction_factor(1800.0)
    0.035555555555555556
    """
    return 64.0 / re


def ld_from_K(K: float, re_ref: float = RE_REF_THESIS) -> float:
    r"""Equivalent length ratio of a minor loss, :math:`(l/d)_{eq} = K/f`, :math:`f=64/Re_{ref}`.

    The thesis (app. D) converts every loss factor ``K`` this way with ``Re_ref = 1800``.

    >>> round(ld_from_K(0.325), 4)
    9.1406
    """
    return K / laminar_friction_factor(re_ref)


def resistance(mu: Num, length: float, D: float, A: float, ld: Num = 0.0) -> Num:
    r"""Laminar resistance of a lump, :math:`R = 8\pi\mu (l + D\,(l/d)_{eq}) / A^2` [Pa s/m^3].

    Eq. 3.74 with :math:`R = b/A^2` and the minor losses added as an equivalent length
    (``bpa = 8*pi*viscosity*(Lpa + Dpa*ld_eq)`` in app. D). For a round pipe without
    losses it is Hagen-Poiseuille, :math:`128\mu l/(\pi D^4)`.

    Parameters: ``mu`` dynamic viscosity [Pa s]; ``length`` of the lump [m]; ``D`` internal
    diameter [m]; ``A`` flow area [m^2]; ``ld`` equivalent length ratio of the lump's minor
    losses [-].

    >>> D = 1e-3; A = circle_area(D)
    >>> round(resistance(0.1, 0.2, D, A) / (128 * 0.1 * 0.2 / (math.pi * D**4)), 12)
    1.0
    """
    return 8.0 * math.pi * mu * (length + D * ld) / A**2


def inertance(rho: Num, length: float, A: float, kappa: Num = 1.0) -> Num:
    r"""Fluid inertance of a lump, :math:`I = \kappa \rho l / A` [kg/m^4] (eq. 3.30, 3.76).

    ``kappa = 1`` as in the thesis code; ``kappa = 4/3`` is the steady-laminar correction of
    eq. 3.53 (see :func:`inertance_factor`).

    >>> round(inertance(860.1, 0.15, circle_area(1.7526e-3)) / 1e6, 3)
    53.479
    """
    return kappa * rho * length / A


def critical_frequency(mu: float, rho: float, radius: float) -> float:
    r"""Frequency below which the 4/3 inertance correction applies, :math:`f_c=25\mu/(\pi\rho R^2)`.

    Eq. 3.54 (after Doebelin 1972) [Hz].

    >>> round(critical_frequency(0.38, 860.1, 0.87630e-3))
    4578
    """
    return 25.0 * mu / (math.pi * rho * radius**2)


def inertance_factor(frequency: float, mu: float, rho: float, D: float) -> float:
    """Inertance multiplier: 4/3 below the critical frequency of eq. 3.54, else 1 (eq. 3.53).

    >>> inertance_factor(50.0, 0.38, 860.1, 1.7526e-3)
    1.3333333333333333
    """
    return 4.0 / 3.0 if frequency < critical_frequency(mu, rho, D / 2.0) else 1.0


UNSTEADY_FRICTION_TERMS: tuple[tuple[float, float], ...] = (
    (25.0, 0.52375), (111.8034, 1.28261), (500.0, 2.64903), (2236.068, 5.43967),
    (10000.0, 14.70275),
)
"""``(n_i, c_i)`` of :func:`unsteady_friction_ratio`: rates log-spaced from 25 to 1e4 in
dimensionless frequency ``s r^2/nu``, weights fitted (non-negative least squares, real and
imaginary parts each relative to the exact one) to :func:`womersley_impedance_ratio` on
``|s| r^2/nu`` in [0.01, 1e4]; both parts within 1 % there (tests/test_friction.py). Above
1e4 the approximation's resistance stays near 26 R_0 while the exact one grows like the
square root of the frequency."""


def womersley_impedance_ratio(sigma: complex | Any) -> complex | Any:
    r"""Series impedance per length of a round pipe over its steady laminar resistance, exact.

    Fully developed laminar flow oscillating in a pipe of radius ``r`` (Womersley's velocity
    profile): :math:`Z(s)/R_0 = (\sigma/8)/(1 - 2 I_1(\sqrt\sigma)/(\sqrt\sigma
    I_0(\sqrt\sigma)))`, :math:`\sigma = s r^2/\nu`, :math:`R_0 = 8\mu/(\pi r^4)` per
    length. Its low-frequency limit is :math:`R_0 + \tfrac43 \rho s/A` (eq. 3.53's 4/3);
    at high frequency the resistance grows like :math:`\sqrt\sigma` (the viscous boundary
    layer) and the inertance tends to :math:`\rho/A` (eq. 3.53's 1).

    >>> z = womersley_impedance_ratio(1e-3j)
    >>> round(float(z.real), 6), round(float(z.imag) / 1e-3, 4)
    (1.0, 0.1667)
    """
    import numpy as np
    from scipy.special import ive

    b = np.sqrt(sigma)
    return (sigma / 8.0) / (1.0 - 2.0 * ive(1, b) / (b * ive(0, b)))


def unsteady_friction_ratio(sigma: complex | Any) -> complex | Any:
    r"""The model's frequency-dependent friction, :math:`Z/R_0 = 1 + \sigma/8 + \sum_i c_i
    \sigma/(\sigma + n_i)` (an exponential sum for Zielke's weighting function).

    Each term is one state per branch in :mod:`pzh.model` (``fluid.line_friction =
    "unsteady"``): the branch flow low-pass filtered at the rate :math:`n_i \nu/r^2`, its
    difference from the flow adding :math:`c_i R_0 l (q - y_i)` to the pressure drop. At
    steady flow the terms vanish; their low-frequency sum is the 4/3 of the inertance.

    >>> bool(abs(unsteady_friction_ratio(300j) / womersley_impedance_ratio(300j) - 1) < 0.01)
    True
    """
    return 1.0 + sigma / 8.0 + sum(c * sigma / (sigma + n) for n, c in UNSTEADY_FRICTION_TERMS)


def thin_wall_compliance(D: float, t: float, E: float) -> float:
    r"""Volumetric compliance of a thin-walled pipe, :math:`C_{pv} = D/(t E)` [1/Pa].

    As the thesis code uses it (``Dpa/(tpa*Epa)`` in app. D) and as it follows from the hoop
    stress of eq. 3.38: :math:`\Delta V/V = 2\,\varepsilon_t = P D/(t E)`. Eq. 3.39 as printed
    has :math:`D/(2tE)`, which is the hoop strain alone (the area grows with twice the radial
    strain); pzh follows the code and the mechanics. Valid for ``t <= 0.05 D``; the thesis
    applies it to its steel pipes (``t = 0.41 D``) anyway.

    >>> round(thin_wall_compliance(1.7526e-3, 0.7112e-3, 190e9) * 1e12, 3)
    12.97
    """
    return D / (t * E)


def thick_wall_compliance(D: float, t: float, E: float, nu: float = 0.3) -> float:
    r"""Volumetric compliance of a thick-walled open-ended pipe (Lame), [1/Pa].

    :math:`C_{pv} = \frac{2}{E}\left(\frac{b^2+a^2}{b^2-a^2} + \nu\right)`, ``a = D/2``,
    ``b = D/2 + t``. Eq. 3.37 starts from the same Lame stress (eq. 3.36) but keeps only the
    hoop strain; this form counts both radii of the area and Poisson's ratio, and tends to
    :func:`thin_wall_compliance` as ``t/D -> 0``.

    >>> thin = thin_wall_compliance(1e-3, 1e-6, 200e9)
    >>> round(thick_wall_compliance(1e-3, 1e-6, 200e9) / thin, 3)
    1.002
    """
    a2 = (D / 2.0) ** 2
    b2 = (D / 2.0 + t) ** 2
    return 2.0 / E * ((b2 + a2) / (b2 - a2) + nu)


def air_bulk_modulus(p: Num, gamma: float = 1.4) -> Num:
    r"""Bulk modulus of entrained air under polytropic compression, :math:`B_g = \gamma p`.

    The thesis evaluates it once at the fill pressure (app. D: ``Bg = 6895*1.4*Pi``).

    >>> round(air_bulk_modulus(689475.7) / 1e6, 4)
    0.9653
    """
    return gamma * p


def effective_bulk_modulus(x: Num, B_f: Num, B_g: Num, C_pv: Num = 0.0) -> Num:
    r"""Effective bulk modulus of oil, air and wall, eq. 3.42 [Pa].

    :math:`B_e = \left[(1-x)/B_f + x/B_g + C_{pv}\right]^{-1}`, ``x`` the volume fraction of
    entrained air at the fill pressure (the thesis's ``pair/100``).

    >>> Bf = 220000 * 6895.0; Bg = 1.4 * 100 * 6895.0
    >>> round(effective_bulk_modulus(1e-5, Bf, Bg) / 6895.0)
    216598
    """
    return 1.0 / ((1.0 - x) / B_f + x / B_g + C_pv)


def polytropic_air_compliance(x: Num, p: Num, p_i: float, gamma: float = 1.4) -> Num:
    r"""Compliance per unit mixture volume of air that follows :math:`p V^\gamma = const`, [1/Pa].

    :math:`x\,(p_i/p)^{1/\gamma} / (\gamma p)`: the air's volume at ``p`` is
    :math:`x (p_i/p)^{1/\gamma}` of the lump's volume, and its compliance is that over
    :math:`\gamma p`. At ``p = p_i`` it equals ``x/B_g`` of eq. 3.42. Use a positive ``p``
    (see :func:`positive_pressure`).

    >>> p_i = 689475.7
    >>> round(polytropic_air_compliance(0.01, p_i, p_i) * air_bulk_modulus(p_i), 12)
    0.01
    """
    return x * (p_i / p) ** (1.0 / gamma) / (gamma * p)


def effective_bulk_modulus_polytropic(
    x: Num, p: Num, p_i: float, B_f: Num, C_pv: Num = 0.0, gamma: float = 1.4
) -> Num:
    """Eq. 3.42 with the air term replaced by :func:`polytropic_air_compliance` [Pa]."""
    return 1.0 / ((1.0 - x) / B_f + polytropic_air_compliance(x, p, p_i, gamma) + C_pv)


def density_ratio_linear(p_rel: Num, B_e: Num) -> Num:
    r"""Mixture density over its fill-state density under the linear air law, :math:`\rho/\rho_i
    = 1 + (p - p_i)/B_e` [-] (eq. 3.42 as a constant :math:`\rho_i\,dp/d\rho`).

    The equation of state that the linear law implies: :math:`d\rho/dp = \rho_i/B_e` with
    eq. 3.42's :math:`B_e` (oil, air at :math:`B_g = \gamma p_i`, and the wall, whose
    expansion counts as density: the ratio is of the fluid mass a rigid lump of the same
    volume would hold). ``p_rel`` is :math:`p - p_i` [Pa].

    >>> density_ratio_linear(1e6, 1.5e9)  # 1 MPa above the fill pressure
    1.0006666666666666
    """
    return 1.0 + p_rel / B_e


def density_ratio_polytropic(
    x: Num, p: Num, p_i: float, B_f: Num, C_pv: Num = 0.0, gamma: float = 1.4,
    p_air: Num | None = None,
) -> Num:
    r"""Mixture density over its fill-state density under the polytropic air law [-].

    :math:`\rho/\rho_i = 1 + ((1-x)/B_f + C_{pv})(p - p_i) + x\,(1 - (p_i/p)^{1/\gamma})`,
    the integral from :math:`p_i` of :func:`effective_bulk_modulus_polytropic`'s compliance,
    so that :math:`\rho_i\,dp/d\rho` is that bulk modulus at every pressure (eq. 3.42 with
    the polytropic air term). ``p_air`` is the pressure the air term sees (the floored one,
    :func:`positive_pressure`; ``p`` by default).

    >>> p_i = 689475.7
    >>> density_ratio_polytropic(0.01, p_i, p_i, 1.5e9)
    1.0
    >>> round(density_ratio_polytropic(0.01, 2 * p_i, p_i, 1.5e9), 6)  # air to 2^(-1/1.4)
    1.00436
    """
    pa = p if p_air is None else p_air
    return (1.0 + ((1.0 - x) / B_f + C_pv) * (p - p_i)
            + x * (1.0 - (p_i / pa) ** (1.0 / gamma)))


def positive_pressure(p: Num, p_floor: float) -> Num:
    r"""Smooth floor on absolute pressure, :math:`\tfrac12(p + \sqrt{p^2 + p_f^2})` [Pa].

    Equal to ``p`` well above ``p_floor`` and positive everywhere, so the polytropic air law
    stays finite when a chamber is pulled towards (or, in a lumped model, below) zero
    absolute pressure.

    >>> positive_pressure(1e6, 1e3) > 0.999999e6
    True
    """
    return 0.5 * (p + (p**2 + p_floor**2) ** 0.5)


def capacitance(A: float, length: Num, B_e: Num) -> Num:
    r"""Hydraulic capacitance of a lump, :math:`C = A l / B_e = V/B_e` [m^3/Pa] (eq. 3.75).

    The thesis writes its mechanical analogue, the stiffness :math:`k = A B_e / l = A^2/C`.

    >>> round(capacitance(circle_area(1.7526e-3), 0.15, 1.5e9) * 1e18, 2)
    241.24
    """
    return A * length / B_e


def mechanical_analogue(R: float, I: float, C: float, A: float) -> dict[str, float]:
    """Stiffness, damping and mass of a lump in the thesis's mechanical analogue (eq. 3.74-3.76).

    ``k = A^2/C`` [N/m], ``b = R A^2`` [kg/s], ``m = I A^2`` [kg], natural frequency
    ``f_n = sqrt(k/m)/(2 pi)`` [Hz] and damping ratio ``zeta = b w_n / (2 k)``, as printed by
    ``thesis_fluidparam02.m``.

    >>> out = mechanical_analogue(R=1.0, I=1.0, C=1.0, A=1.0)
    >>> round(out["f_n"] * 2 * math.pi, 12), out["zeta"]
    (1.0, 0.5)
    """
    k = A**2 / C
    b = R * A**2
    m = I * A**2
    w_n = math.sqrt(k / m)
    return {"k": k, "b": b, "m": m, "f_n": w_n / (2.0 * math.pi), "zeta": b * w_n / (2.0 * k)}

