"""The thesis's two-stage cycle method (ch. 4.3-4.4), kept as a baseline to compare against.

Each valve-open window is a *stage*, simulated with the one-sided model of that valve (the
other closed) from zero initial conditions, driven by the charge change since the stage
began. The charge is held during the first ``t_tr`` of a stage (fig. 4.7: the input 'seen'
by the fluid while the valves move). The stages' displacements are added; while both valves
are closed the piston does not move. Nothing carries over between stages but the piston
position, which is why the method cannot show the return after each stroke nor the
single-ended cylinder's drift (sec. 4.4, 5.6; docs/model.md, One model for every mode).
"""

from __future__ import annotations

import numpy as np

from pzh.drives import Drive
from pzh.model import UnitModel
from pzh.results import SimResult
from pzh.simulate import SolverOptions, simulate
from pzh.valves import make_schedule


def simulate_two_stage(
    model: UnitModel,
    drive: Drive,
    pattern: str,
    freq: float | None = None,
    transition_time: float | None = None,
    solver: SolverOptions | None = None,
    params: dict[str, float] | None = None,
) -> SimResult:
    """Displacement of the output piston by the two-stage method, on the drive's grid."""
    freq = freq if freq is not None else drive.freq
    sched = make_schedule(pattern, model.rig, freq, float(drive.t[-1]), transition_time)
    t_end = float(drive.t[-1])
    stages = sorted((a, min(b, t_end), v) for v, wins in sched.windows.items()
                    for a, b in wins if a < t_end)
    x = np.zeros_like(drive.t)
    offset = 0.0
    for a, b, v in stages:
        a = max(a, float(drive.t[0]))
        t_tr = sched.times[v].opening
        hold = min(a + t_tr, b)
        inside = drive.t[(drive.t > a) & (drive.t < b)]
        ts = np.unique(np.concatenate([[a, hold, b], inside]))
        if ts.size < 2 or b - a <= 0:
            continue
        q = np.interp(np.maximum(ts, hold), drive.t, drive.w) - np.interp(hold, drive.t, drive.w)
        stage = Drive(t=ts, w=q, kind=drive.kind, label=f"stage {v}")
        r = simulate(model, stage, valves=f"one-sided-{v}", solver=solver, params=params)
        sel = (drive.t >= a) & (drive.t <= b)
        x[sel] = offset + np.interp(drive.t[sel], r.t, r.xc_um)
        offset = offset + r.xc_um[-1]
        x[drive.t > b] = offset
    sA = np.zeros_like(drive.t)
    sB = np.zeros_like(drive.t)
    for a, b, v in stages:
        (sA if v == "A" else sB)[(drive.t >= a) & (drive.t < b)] = 1.0
    return SimResult(
        t=drive.t.copy(),
        y=np.vstack([x, drive.w * 1e3, sA, sB]),
        x=np.zeros((0, drive.t.size)), z=np.zeros((0, drive.t.size)),
        output_names=["xc_um", "charge_mC", "s_A", "s_B"],
        output_units=["um", "mC", "-", "-"],
        params={}, label=f"{model.rig.name}: two-stage baseline, {sched.label}",
    )
