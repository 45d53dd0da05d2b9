"""Piezoelectric stack constitutive laws (Nasser 2000, sec. 2.3, eq. 2.24-2.39).

Stack constants: stiffness ``k_a`` [N/m], free displacement per volt ``x_o`` [m/V],
capacitance ``C_pzt`` [F]. All functions accept floats or CasADi symbols.
"""

from __future__ import annotations

from typing import Any

Num = Any


def blocked_capacitance(k_a: Num, x_o: Num, C_pzt: Num) -> Num:
    """Capacitance of the blocked stack, ``C_blkd = C_pzt - k_a x_o^2`` (eq. 2.36-2.37) [F].

    >>> x_o = 110e-6 / 150
    >>> round(blocked_capacitance(37e6, x_o, 39e-6) * 1e6, 3)
    19.102
    """
    return C_pzt - k_a * x_o**2


def charge_force_gains(k_a: Num, x_o: Num, C_pzt: Num) -> tuple[Num, Num]:
    """Gains of the charge-controlled law ``F = F1 Q - F2 x`` (eq. 2.35-2.37).

    ``F1 = k_a x_o / C_blkd`` [N/C], ``F2 = k_a C_pzt / C_blkd`` [N/m].

    >>> F1, F2 = charge_force_gains(37e6, 110e-6 / 150, 39e-6)
    >>> round(F1 / 1e6, 4), round(F2 / 1e6, 3)
    (1.4204, 75.541)
    """
    C_blkd = blocked_capacitance(k_a, x_o, C_pzt)
    return k_a * x_o / C_blkd, k_a * C_pzt / C_blkd


def force_from_charge(Q: Num, x: Num, k_a: Num, x_o: Num, C_pzt: Num) -> Num:
    """Stack force under charge control, ``F_pzt = F1 Q - F2 x_pzt`` (eq. 2.35) [N].

    The free stroke for a charge ``Q`` is ``F1 Q / F2 = x_o Q / C_pzt``:

    >>> k_a, x_o, C = 37e6, 110e-6 / 150, 39e-6
    >>> Q = 150 * C  # the charge that a free stack takes at 150 V
    >>> abs(force_from_charge(Q, x_o * 150, k_a, x_o, C)) < 1e-9
    True
    """
    F1, F2 = charge_force_gains(k_a, x_o, C_pzt)
    return F1 * Q - F2 * x


def force_from_voltage(V: Num, x: Num, k_a: Num, x_o: Num) -> Num:
    """Stack force under voltage control, ``F_pzt = k_a (x_o V - x_pzt)`` (eq. 2.26) [N].

    >>> force_from_voltage(150.0, 0.0, 37e6, 110e-6 / 150)  # blocked force at 150 V
    4070.0
    """
    return k_a * (x_o * V - x)


def voltage(Q: Num, F: Num, x_o: Num, C_pzt: Num) -> Num:
    """Stack voltage from charge and force, ``V = (Q + x_o F)/C_pzt`` (eq. 2.24 solved) [V].

    >>> voltage(39e-6 * 100, 0.0, 110e-6 / 150, 39e-6)
    100.0
    """
    return (Q + x_o * F) / C_pzt


def charge(V: Num, F: Num, x_o: Num, C_pzt: Num) -> Num:
    """Stack charge from voltage and force, ``Q = C_pzt V - x_o F`` (eq. 2.24) [C]."""
    return C_pzt * V - x_o * F
