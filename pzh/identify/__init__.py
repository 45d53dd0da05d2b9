"""Parameter identification: fit the unknowns of a rig to several lab experiments at once.

Weighted least squares on the piston displacement of every experiment, with accurate
Jacobians: fixed-valve tests by the modal integrator and central differences on one step
plan, tests with moving valves by IDAS with the variational equations (:mod:`pzh.sensitivity`;
the transition times act through the valve inputs), so derivatives with respect to air
fractions, loss multipliers, viscosity, masses, transition times and drive gains are exact
to the integrator's tolerance. The displacement offset of each experiment is eliminated
analytically (variable projection: the residual and its Jacobian are centred per experiment).
Solved with ``scipy.optimize.least_squares`` (trust-region reflective, bounds) on transformed
parameters (log for positive ones: air fractions span decades). See docs/identification.md.

The steps, one module each: :mod:`~pzh.identify.spec` (what to fit), :mod:`~pzh.identify.
experiments` (one experiment's trace and Jacobian), :mod:`~pzh.identify.fit` (the fit and its
statistics), :mod:`~pzh.identify.report` (its files).
"""

from pzh.identify.experiments import (
    FD_STEP,
    PreparedExperiment,
    experiment_function,
    modal_sensitivities,
    prepare,
)
from pzh.identify.fit import COVARIANCE_METHOD, FitResult, LackOfFit, fit, lack_of_fit, validate
from pzh.identify.report import write_report, write_result
from pzh.identify.spec import (
    DRIVES,
    ExperimentSpec,
    FitSpec,
    FreeParameter,
    SpecError,
    drive_gain_name,
    load_spec,
)

__all__ = ["COVARIANCE_METHOD", "DRIVES", "FD_STEP", "ExperimentSpec", "FitResult", "FitSpec",
           "FreeParameter", "LackOfFit", "PreparedExperiment", "SpecError", "drive_gain_name",
           "experiment_function", "fit", "lack_of_fit", "load_spec", "modal_sensitivities",
           "prepare", "validate", "write_report", "write_result"]
