"""Linear analysis of the unit about its rest state (thesis sec. 3.6.3, 5.4-5.6).

The DAE's exact Jacobians (CasADi AD, no finite differences) at rest, for one fixed valve
state, give a state-space model ``x' = A x + B u``, ``y = C x + D u``. States are the model's
scaled states (MPa, cm^3/s, um, mm/s); the input is the stack charge [mC], current [A] or
voltage [V]; outputs are the piston displacement [um] and any node pressure [Pa].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pzh.errors import InputError
from pzh.model import INPUT_ROWS, U_ROW, ModelOptions, UnitModel, build_model
from pzh.rig import Rig
from pzh.valves import VALVE_STATES

INPUT_UNITS = {"charge": "mC", "current": "A", "voltage": "V"}


@dataclass
class LinearModel:
    """A state-space model with named inputs and outputs."""

    A: sp.csc_matrix
    B: np.ndarray  # n x 1
    C: np.ndarray  # outputs x n
    D: np.ndarray  # outputs x 1
    state_names: list[str]
    input_name: str
    input_unit: str
    output_names: list[str]
    output_units: list[str]
    valves: str
    label: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def poles(self, states: str | None = None) -> np.ndarray:
        """Eigenvalues of A [rad/s], slowest (smallest magnitude) first.

        ``states="fluid"`` keeps only the flow and pressure states (for networks whose
        mechanics are decoupled, such as a bare line).
        """
        A = self.A.toarray()
        if states == "fluid":
            keep = [i for i, n in enumerate(self.state_names) if n.startswith(("q:", "p:"))]
            A = A[np.ix_(keep, keep)]
        ev = np.linalg.eigvals(A)
        return ev[np.argsort(np.abs(ev))]

    def pole_table(self, count: int | None = None, min_hz: float = 1e-6,
                   states: str | None = None) -> list[dict]:
        """Poles as natural frequency [Hz] and damping ratio, slowest first; one row per
        complex pair; poles at the origin (integrators, a free piston) are skipped."""
        rows, seen = [], set()
        for lam in self.poles(states):
            w = abs(lam)
            if w / (2 * np.pi) < min_hz:
                continue
            key = (round(lam.real, 6), round(abs(lam.imag), 6))
            if key in seen:
                continue
            seen.add(key)
            rows.append({"fn_hz": w / (2 * np.pi), "zeta": -lam.real / w,
                         "real": lam.real, "imag": abs(lam.imag)})
            if count and len(rows) >= count:
                break
        return rows

    def freqresp(self, freqs_hz: np.ndarray, output: str | None = None) -> np.ndarray:
        """Complex response ``C (jw I - A)^-1 B + D`` at ``freqs_hz``, one sparse LU each."""
        k = 0 if output is None else self.output_names.index(output)
        n = self.n
        I = sp.identity(n, format="csc", dtype=complex)
        A = self.A.astype(complex)
        out = np.empty(len(freqs_hz), dtype=complex)
        c = self.C[k]
        b = self.B[:, 0].astype(complex)
        for i, f in enumerate(freqs_hz):
            x = spla.splu((2j * np.pi * f) * I - A).solve(b)
            out[i] = c @ x + self.D[k, 0]
        return out

    def to_control(self):
        """The model as a ``control.StateSpace`` (python-control), for controller design."""
        import control

        return control.ss(self.A.toarray(), self.B, self.C, self.D,
                          inputs=[self.input_name], outputs=self.output_names,
                          states=self.state_names)


def linearize(
    model: UnitModel,
    valves: str = "B-open",
    input: str = "charge",
    outputs: list[str] | None = None,
    params: dict[str, float] | None = None,
) -> LinearModel:
    """Linearise ``model`` at rest for a fixed valve state.

    ``input``: ``"charge"`` or ``"current"`` on a charge-controlled model, ``"voltage"`` on a
    voltage-controlled one (see :func:`linear_model`). ``outputs``: names of the model's
    outputs (default ``["xc_um"]``; node pressures are ``"p:NODE"``).
    """
    if valves not in VALVE_STATES:
        raise InputError(f"unknown valve state {valves!r}; use one of {', '.join(VALVE_STATES)}")
    flow_node = input.removeprefix("flow:") if input.startswith("flow:") else None
    if input not in INPUT_UNITS and flow_node is None:
        raise InputError(f"unknown input {input!r}; use charge, current, voltage or flow:NODE")
    if flow_node is None and (input == "voltage") != (model.control == "voltage"):
        raise InputError(f"input {input!r} needs a model built with control="
                         f"{'voltage' if input == 'voltage' else 'charge'}; use linear_model()")
    outputs = outputs or ["xc_um"]
    s_A, s_B = VALVE_STATES[valves]
    u0 = np.zeros(len(INPUT_ROWS))
    u0[U_ROW["a_A"]], u0[U_ROW["a_B"]] = s_A, s_B
    p = model.params(params)
    x0 = np.zeros(model.nx)
    f = model.ode_explicit
    Jx = ca.Function("Jx", [model.t, model.x, model.u, model.p], [ca.jacobian(f, model.x)])
    Ju = ca.Function("Ju", [model.t, model.x, model.u, model.p], [ca.jacobian(f, model.u[0])])
    y = model.outputs(model.t, model.x, model.z_explicit, model.u, model.p)
    Cy = ca.Function("Cy", [model.t, model.x, model.u, model.p], [ca.jacobian(y, model.x)])
    A_full = Jx(0.0, x0, u0, p).sparse().tocsc()
    C_full = np.asarray(Cy(0.0, x0, u0, p).full())
    rows = [model.output(o) for o in outputs]
    C_full = C_full[rows]
    iw = model.index["w"]
    if flow_node is not None:  # a flow [cm^3/s] injected into one node: dp/dt += q / C
        key = f"p:{flow_node}"
        if key not in model.x_names:
            raise InputError(f"no node {flow_node!r}; nodes are "
                             f"{[n[2:] for n in model.x_names if n.startswith('p:')]}")
        k = model.x_names.index(key)
        nq = sum(1 for n in model.x_names if n.startswith("q:"))
        Cn = ca.Function("Cn", [model.x, model.p], [model.node_capacitance])
        C_node = float(np.asarray(Cn(x0, p)).ravel()[k - nq])
        B = np.zeros((model.nx, 1))
        B[k, 0] = 1e-6 / C_node / model.x_scale[k]
        return LinearModel(A=A_full, B=B, C=C_full, D=np.zeros((len(rows), 1)),
                           state_names=list(model.x_names), input_name=input,
                           input_unit="cm^3/s", output_names=outputs,
                           output_units=[model.output_units[r] for r in rows], valves=valves,
                           label=f"{model.rig.name}, flow into {flow_node}")
    if input == "current":
        A, B, C = A_full, np.asarray(Ju(0.0, x0, u0, p).full()), C_full
        names = list(model.x_names)
    else:  # the drive state w becomes the input
        keep = [i for i in range(model.nx) if i != iw]
        A = A_full[keep][:, keep].tocsc()
        B = A_full[keep][:, [iw]].toarray()
        C = C_full[:, keep]
        D = C_full[:, [iw]]
        names = [model.x_names[i] for i in keep]
        return LinearModel(A=A, B=B, C=C, D=D, state_names=names, input_name=input,
                           input_unit=INPUT_UNITS[input], output_names=outputs,
                           output_units=[model.output_units[r] for r in rows], valves=valves,
                           label=f"{model.rig.name}, valves {valves}")
    return LinearModel(A=A.tocsc(), B=B, C=C, D=np.zeros((len(rows), 1)), state_names=names,
                       input_name=input, input_unit=INPUT_UNITS[input], output_names=outputs,
                       output_units=[model.output_units[r] for r in rows], valves=valves,
                       label=f"{model.rig.name}, valves {valves}")


def linear_model(
    rig: Rig,
    valves: str = "B-open",
    input: str = "charge",
    outputs: list[str] | None = None,
    options: ModelOptions | None = None,
    params: dict[str, float] | None = None,
) -> LinearModel:
    """Build the rig's model for ``input`` (voltage control where asked) and linearise it."""
    opts = options or ModelOptions()
    control = "voltage" if input == "voltage" else "charge"
    opts = ModelOptions(air_law=opts.air_law or "linear", volumes=opts.volumes,
                        control=control, lump_factor=opts.lump_factor,
                        inertia_cutoff=opts.inertia_cutoff)
    return linearize(build_model(rig, opts), valves, input, outputs, params)


@dataclass(frozen=True)
class BodeSummary:
    """The numbers the thesis lists under fig. 5.13 and 5.27."""

    dc_gain: float
    resonance_hz: float
    resonance_gain: float
    bandwidth_hz: float  # first frequency where the gain is 3 dB below the DC gain
    rolloff_db_per_decade: float  # slope over the decade above the bandwidth

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def bode_summary(freqs: np.ndarray, H: np.ndarray) -> BodeSummary:
    """DC gain (lowest frequency), resonance, -3 dB bandwidth and roll-off of a response."""
    mag = np.abs(H)
    dc = mag[0]
    k = int(np.argmax(mag))
    below = np.flatnonzero(mag < dc / np.sqrt(2.0))
    if below.size:
        j = below[0]
        # interpolate in log-log between j-1 and j
        lf = np.interp(np.log(dc / np.sqrt(2.0)), np.log(mag[[j, j - 1]]),
                       np.log(freqs[[j, j - 1]]))
        bw = float(np.exp(lf))
        f2 = min(10 * bw, freqs[-1])
        m1, m2 = np.interp(np.log([bw, f2]), np.log(freqs), 20 * np.log10(mag))
        roll = float((m2 - m1) / np.log10(f2 / bw)) if f2 > bw else float("nan")
    else:
        bw, roll = float("nan"), float("nan")
    return BodeSummary(dc_gain=float(dc), resonance_hz=float(freqs[k]),
                       resonance_gain=float(mag[k]), bandwidth_hz=bw,
                       rolloff_db_per_decade=roll)


# ------------------------------------------------------------------------------------
# lump convergence (sec. 3.6.3, table 3.3, appendix C thesis_convergence.m)

TABLE_3_3 = {"k_o": 1.26e4, "b_o": 48.9, "m_o": 8.74e-3, "k_in": 1e4}
"""Table 3.3's generic chain: k_o [N/m], b_o [kg/s], m_o [kg], k_in [N/m]."""


def thesis_chain(n: int, k_o: float = TABLE_3_3["k_o"], b_o: float = TABLE_3_3["b_o"],
                 m_o: float = TABLE_3_3["m_o"], k_in: float = TABLE_3_3["k_in"]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State matrices of the generic chain of ``thesis_convergence.m`` with ``n`` lumps.

    Each lump has ``m = m_o/n``, ``k = k_o n``, ``b = b_o/n`` (damper to ground); the input
    spring ``k_in`` drives mass 1, spring ``k_i`` joins mass i to i+1 and the last one to the
    wall; the output is the last mass's position. Returns (A, B, C).
    """
    m, k, b = m_o / n, k_o * n, b_o / n
    K = np.zeros((n, n))
    for i in range(n):
        K[i, i] = -(k + (k_in if i == 0 else k))
        if i > 0:
            K[i, i - 1] = k
        if i < n - 1:
            K[i, i + 1] = k
    A = np.block([[np.zeros((n, n)), np.eye(n)], [K / m, -b / m * np.eye(n)]])
    B = np.zeros((2 * n, 1))
    B[n, 0] = k_in / m
    C = np.zeros((1, 2 * n))
    C[0, n - 1] = 1.0
    return A, B, C


def chain_convergence(max_lumps: int = 20, **chain) -> list[dict]:
    """Slowest pole [Hz] of the thesis chain for 1..max_lumps lumps, and its % change."""
    rows, prev = [], None
    for n in range(1, max_lumps + 1):
        A, _, _ = thesis_chain(n, **chain)
        f = float(np.min(np.abs(np.linalg.eigvals(A))) / (2 * np.pi))
        change = float("nan") if prev is None else abs(prev - f) / prev * 100.0
        rows.append({"lumps": n, "slowest_pole_hz": f, "change_pct": change})
        prev = f
    return rows


def first_converged(rows: list[dict], threshold_pct: float = 1.0) -> int | None:
    """First lump count whose change from the previous one is under ``threshold_pct``."""
    for r in rows:
        if r["change_pct"] == r["change_pct"] and r["change_pct"] < threshold_pct:
            return int(r["lumps"])
    return None


# ------------------------------------------------------------------------------------
# exact line (telegraph equations)


def line_input_impedance(freqs_hz: np.ndarray, R: float, I: float, C: float, L: float,
                         series: np.ndarray | None = None):
    """Input impedance ``p(0)/q(0)`` of a uniform line blocked at ``x = L`` [Pa s/m^3].

    Telegraph equations with per-length series impedance ``Z = R + jwI`` (or ``series``,
    its values at ``freqs_hz``, e.g. the exact laminar one of
    :func:`pzh.fluid.womersley_impedance_ratio` times ``R``) and capacitance ``C``:
    ``Z_c = sqrt(Z/(jwC))``, ``gamma = sqrt(Z jwC)``, ``Z_in = Z_c coth(gamma L)``.
    """
    s = 2j * np.pi * np.asarray(freqs_hz)
    Z = R + s * I if series is None else np.asarray(series)
    Zc = np.sqrt(Z / (s * C))
    g = np.sqrt(Z * s * C)
    return Zc / np.tanh(g * L)


def lumped_line_input_impedance(freqs_hz: np.ndarray, R: float, I: float, C: float, L: float,
                                n: int):
    """The same line as ``n`` lumps (branch then node), flow-driven at the inlet node."""
    s = 2j * np.pi * np.asarray(freqs_hz)
    l = L / n
    Rl, Il, Cl = R * l, I * l, C * l
    Y = s * Cl  # admittance of the last node (dead end)
    for _ in range(n - 1):
        Y = s * Cl + 1.0 / (Rl + s * Il + 1.0 / Y)
    return 1.0 / Y


def line_rig(D: float, L: float, lumps: int, mu: float = 0.03, rho: float = 860.0,
             B: float = 1.5e9, p_i: float = 1e6, line_friction: str = "steady") -> Rig:
    """A uniform dead-ended line (no air, rigid wall) as a rig, for the telegraph check."""
    return Rig.model_validate({
        "name": f"line-{lumps}",
        "fluid": {"density": f"{rho} kg/m^3", "viscosity": f"{mu} Pa*s",
                  "bulk_modulus": f"{B} Pa", "fill_pressure": f"{p_i} Pa",
                  "air_fraction": 0.0, "air_law": "linear", "line_friction": line_friction},
        "stack": {"stiffness": "37 N/um", "free_stroke": "110 um", "rated_voltage": "150 V",
                  "capacitance": "39 uF"},
        "mechanics": {"rod_mass": "0.05 kg", "rod_stiffness": "1e8 N/m",
                      "pump_piston_mass": "0.03 kg", "output_piston_mass": "0.065 kg"},
        "paths": [{"name": "line", "from": "closed", "to": "end",
                   "components": [{"name": "pipe", "segments": [
                       {"D": f"{D} m", "L": f"{L} m", "lumps": lumps}]}]}],
    })


def line_convergence(D: float = 4e-3, L: float = 1.0, mu: float = 0.03, rho: float = 860.0,
                     B: float = 1.5e9, lumps=(2, 5, 10, 20, 40, 80, 160),
                     f_max_factor: float = 10.0) -> list[dict]:
    """The pzh lumped line against the exact telegraph line, flow-driven at the closed end.

    For each lump count: error of the first, second, fifth and tenth resonance against the
    exact ``k c/(2L)`` (with friction, ``w_k = k pi / (L sqrt(I C))``), and the relative
    error of the input impedance at ``(k + 1/4) f_1`` for k = 0, 1, 2, 4, 9 (between the
    impedance's poles and zeros), up to ``f_max_factor`` times the first resonance.
    """
    A = np.pi * D**2 / 4
    R, I, C = 128 * mu / (np.pi * D**4), rho / A, A / B
    f1 = 1.0 / (2 * L * np.sqrt(I * C))
    # impedance checked between its poles (k f1) and zeros ((k + 1/2) f1), where a relative
    # error means something: at (k + 1/4) f1
    check_k = [k + 0.25 for k in (0, 1, 2, 4, 9) if k + 0.25 <= f_max_factor]
    check_f = [k * f1 for k in check_k]
    freqs = np.array(check_f)
    Ze = line_input_impedance(freqs, R, I, C, L)
    rows = []
    for n in lumps:
        m = build_model(line_rig(D, L, n, mu, rho, B))
        inlet = next(x for x in m.x_names if x.startswith("p:"))[2:]
        lm = linearize(m, "none", f"flow:{inlet}", [f"p:{inlet}"])
        Z = lm.freqresp(freqs) * 1e6  # Pa per m^3/s
        fn = sorted(r["fn_hz"] for r in lm.pole_table(states="fluid"))
        row = {"lumps": n}
        for k in (1, 2, 5, 10):
            row[f"res{k}_err_pct"] = (abs(fn[k - 1] - k * f1) / (k * f1) * 100
                                      if len(fn) >= k else float("nan"))
        for k, fk in zip(check_k, check_f, strict=True):
            i = int(np.argmin(np.abs(freqs - fk)))
            row[f"Z_err_pct_at_{k}f1"] = float(abs(Z[i] - Ze[i]) / abs(Ze[i]) * 100)
        rows.append(row)
    return rows


def rig_convergence(rig: Rig, factors=(1, 2, 3, 4, 6, 8), valves: str = "B-open",
                    band_hz: float = 200.0, poles: int = 4) -> list[dict]:
    """Slowest poles and frequency response as every segment's lump count is multiplied.

    ``response_change_pct``: the largest change of ``|x_c/Q|`` up to ``band_hz`` to the next
    factor, relative to the DC gain (NaN for the last).
    """
    freqs = np.logspace(0, np.log10(band_hz), 60)
    out = []
    for k in factors:
        lm = linear_model(rig, valves, "charge", options=ModelOptions(lump_factor=k))
        out.append({"factor": k, "states": lm.n,
                    "slowest_poles_hz": [r["fn_hz"] for r in lm.pole_table(poles)],
                    "H": np.abs(lm.freqresp(freqs))})
    for a, b in zip(out, out[1:] + [None], strict=True):
        a["response_change_pct"] = (float(np.abs(a["H"] - b["H"]).max() / a["H"][0] * 100)
                                    if b is not None else float("nan"))
    for r in out:
        r.pop("H")
    return out
