"""Modal integration of the unit at a fixed valve state (one-sided oscillation, both closed,
both open): the linear network exact, the few nonlinear terms by their step moments, the
error estimated.

At a fixed valve state every fluid row of the DAE is linear in the states except the chambers
whose volume moves with a piston (``V0 + A x``) and the seal friction (and every pressure row
under the polytropic air law). Write the ODE form (valve flows eliminated) as

    x' = A (x - x_r) + a_w (w - w_r) + b_I I + c + r(x),

with ``A`` the exact Jacobian at a reference state ``x_r`` (CasADi AD; the mean state of the
linear response from the start), ``w`` the drive state (stack charge, or voltage under voltage
control), ``I = w'`` its rate and ``r`` the remainder, nonzero only in the nonlinear rows. The
drive is known exactly, piecewise linear on the grid, so ``w`` is an input here and not a
state; that also removes the zero eigenvalues that make ``A``'s eigenvectors degenerate (the
stack and rod can move together with the charge).

In the eigenbasis ``x - x_r = V z`` every mode is a scalar ODE ``z' = lam z + g(t)``, and over a
step ``h`` with ``g`` linear in time, exactly (the exponential integrator of a first-order hold)

    z(t+h) = e^(lam h) z(t) + h phi1(lam h) g(t) + h phi2(lam h) (g(t+h) - g(t)),
    phi_k(s) = sum_j s^j / (j + k)!.

``I`` is constant and ``w`` linear on every step, so the linear part is exact at any step
size, however lightly damped the 3-250 kHz lump modes. The remainder is iterated to a fixed
point (``r`` from the last trajectory, solve, repeat). How it enters each step decides the
accuracy, because its fast part (a lump's ringing times a slowly moving chamber volume) is
not resolved by the step:

- every nonlinear row is affine in some of the states it reads (a chamber's pressure rate in
  its flow and piston velocity; the piston's acceleration in the pressures), with
  coefficients that depend on the others (the piston position: slow). The exact mean and
  first moment of those states over every step follow from the modal solution (phi3..phi5),
  so the remainder's mean and first moment over the step are exact up to the coefficients'
  variation, and the step's forcing is the line with those two moments. Sampling the product
  at the step ends instead aliases a lump mode near a multiple of the sampling rate to a slow
  forcing (30 Hz on 83 us steps: 0.37 um in x_c).
- the part of every mode's remainder proportional to the mode itself (the mode's frequency
  and damping shifted by the moving volume, ``eps = W dr/dx V``, from the step's mean
  state) is moved into the mode's exponent, ``e^((lam + eps) h)``, where it is exact: as a
  forcing it would resonate with the mode it comes from (the 13 kHz mode, damping ratio
  0.004, rings for 150 cycles after every drive corner).

The error left is the remainder's curvature over a step: the defect at every step's middle
(the remainder there minus the line), as a quadratic with zero mean and first moment,
propagated through the unit, estimates it; the steps are shortened until it is within bounds
(:func:`integrate`). Steps take up to 800 us of equal grid intervals; the grid points inside
a step are part steps of the same integrator (dense output), and the states on the grid are
built from the modes whose bounded contributions matter. A remainder that does not contract
(the polytropic law near the pressure floor) raises :class:`ModalError`, and
:func:`pzh.simulate.simulate` hands the run to IDAS. docs/numerics.md has the measurements
behind every choice.

The parts, in the order a run uses them: :mod:`~pzh.modal.form` (the linearisation, its
eigenbasis and the remainder's symbolic pieces), :mod:`~pzh.modal.steps` (the step plan,
the drive's forcing, the sweeps of the modes), :mod:`~pzh.modal.remainder` (the fixed point
and the error estimate), :mod:`~pzh.modal.run` (the plan refined against the estimate, the
states on the grid); the numba loops in :mod:`~pzh.modal.kernels`; what is kept between
runs in :mod:`~pzh.modal.store`.
"""

from __future__ import annotations

from pzh.modal.form import ModalError, ModalForm, ModalOptions, modal_form, phi_functions
from pzh.modal.run import ModalRun, integrate, unrefined_runs
from pzh.modal.steps import StepPlan
from pzh.modal.store import ModalStore

__all__ = ["ModalError", "ModalForm", "ModalOptions", "ModalRun", "ModalStore", "StepPlan",
           "integrate", "modal_form", "phi_functions", "unrefined_runs"]
