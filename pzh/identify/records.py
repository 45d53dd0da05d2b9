"""What a fit reports, as plain typed records: one per fitted experiment, trace, tabulated
test, validation experiment and profiled parameter, and the summary that ``pzh fit`` prints
and the report opens with.

Every record is a frozen dataclass whose fields are documented here, as scipy documents
the fields of its optimisation results. ``to_json`` gives the layout of ``result.json``
(flat rows; a field that does not apply is left out, not written as null) and ``from_json``
reads it back, so that ``pzh report`` renders a committed result with the same code that
printed it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pzh.amplifier import DriveEstimate, MainsPickup


def _json(obj: Any) -> Any:
    """A record as JSON data: nested records flattened to objects, arrays to lists, tuples
    to lists, fields that are None left out."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _json(getattr(obj, f.name)) for f in fields(obj)
                if getattr(obj, f.name) is not None}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [_json(v) for v in obj]
    if isinstance(obj, np.floating | np.integer):
        return obj.item()
    return obj


def _pick(cls: type, doc: dict[str, Any], **nested: Any) -> Any:
    """``cls`` from a JSON object: its own fields (absent ones at their defaults), nested
    records given already read."""
    names = {f.name for f in fields(cls)}
    kw = {k: v for k, v in doc.items() if k in names}
    kw.update(nested)
    return cls(**kw)


def drive_estimate_from_json(doc: dict[str, Any] | None) -> DriveEstimate | None:
    """A :class:`~pzh.amplifier.DriveEstimate` from its ``result.json`` object."""
    if not doc:
        return None
    m = doc.get("mains")
    mains = None if not m else MainsPickup(
        freq=m["freq"], amplitude=tuple(m["amplitude"]), amplitude_se=tuple(m["amplitude_se"]),
        coincident=tuple(m.get("coincident", ())))
    return _pick(DriveEstimate, doc, mains=mains, notes=tuple(doc.get("notes", ())))


@dataclass(frozen=True)
class HarmonicTable:
    """An oscillation test in the layout of the thesis's tables 5.1 and 5.2: each harmonic's
    amplitude simulated over measured, minus 1, in %, and the peak-to-peak of the last cycle
    [um] (:func:`pzh.metrics.comparison_table`)."""

    freq_hz: float
    fund_pct: float
    h3_freq_hz: float
    h3_pct: float
    h5_freq_hz: float
    h5_pct: float
    h2_freq_hz: float
    h2_pct: float
    pp_measured: float
    pp_simulated: float
    pp_pct: float


@dataclass(frozen=True, kw_only=True)
class Comparison:
    """A simulated trace against its recording, the displacement offset removed as in the
    fit (:func:`pzh.identify.experiments.compare`)."""

    name: str
    file: str  # the recording
    sha256: str  # of the recording
    kind: str  # "oscillation" or "pumping"
    freq_hz: float | None
    samples: int  # the samples compared (inside the fit's window)
    noise_um: float  # the trace's noise level [um]
    offset_um: float  # the displacement offset removed [um]
    rms_um: float  # residual rms [um]
    nrmse: float  # rms over the measured peak-to-peak
    table_5_1_5_2: HarmonicTable | None = None  # oscillation tests


@dataclass(frozen=True)
class DriveRecord:
    """Where a fitted test's drive came from."""

    source: str  # the spec entry's drive: "commanded", "current-fit", "recorded", ...
    gain_sd: float | None  # the prior sd of its gain (None: the level's own)
    estimate: DriveEstimate | None  # the square-wave drive fitted to the shunt current


@dataclass(frozen=True, kw_only=True)
class ExperimentRecord(Comparison):
    """One fitted experiment at the estimate."""

    rms_over_noise: float  # residual rms over the noise: about 1 where the model explains it
    residual_lag1: float  # lag-1 autocorrelation of the residual
    variance_factor: float  # its block's variance in the covariance, over the noise's
    drive: DriveRecord

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> ExperimentRecord:
        d = doc.get("drive") or {}
        tab = doc.get("table_5_1_5_2")
        return _pick(cls, doc, table_5_1_5_2=_pick(HarmonicTable, tab) if tab else None,
                     drive=DriveRecord(source=d.get("source", ""), gain_sd=d.get("gain_sd"),
                                       estimate=drive_estimate_from_json(d.get("estimate"))))


@dataclass(frozen=True)
class TraceRecord:
    """A fitted experiment's trace on the fit's grid: time [s], measured and fitted x_c [um]
    (offset removed)."""

    name: str
    t: np.ndarray
    measured: np.ndarray
    fitted: np.ndarray

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> TraceRecord:
        return cls(doc["name"], *(np.asarray(doc[k], dtype=float)
                                  for k in ("t", "measured", "fitted")))


@dataclass(frozen=True)
class TargetRecord:
    """One target of a tabulated test: its value and sd, the fitted metric and
    ``z = (fitted - value) / sd``."""

    metric: str
    value: float
    sd: float
    fitted: float
    z: float


@dataclass(frozen=True)
class SummaryRecord:
    """A tabulated test (:mod:`pzh.identify.summaries`) at the estimate."""

    name: str
    pattern: str
    freq_hz: float
    targets: tuple[TargetRecord, ...]

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> SummaryRecord:
        return cls(doc["name"], doc["pattern"], doc["freq_hz"],
                   tuple(TargetRecord(**tg) for tg in doc["targets"]))


@dataclass(frozen=True, kw_only=True)
class ValidationRecord(Comparison):
    """A held-out experiment simulated with the fitted parameters (not fitted)."""

    rms_over_noise: float
    drive: str  # the entry's drive source
    drive_gain: float  # its drive's gain, fitted alone (1 where the drive was taken as is)
    drive_gain_se: float
    measured_um: float  # per cycle (pumping) or peak to peak (oscillation), measured [um]
    predicted_um: float  # the same, predicted [um]
    warning: str | None = None  # where the prediction misses the record
    t: np.ndarray | None = None  # the trace (not in result.json)
    measured: np.ndarray | None = None
    predicted: np.ndarray | None = None

    @property
    def per_cycle(self) -> bool:
        """True where ``measured_um``/``predicted_um`` are per cycle (a pumping test)."""
        return self.kind == "pumping"

    def to_json(self) -> dict[str, Any]:
        out = _json(dataclasses.replace(self, t=None, measured=None, predicted=None))
        if self.per_cycle:  # the names result.json has always used
            out["dx_per_cycle_measured_um"] = out.pop("measured_um")
            out["dx_per_cycle_predicted_um"] = out.pop("predicted_um")
        else:
            out["pp_measured_um"] = out.pop("measured_um")
            out["pp_predicted_um"] = out.pop("predicted_um")
        return out

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> ValidationRecord:
        tab = doc.get("table_5_1_5_2")
        meas = doc.get("dx_per_cycle_measured_um", doc.get("pp_measured_um", math.nan))
        pred = doc.get("dx_per_cycle_predicted_um", doc.get("pp_predicted_um", math.nan))
        return _pick(cls, doc, table_5_1_5_2=_pick(HarmonicTable, tab) if tab else None,
                     measured_um=meas, predicted_um=pred)


@dataclass(frozen=True)
class ValidationFailure:
    """A held-out experiment that could not be simulated (the fit stands)."""

    name: str
    kind: str
    freq_hz: float | None
    warning: str


def validation_from_json(doc: dict[str, Any]) -> ValidationRecord | ValidationFailure:
    """A validation row of ``result.json``, by whether it was simulated."""
    if "rms_um" not in doc:
        return _pick(ValidationFailure, doc)
    return ValidationRecord.from_json(doc)


@dataclass(frozen=True)
class ProfileRecord:
    """The profile likelihood of one free parameter (the others re-fitted at each value)."""

    name: str
    interval95: tuple[float, float]  # where the cost rises by the 95 % threshold
    gauss_newton95: tuple[float, float]  # the Gauss-Newton interval, to compare
    values: tuple[float, ...]  # the parameter's values profiled
    delta_cost: tuple[float, ...]  # the cost above the minimum at each
    threshold: float  # the 95 % rise of the cost
    at_bound: bool  # a re-fitted parameter stopped at a bound along the profile

    def to_json(self) -> dict[str, Any]:
        out = _json(self)
        out.pop("name")
        return out

    @classmethod
    def from_json(cls, name: str, doc: dict[str, Any]) -> ProfileRecord:
        return cls(name, tuple(doc["interval95"]), tuple(doc["gauss_newton95"]),
                   tuple(doc["values"]), tuple(doc["delta_cost"]), doc["threshold"],
                   doc["at_bound"])


def to_json(record: Any) -> Any:
    """A record (or a list of them) as ``result.json`` holds it."""
    if isinstance(record, list):
        return [to_json(r) for r in record]
    own = getattr(record, "to_json", None)
    return own() if own is not None else _json(record)


@dataclass(frozen=True)
class FitSummary:
    """What ``pzh fit`` prints at its end and ``report.md`` opens with: the status, the
    parameter table with standard errors and 95 % intervals (and profile intervals), the
    warnings, the plausibility notes, the fit quality per experiment, the tabulated tests
    and the validation."""

    status: str
    cost: float
    nfev: int
    wall_s: float
    names: tuple[str, ...]
    estimate: tuple[float, ...]
    std_error: tuple[float, ...]
    interval95: tuple[tuple[float, float], ...]
    profile: tuple[ProfileRecord, ...]
    interval_method: tuple[str, ...]  # per parameter (:attr:`FitResult.interval_method`)
    warnings: tuple[str, ...]
    plausibility: tuple[str, ...]
    experiments: tuple[ExperimentRecord, ...]
    summaries: tuple[SummaryRecord, ...]
    validation: tuple[ValidationRecord | ValidationFailure, ...]

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> FitSummary:
        """The summary of a ``result.json``."""
        p = doc["parameters"]
        return cls(
            doc["status"], doc["cost"], doc["evaluations"], doc["wall_s"], tuple(p),
            tuple(v["estimate"] for v in p.values()), tuple(v["std_error"] for v in p.values()),
            tuple(tuple(v["interval95"]) for v in p.values()),
            tuple(ProfileRecord.from_json(n, v) for n, v in (doc.get("profile") or {}).items()),
            tuple(v.get("interval", "gauss-newton") for v in p.values()),
            tuple(doc.get("warnings", ())), tuple(doc.get("plausibility", ())),
            tuple(ExperimentRecord.from_json(e) for e in doc.get("experiments", ())),
            tuple(SummaryRecord.from_json(s) for s in doc.get("summaries", ())),
            tuple(validation_from_json(v) for v in doc.get("validation", ())))

    def table(self) -> str:
        """The parameter table: estimate, standard error, 95 % interval; profile intervals
        below it."""
        lines = [f"{'parameter':28s} {'estimate':>12s} {'std error':>11s} "
                 f"{'95 % interval':>27s}"]
        for n, v, se, (lo, hi), how in zip(self.names, self.estimate, self.std_error,
                                           self.interval95, self.interval_method, strict=True):
            note = "" if how == "gauss-newton" else f"  ({how.removeprefix('gauss-newton, ')})"
            lines.append(f"{n:28s} {v:12.5g} {se:11.3g} [{lo:11.5g}, {hi:11.5g}]{note}")
        for pr in self.profile:
            lo, hi = pr.interval95
            lines.append(f"{pr.name:28s} profile likelihood 95 %:  [{lo:11.5g}, {hi:11.5g}]")
        return "\n".join(lines)

    def text(self) -> str:
        """The whole summary, as ``pzh fit`` prints it."""
        lines = [f"{self.status}: cost {self.cost:.6g} after {self.nfev} evaluations, "
                 f"{self.wall_s:.1f} s", self.table()]
        lines += [f"warning: {w}" for w in self.warnings]
        if self.plausibility:
            lines.append("plausibility of the fitted set (each test simulated at the "
                         "estimate):")
            lines += [f"  {w}" for w in self.plausibility]
        if self.experiments:
            lines.append("fit quality (residual rms against the trace's noise level):")
        for e in self.experiments:
            lines.append(f"  {e.name:24s} rms {e.rms_um:.3g} um = {e.rms_over_noise:.2f}x the "
                         f"noise ({e.noise_um:.3g} um), lag-1 autocorrelation "
                         f"{e.residual_lag1:+.2f}")
        if self.summaries:
            lines.append("tabulated tests (fitted against target, in standard deviations):")
        for sm in self.summaries:
            lines.append(f"  {sm.name:24s} " + ", ".join(
                f"{tg.metric} {tg.fitted:.4g} vs {tg.value:.4g} ({tg.z:+.1f} sd)"
                for tg in sm.targets))
        done = [v for v in self.validation if isinstance(v, ValidationRecord)]
        if self.validation:
            lines.append("validation (simulated with the fitted parameters, not fitted):")
        for v in done:  # one that could not be simulated is in the warnings
            line = (f"  {v.name:24s} rms {v.rms_um:.3g} um = {v.rms_over_noise:.2f}x the "
                    f"noise, drive gain {v.drive_gain:.4g}")
            if v.per_cycle:
                line += (f", {v.predicted_um:.2f} um/cycle predicted, "
                         f"{v.measured_um:.2f} measured")
            lines.append(line)
        return "\n".join(lines)
