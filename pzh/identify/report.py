"""A fit's files: ``result.json`` (everything a later step needs, with hashes of the inputs)
and ``report.md`` with the trace figures (measured, fitted, residual against +-2x noise).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from pzh import __version__
from pzh.files import save_figure, write_text
from pzh.identify.fit import COVARIANCE_METHOD, FitResult
from pzh.identify.records import FitSummary, TraceRecord, ValidationRecord, to_json
from pzh.rig import load_rig, rig_identity


def _beside(rig: str, out: Path) -> str:
    """A built-in rig's name, or a rig file's path relative to the result's folder (the
    result names the same file wherever the folder is read)."""
    path = Path(rig)
    return os.path.relpath(path, out.resolve()) if path.is_absolute() else rig


def write_result(result: FitResult, out_dir: str | Path) -> Path:
    """``result.json`` (atomically) with everything needed to reproduce and judge the fit."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = result.spec
    rig = load_rig(spec.rig)
    doc = {
        "pzh_version": __version__,
        "spec": spec.raw, "spec_file": str(spec.source) if spec.source else None,
        "spec_sha256": hashlib.sha256(spec.source.read_bytes()).hexdigest()
        if spec.source else None,
        "rig": _beside(spec.rig, out),
        "rig_identity": {"name": rig.name, "sha256": rig_identity(rig)},
        "status": result.status, "cost": result.cost, "evaluations": result.nfev,
        "wall_s": result.wall_s,
        "parameters": {n: {"estimate": result.estimate[n], "std_error": result.std_error[n],
                           "interval95": list(result.interval95[n]),
                           "interval": result.interval_method.get(n, "gauss-newton")}
                       for n in result.names},
        "fixed": spec.fixed,
        "correlation": {"names": result.names, "matrix": result.correlation.tolist()},
        "singular_values_scaled": result.singular_values.tolist(),
        "profile": {pr.name: to_json(pr) for pr in result.profile},
        "warnings": result.warnings,
        "covariance": COVARIANCE_METHOD,
        "experiments": to_json(result.experiments),
        "validation": to_json(result.validation),
        "traces": to_json(result.traces),
        "summaries": to_json(result.summaries),
        "plausibility": result.plausibility,
        "notes": list(spec.notes),
    }
    return write_text(out / "result.json", json.dumps(doc, indent=1))


def write_report(result_json: str | Path) -> Path:
    """Markdown report with figures (measured vs fitted, residuals, parameters)."""
    from pzh.plots import subplots

    path = Path(result_json)
    doc = json.loads(path.read_text())
    summary = FitSummary.from_json(doc)
    noise = {e.name: e.noise_um for e in summary.experiments}
    out = path.parent
    figs = []
    for k, tr in enumerate(TraceRecord.from_json(t) for t in doc["traces"]):
        t, m, f = tr.t, tr.measured, tr.fitted
        fig, (a, b) = subplots(2, 1, sharex=True, figsize=(8, 5),
                                   gridspec_kw={"height_ratios": [3, 1]})
        a.plot(t, m, ".", ms=2, color="0.5", label="measured")
        a.plot(t, f, "-", color="C0", lw=1.2, label="fitted")
        a.set_ylabel("x_c [um]")
        a.legend(loc="best")
        a.set_title(tr.name, fontsize=10)
        b.plot(t, m - f, ".", ms=2, color="C3")
        sigma = noise.get(tr.name)
        if sigma:
            b.axhspan(-2 * sigma, 2 * sigma, color="0.85", zorder=0,
                      label="+-2 x noise level")
            b.legend(loc="upper right", fontsize=8)
        b.set_ylabel("residual [um]")
        b.set_xlabel("time [s]")
        for ax in (a, b):
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        name = f"trace_{k}.png"
        save_figure(fig, out / name, dpi=110)
        figs.append((tr.name, name))
    lines = [f"# Fit report: {doc['spec'].get('fit', {}).get('name', '')}", "",
             f"pzh {doc['pzh_version']}, rig `{doc['rig']}`, status: {doc['status']}, "
             f"{doc['evaluations']} evaluations, {doc['wall_s']:.1f} s, cost {doc['cost']:.6g}",
             "", "## Summary", "", "What `pzh fit` printed:", "", "```text", summary.text(),
             "```", "", "## Parameters", "",
             "| parameter | estimate | std error | 95 % interval | interval from |",
             "|---|---|---|---|---|"]
    for n, v in doc["parameters"].items():
        lo, hi = v["interval95"]
        lines.append(f"| `{n}` | {v['estimate']:.5g} | {v['std_error']:.3g} | "
                     f"[{lo:.5g}, {hi:.5g}] | {v.get('interval', 'gauss-newton')} |")
    if doc["fixed"]:
        lines += ["", "Held fixed: " + ", ".join(f"`{k}` = {v:g}"
                                                  for k, v in doc["fixed"].items())]
    if summary.profile:
        lines += ["", "Profile likelihood (the others re-fitted at each fixed value; trust it "
                  "over the Gauss-Newton interval where they differ):", "",
                  "| parameter | profile 95 % | Gauss-Newton 95 % |", "|---|---|---|"]
        for pr in summary.profile:
            (a, b), (c, d) = pr.interval95, pr.gauss_newton95
            lines.append(f"| `{pr.name}` | [{a:.5g}, {b:.5g}] | [{c:.5g}, {d:.5g}] |")
    lines += ["", "## Identifiability", "",
              "Singular values of the scaled sensitivity matrix, data rows and physical "
              "parameters (relative to the largest): "
              + ", ".join(f"{s:.3g}" for s in doc["singular_values_scaled"])]
    names = doc["correlation"]["names"]
    C = np.array(doc["correlation"]["matrix"])
    lines += ["", "| correlation | " + " | ".join(f"`{n}`" for n in names) + " |",
              "|---" * (len(names) + 1) + "|"]
    for i, n in enumerate(names):
        lines.append(f"| `{n}` | " + " | ".join(f"{C[i, j]:+.2f}" for j in range(len(names)))
                     + " |")
    lines += ["", "## Warnings", ""] + ([f"- {w}" for w in doc["warnings"]] or ["- none"])
    lines += ["", "## Plausibility of the fitted set", ""] + (
        [f"- {w}" for w in doc.get("plausibility", [])] or ["- nothing unphysical found"])
    lines += ["", "## Experiments", "",
              "| experiment | kind | f [Hz] | samples | noise [um] | rms [um] | rms / noise "
              "| lag-1 | NRMSE |",
              "|---|---|---|---|---|---|---|---|---|"]
    for e in summary.experiments:
        lines.append(f"| {e.name} | {e.kind} | {e.freq_hz:g} | {e.samples} | "
                     f"{e.noise_um:.3g} | {e.rms_um:.3g} | {e.rms_over_noise:.2f} | "
                     f"{e.residual_lag1:+.2f} | {e.nrmse:.4f} |")
    drives = [(e.name, e.drive.estimate) for e in summary.experiments
              if e.drive.estimate is not None]
    if drives:
        lines += ["", "## Drives from the shunt currents", "",
                  "| experiment | Q_pp [mC] | phase from | delay [ms] | time constant [ms] | "
                  "mains pickup | misfit |", "|---|---|---|---|---|---|---|"]
        for name, d in drives:
            m = d.mains
            hum = (f"{m.amplitude[0] * 1e3:.3g} +- {m.amplitude_se[0] * 1e3:.2g} mA at "
                   f"{m.freq:.2f} Hz" if m else "none found")
            lines.append(f"| {name} | {d.charge_pp * 1e3:.4g} +- "
                         f"{d.charge_pp_se * 1e3:.2g} | {d.phase_source} | "
                         f"{d.delay * 1e3:.3f} +- {d.delay_se * 1e3:.2g} | "
                         f"{d.time_constant * 1e3:.3g} +- {d.time_constant_se * 1e3:.2g} "
                         f"({d.time_constant_source}) | {hum} | {d.misfit:.2f} |")
        lines += [""] + [f"- {n}" for n in doc.get("notes", [])]
    if summary.summaries:
        lines += ["", "## Tabulated tests", "",
                  "| test | metric | target | sd | fitted | (fitted - target) / sd |",
                  "|---|---|---|---|---|---|"]
        for sm in summary.summaries:
            for tg in sm.targets:
                unit = "" if "/" in tg.metric else " um"
                lines.append(f"| {sm.name} ({sm.pattern}, {sm.freq_hz:g} Hz) | "
                             f"{tg.metric} | {tg.value:.4g}{unit} | {tg.sd:.3g} | "
                             f"{tg.fitted:.4g}{unit} | {tg.z:+.2f} |")
    lines += ["", f"Covariance: {doc.get('covariance', 'Gauss-Newton')}."]
    osc = [e for e in summary.experiments if e.table_5_1_5_2 is not None]
    if osc:
        lines += ["", "Oscillation tests in the layout of tables 5.1 and 5.2 "
                  "(fitted/measured - 1, %):", "",
                  "| experiment | f | 3f | 5f | 2f | p-p measured [um] | p-p fitted [um] | p-p % |",
                  "|---|---|---|---|---|---|---|---|"]
        for e in osc:
            t = e.table_5_1_5_2
            lines.append(f"| {e.name} | {t.fund_pct:+.2f} | {t.h3_pct:+.2f} | "
                         f"{t.h5_pct:+.2f} | {t.h2_pct:+.2f} | {t.pp_measured:.2f} | "
                         f"{t.pp_simulated:.2f} | {t.pp_pct:+.2f} |")
    done = [v for v in summary.validation if isinstance(v, ValidationRecord)]
    if summary.validation:
        lines += ["", "## Validation (simulated with the fitted parameters, not fitted)", "",
                  "| experiment | kind | f [Hz] | drive gain | noise [um] | rms [um] | "
                  "rms / noise | measured | predicted |", "|---|---|---|---|---|---|---|---|---|"]
        for v in done:  # one that could not be simulated is in the warnings
            unit = "um/cycle" if v.per_cycle else "um p-p"
            lines.append(f"| {v.name} | {v.kind} | {v.freq_hz:g} | "
                         f"{v.drive_gain:.4f} +- {v.drive_gain_se:.2g} | "
                         f"{v.noise_um:.3g} | {v.rms_um:.3g} | {v.rms_over_noise:.2f} "
                         f"| {v.measured_um:.2f} {unit} | {v.predicted_um:.2f} {unit} |")
    lines += ["", "## Traces", ""] + [f"![{n}]({f})" for n, f in figs]
    rep = out / "report.md"
    write_text(rep, "\n".join(lines) + "\n")
    return rep
