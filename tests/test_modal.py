"""Modal integration at fixed valve states (pzh.modal) against tight IDAS references."""

import casadi as ca
import numpy as np
import pytest

from pzh import modal
from pzh.drives import Drive, triangular_charge
from pzh.modal import kernels, remainder
from pzh.modal import run as run_mod
from pzh.modal import steps as steps_mod
from pzh.model import ModelOptions, build_model
from pzh.rig import load_rig
from pzh.simulate import TIGHT, SimulationError, SolverOptions, simulate

MODAL = SolverOptions(method="modal")
IDAS = SolverOptions(method="idas")


def _errors(r, ref):
    """Max error of x_c [um] and of every state relative to the largest state range."""
    scale = np.ptp(ref.x, axis=1).max()
    return np.abs(r.xc_um - ref.xc_um).max(), np.abs(r.x - ref.x).max() / scale


def test_linear_unit_is_exact_on_a_coarse_grid(rig):
    """Fixed chamber volumes and the linear air law make the unit linear: the modal solution
    is exact at any step, here 20 points per cycle at 50 Hz (IDAS needs thousands of steps)."""
    m = build_model(rig, ModelOptions(volumes="fixed"))
    d = triangular_charge(50.0, 6.5e-3, cycles=3, points_per_cycle=20)
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    r = simulate(m, d, "one-sided-B", solver=MODAL)
    assert r.method == "modal"
    e_xc, e_all = _errors(r, ref)
    assert np.ptp(ref.xc_um) > 30  # a real stroke
    assert e_xc < 1e-5 and e_all < 1e-6


def test_linear_unit_conserves_volume(rig):
    """sum C dp = swept volume (fixed volumes, linear law) to round-off under the modal method."""
    m = build_model(rig, ModelOptions(volumes="fixed"))
    r = simulate(m, triangular_charge(50.0, 6.5e-3, cycles=1.5), "none", solver=MODAL)
    Cf = ca.Function("C", [m.x, m.p], [m.node_capacitance])
    C = np.asarray(Cf(r.x[:, 0], m.params())).ravel()
    nq = sum(1 for n in m.x_names if n.startswith("q:"))
    compression = C @ (r.x[nq:nq + C.size] * 1e6)
    net = m.network
    A_p, A_A, A_B = (net.piston_area(k) for k in ("pump", "cylinder.A", "cylinder.B"))
    swept = A_p * r.state("x_p") + (A_A - A_B) * r.state("x_c")
    scale = np.abs(A_p * r.state("x_p")).max()
    assert scale > 1e-9
    assert np.abs(compression - swept).max() < 1e-9 * scale


@pytest.mark.parametrize("valves", ["one-sided-B", "one-sided-A", "none", "both"])
def test_default_rig_matches_tight_idas_better_than_idas_default(rig, valves):
    """Moving chamber volumes make four rows nonlinear; iterated, by their step moments and
    with the global error estimate held to 10x the tolerances, the modal result is closer to
    a tight reference than IDAS at the same tolerances."""
    m = build_model(rig)
    d = triangular_charge(50.0, 6.5e-3, cycles=4)
    ref = simulate(m, d, valves, solver=TIGHT)
    r = simulate(m, d, valves)  # auto: modal at a fixed valve state
    assert r.method == "modal"
    idas = simulate(m, d, valves, solver=IDAS)
    e_xc, e_all = _errors(r, ref)
    i_xc, i_all = _errors(idas, ref)
    assert e_xc < 0.01 and e_all < 0.01
    assert e_xc <= i_xc + 1e-6 and e_all <= i_all


def test_single_ended_rig_and_more_lumps():
    for rig, opts in ((load_rig("nasser2000-single-ended"), ModelOptions()),
                      (load_rig(), ModelOptions(lump_factor=2))):
        m = build_model(rig, opts)
        d = triangular_charge(30.0, 6.5e-3, cycles=3)
        ref = simulate(m, d, "one-sided-B", solver=TIGHT)
        e_xc, e_all = _errors(simulate(m, d, "one-sided-B", solver=MODAL), ref)
        assert e_xc < 0.01 and e_all < 0.01, rig.name


def test_voltage_control(rig):
    m = build_model(rig, ModelOptions(control="voltage"))
    t = np.linspace(0.0, 0.06, 601)
    v = 400.0 * (1 - 2 * np.abs(((t * 50.0) % 1.0) - 0.5))  # triangular 0-400-0 V at 50 Hz
    d = Drive(t=t, w=v, kind="voltage")
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    e_xc, e_all = _errors(simulate(m, d, "one-sided-B", solver=MODAL), ref)
    assert np.ptp(ref.xc_um) > 1
    assert e_xc < 0.01 and e_all < 0.01


def test_irregular_grid(rig):
    """A recorded drive with uneven sample times: the grid splits into runs of equal steps."""
    rng = np.random.default_rng(3)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.5e-4, 1.5e-4, 600)])
    q = 3.25e-3 * (1 - np.cos(2 * np.pi * 40.0 * t))
    m = build_model(rig)
    d = Drive(t=t, w=q, kind="charge")
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    e_xc, e_all = _errors(simulate(m, d, "one-sided-B", solver=MODAL), ref)
    assert e_xc < 0.01 and e_all < 0.01


def test_rest_stays_at_rest_exactly(rig):
    m = build_model(rig)
    t = np.linspace(0, 0.05, 101)
    r = simulate(m, Drive(t=t, w=np.zeros_like(t), kind="charge"), "one-sided-B", solver=MODAL)
    assert np.abs(r.x).max() < 1e-12


def test_strong_nonlinearity_falls_back_to_idas(rig):
    """The polytropic law near the pressure floor does not contract: auto hands the run to
    IDAS (and says so); method='modal' refuses with a clear error. (So does a stack that
    starts charged with the unit at rest: a force step.)"""
    m = build_model(rig, ModelOptions(pumping=True))
    d = triangular_charge(50.0, 6.5e-3, cycles=2)
    r = simulate(m, d, "one-sided-B")
    assert r.method == "idas" and r.fallback
    with pytest.raises(SimulationError, match="method='idas'"):
        simulate(m, d, "one-sided-B", solver=MODAL)


def test_modal_needs_a_fixed_valve_state(rig):
    m = build_model(rig, ModelOptions(pumping=True))
    with pytest.raises(ValueError, match="fixed valve state"):
        simulate(m, triangular_charge(5.0, 6.5e-3, cycles=1), "offset25", solver=MODAL)


def test_tight_tolerances_use_idas(rig):
    m = build_model(rig)
    r = simulate(m, triangular_charge(50.0, 6.5e-3, cycles=1), "one-sided-B",
                 solver=SolverOptions(rtol=1e-8, atol=1e-8))
    assert r.method == "idas"


def test_phi_functions_against_their_integrals():
    """phi_k(s) = int_0^1 e^((1-u) s) u^(k-1)/(k-1)! du, on both sides of the series' switch
    at |s| = 1, and the compiled point version the same."""
    from math import factorial

    from scipy.integrate import quad

    s = np.array([1e-9, 0.3 - 0.2j, -0.99, 1.01j, -2.0 + 5.0j, -40.0 + 300.0j, 3.0])
    phi = modal.phi_functions(s, 5)
    for i, si in enumerate(s):
        for k in range(1, 6):
            def part(u, k=k, si=si, take=np.real):
                return take(np.exp((1 - u) * si) * u ** (k - 1) / factorial(k - 1))

            re = quad(part, 0, 1, limit=400)[0]
            im = quad(lambda u, part=part: part(u, take=np.imag), 0, 1, limit=400)[0]
            assert abs(phi[k, i] - (re + 1j * im)) < 1e-10 * max(1.0, abs(re + 1j * im))
        assert np.allclose(kernels.phi_at(complex(si)), phi[:, i], rtol=1e-12, atol=1e-14)


def test_compiled_sweep_matches_the_plain_loop_and_the_exact_solution():
    """The numba kernel against the same loop in Python (two step classes, some modes with a
    shifted exponent), and both against z' = (lam + eps) z + g(t) solved by quadrature on one
    step, moments included."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(0)
    M, n = 5, 40
    lam = np.array([-30.0 + 2e4j, -5e3 + 0j, -800.0 + 9e3j, -50.0 + 3e5j, -1.0 + 10j])
    h = np.where(rng.random(n) > 0.6, 1e-4, 5e-5)
    steps = steps_mod.Steps.of(h, lam)
    eps = (rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))) * 300.0
    shifted = np.array([True, False, True, True, False])
    eps[~shifted] = 0.0
    g0 = rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))
    dg = rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))
    z0 = rng.normal(size=M) + 1j * rng.normal(size=M)
    forcing = steps_mod.Forcing(g0=g0, dg=dg, shift=steps_mod.Shift(eps=eps, shifted=shifted))
    S1, mom1 = steps_mod.sweep(steps, forcing, z0, moments=True)
    S2, mom2 = np.empty_like(S1), np.empty_like(mom1)
    kernels.sweep_loop(steps.phi, lam, steps.cls, h, eps, shifted, g0, dg, z0, S2, mom2, True)
    assert np.allclose(S1, S2, rtol=1e-12, atol=1e-12)
    assert np.allclose(mom1, mom2, rtol=1e-12, atol=1e-12)
    j = 7  # one step by quadrature: the end state and the means of u^q z
    for m in range(M):
        a = lam[m] + (eps[m, j] if shifted[m] else 0.0)
        z_start = S1[m, j] + 1j * S1[M + m, j]

        def rhs(t, y, a=a, m=m):
            z = y[0] + 1j * y[1]
            u = t / h[j]
            dz = a * z + g0[m, j] + u * dg[m, j]
            out = [dz.real, dz.imag]
            for q in range(3):
                out += [(u ** q * z).real / h[j], (u ** q * z).imag / h[j]]
            return out

        sol = solve_ivp(rhs, (0, h[j]), [z_start.real, z_start.imag] + [0.0] * 6,
                        rtol=1e-12, atol=1e-14, method="DOP853")
        y = sol.y[:, -1]
        assert abs(y[0] + 1j * y[1] - (S1[m, j + 1] + 1j * S1[M + m, j + 1])) < 1e-9
        for q in range(3):
            assert abs(y[2 + 2 * q] + 1j * y[3 + 2 * q]
                       - (mom1[q, m, j] + 1j * mom1[q, M + m, j])) < 1e-9


def test_violent_drive_refines_the_steps(rig):
    """A square charge with one-sample edges (65 A for 0.1 ms) rings the lumps hard: the error
    estimate shortens the steps, and the result is still closer to the reference than IDAS's
    at the same tolerances."""
    m = build_model(rig)
    t = np.linspace(0.0, 0.2, 2001)
    d = Drive(t=t, w=6.5e-3 * (((t * 10.0) % 1.0) > 0.5), kind="charge")
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    r = simulate(m, d, "one-sided-B", solver=MODAL)
    assert "refinements" in r.solver
    idas = simulate(m, d, "one-sided-B", solver=IDAS)
    assert _errors(r, ref)[0] < _errors(idas, ref)[0]


def _wrms(X, ref, solver):
    """IDAS's weighted RMS norm of the error, its largest value over the grid."""
    w = solver.rtol * np.abs(ref).max(axis=1) + solver.atol
    return float(np.sqrt((((X - ref) / w[:, None]) ** 2).mean(axis=0)).max())


@pytest.mark.parametrize("freq, valves", [(50.0, "one-sided-B"), (90.0, "one-sided-B"),
                                          (50.0, "both")])
def test_error_estimate_is_honest(rig, freq, valves):
    """The global error estimate (exact everywhere) against the true global error (tight IDAS
    reference) on steps of up to 800 us (the default), 200 us and single 100 us intervals:
    never below half the truth (measured 0.61-2.3, docs/numerics.md; at 1.6 ms it falls to
    0.24 at 30 Hz), and the accepted run's true error within twice the bound."""
    from pzh.valves import input_grid, make_schedule

    m = build_model(rig)
    d = triangular_charge(freq, 6.5e-3, cycles=4)
    ref = simulate(m, d, valves, solver=TIGHT).x
    opts = SolverOptions()
    t, U, _ = input_grid(d, make_schedule(valves, rig, freq, float(d.t[-1])))
    runs = modal.unrefined_runs(m, t, U, m.rest_state()[0], m.params(), (8e-4, 2e-4, 1e-5),
                                opts.atol, opts.rtol)
    for h_max, run in zip((8e-4, 2e-4, 1e-5), runs, strict=True):
        true = _wrms(run.X, ref, opts)
        assert true > 0.5  # an error worth estimating
        assert run.error >= 0.5 * true, (h_max, run.error, true)
    r = simulate(m, d, valves)
    assert r.method == "modal"
    assert _wrms(r.x, ref, opts) <= 2 * modal.ModalOptions().error_factor


def test_lump_ringing_does_not_alias(rig):
    """30 Hz on an 83 us grid: sampling the moving-volume remainder at the step ends aliased
    the 11.98 kHz lump mode to 18 Hz (0.37 um in x_c, every local error test passed); by its
    step moments the error is four orders smaller."""
    m = build_model(rig)
    d = triangular_charge(30.0, 6.5e-3, cycles=3, points_per_cycle=400)
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    r = simulate(m, d, "one-sided-B", solver=MODAL)
    assert np.abs(r.xc_um - ref.xc_um).max() < 1e-3


def test_steps_group_equal_intervals_up_to_the_drive_corners():
    """Equal intervals at one drive rate are one step, never longer than h_max and never
    across a corner (a change of rate) or a subdivided interval."""
    h = np.full(20, 1e-4)
    rate = np.where(np.arange(20) < 10, 1.0, -1.0)  # a corner after interval 10
    sub = np.ones(20, dtype=int)
    sub[15] = 3
    span = steps_mod.groups(h, rate, sub, 4e-4)
    assert span.sum() == 20
    first = np.flatnonzero(span)
    assert list(span[first]) == [4, 4, 2, 4, 1, 1, 4]
    for i, k in zip(first, span[first], strict=True):
        assert np.ptp(rate[i:i + k]) == 0 and h[i:i + k].sum() <= 4e-4 * (1 + 1e-9)
        assert k == 1 or sub[i:i + k].max() == 1


def test_points_inside_a_step_are_as_good_as_its_ends(rig):
    """Eight grid intervals taken as one step (800 us): the grid points inside it (part
    steps of the same integrator) are no less accurate than the steps' ends."""
    from pzh.valves import input_grid, make_schedule

    m = build_model(rig)
    d = triangular_charge(50.0, 6.5e-3, cycles=4)
    ref = simulate(m, d, "one-sided-B", solver=TIGHT)
    r = simulate(m, d, "one-sided-B", solver=MODAL)
    steps = r.solver_stats["steps"]
    assert steps <= (d.t.size - 1) / 7  # groups of up to eight intervals were taken
    t, U, _ = input_grid(d, make_schedule("one-sided-B", rig, 50.0, float(d.t[-1])))
    h = np.diff(t)
    span = steps_mod.groups(h, U[0], np.ones(h.size, dtype=int), modal.ModalOptions().h_max)
    ends = np.zeros(t.size, dtype=bool)
    ends[0] = True
    ends[np.flatnonzero(span) + span[np.flatnonzero(span)]] = True
    assert ends.sum() == steps + 1
    err = np.abs(r.x - ref.x).max(axis=0) / np.ptp(ref.x, axis=1).max()
    assert err[~ends].max() <= 3 * err[ends].max() + 1e-9
    assert err.max() < 1e-3


def test_anderson_step_is_exact_for_a_linear_map_along_one_direction():
    """A fixed-point map x -> K x + b whose error lies along one eigenvector of K: one secant
    step from two passes lands on the fixed point, where plain iteration is off by K^2."""
    rng = np.random.default_rng(3)
    Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    K = Q @ np.diag([-0.55, 0.3, 0.2, 0.1, 0.05, 0.0]) @ Q.T
    b = rng.normal(size=6)
    fixed = np.linalg.solve(np.eye(6) - K, b)

    def G(x):
        return K @ x + b

    x0 = fixed + 0.7 * Q[:, 0]  # the error along the slowest direction
    x1 = G(x0)
    mixed = remainder.anderson([(x0, G(x0)), (x1, G(x1))])
    assert np.abs(G(x1) - fixed).max() > 0.1  # plain: 0.7 * 0.55^2
    assert np.abs(mixed - fixed).max() < 1e-12
    # a diverging iteration (the two-stage baseline's switching stages) is not mixed: the
    # last pass's moments go on, and the next pass's test raises ModalError
    huge = np.full(6, 1e300)
    with np.errstate(over="ignore", invalid="ignore"):
        out = remainder.anderson([(x0, G(x0)), (x1, huge)])
    assert out is not None and np.array_equal(out, huge)


def test_fixed_point_holds_its_tolerance_with_more_lumps():
    """With 4x lumps the piston's end lump is a quarter the size and the remainder's
    iteration contracts slowly after a fast first step (x_c corrections 0.51, 0.0059, -0.0029
    um): the iteration must not stop on the first ratio (it did: 3 passes, x_c 3x the
    tolerance off)."""
    m = build_model(load_rig(), ModelOptions(lump_factor=4))
    d = triangular_charge(50.0, 6.5e-3, cycles=10)
    ref = simulate(m, d, solver=TIGHT)
    r = simulate(m, d, solver=MODAL)
    # x_c's scale is 1 um: the tolerance on its fixed point is atol um
    assert r.method == "modal"
    assert np.abs(r.xc_um - ref.xc_um).max() < MODAL.atol


@pytest.mark.slow
def test_a_first_mixed_pass_that_overshoots_does_not_end_the_iteration():
    """8x lumps, 1 s at 50 Hz: the first Anderson-mixed pass raises the change (0.020 ->
    0.038 in the states the remainder reads) before it falls to 0.00078; the iteration must
    go on rather than hand the run to IDAS (about 20x the time). Its accuracy at 8x is
    measured by benchmarks/fixed_point.py (6.3e-4 um over 10 cycles, docs/numerics.md)."""
    m = build_model(load_rig(), ModelOptions(lump_factor=8))
    r = simulate(m, triangular_charge(50.0, 6.5e-3, cycles=50), solver=MODAL)
    assert r.method == "modal", r.solver
    assert r.solver_stats["passes"] <= 8


def test_concurrent_runs_on_one_model_keep_their_own_scratch(rig):
    """Scratch arrays are kept on the model between runs (fresh pages cost more than some
    loops); two threads simulating on one model at once must not share them."""
    from concurrent.futures import ThreadPoolExecutor

    m = build_model(rig)
    drives = [triangular_charge(50.0, a, cycles=4) for a in (6.5e-3, 3.0e-3, 5.0e-3, 2.0e-3)]
    serial = [simulate(m, d, solver=MODAL).x for d in drives]
    # a run in a worker thread, alone or beside another, differs from the main thread's in
    # the last bits (up to 1.9e-14 of the states measured, though every loop is independent
    # per mode); shared scratch arrays would mix two runs' states: differences of the
    # states' own size.
    with ThreadPoolExecutor(max_workers=2) as pool:
        for _ in range(2):
            together = list(pool.map(lambda d: simulate(m, d, solver=MODAL).x, drives))
            for a, b in zip(serial, together, strict=True):
                assert np.abs(a - b).max() < 1e-12 * np.abs(a).max()
    assert not np.array_equal(serial[0], serial[1])


def test_modes_left_out_of_the_output_stay_within_their_share(rig, monkeypatch):
    """The weakest modes are left out of the states on the grid only as far as their bound
    allows: with 2x lumps some are (the lines' fast modes), and every state stays within
    output_share x atol of the states built from every mode."""
    from pzh.valves import input_grid, make_schedule

    m = build_model(rig, ModelOptions(lump_factor=2))
    d = triangular_charge(50.0, 6.5e-3, cycles=4)
    t, U, _ = input_grid(d, make_schedule("one-sided-B", rig, 50.0, float(d.t[-1])))
    x0, p, h = m.rest_state()[0], m.params(), np.diff(t)
    u_ref = U[:, 0].copy()
    u_ref[0] = 0.0
    form = modal.modal_form(m, x0, u_ref, p)
    sub = np.ones(h.size, dtype=int)
    plan = modal.StepPlan.on(h, U[0], modal.ModalOptions().h_max, sub)
    used = []
    spy = run_mod.output_modes

    def count(*args):
        out = spy(*args)
        used.append(out.size)
        return out

    monkeypatch.setattr(run_mod, "output_modes", count)
    share = modal.ModalOptions().output_share
    runs = [run_mod.run_on(m, form, t, U, x0, plan, 1e-3, 1e-5, 30, output_share=s)
            for s in (0.0, share)]
    assert used[0] == form.lam.size and used[1] < 0.8 * form.lam.size
    assert np.abs(runs[1].X - runs[0].X).max() <= share * 1e-3


def test_run_traces_the_fixed_point_pass_by_pass(rig):
    """ModalRun.trace holds the states the remainder reads at the run's end after every pass:
    one row per pass, the last pass's change there no larger than its largest change over the
    run, and the last row the returned states."""
    from pzh.valves import input_grid, make_schedule

    m = build_model(rig)
    d = triangular_charge(50.0, 6.5e-3, cycles=4)
    t, U, _ = input_grid(d, make_schedule("one-sided-B", rig, 50.0, float(d.t[-1])))
    run = modal.integrate(m, t, U, m.rest_state()[0], m.params(), 1e-3, 1e-5)
    assert run.trace.shape == (run.passes, run.need.size)
    assert np.abs(run.trace[-1] - run.trace[-2]).max() <= run.change
    assert np.abs(run.trace[0] - run.trace[1]).max() > 10 * run.change  # linear -> nonlinear
    # (the output leaves out modes worth at most output_share x atol)
    assert np.allclose(run.trace[-1], run.X[run.need, -1], rtol=0,
                       atol=modal.ModalOptions().output_share * 1e-3)


def test_points_inside_steps_match_the_part_step_formula():
    """The dense output against z(u h) = phi_0(u s) z + u h (phi_1(u s) g0 + u phi_2(u s) dg)
    evaluated directly, for unshifted and shifted modes (s = (lam + eps) h, eps changing
    from step to step: the shifted modes' exponential is carried along each step), on steps
    of two lengths and fractions i/k."""
    rng = np.random.default_rng(7)
    M, n = 5, 6
    lam = np.array([-3e2 + 8e4j, -1e3 + 2e5j, -50.0 + 0j, -2e3 + 4e3j, -10 + 1e5j])
    h = np.where(np.arange(n) % 2 == 0, 8e-4, 4e-4)
    steps = steps_mod.Steps.of(h, lam)
    eps = (rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))) * 50.0
    shifted = np.array([True, False, False, True, True])
    g0 = rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))
    dg = rng.normal(size=(M, n)) + 1j * rng.normal(size=(M, n))
    S = rng.normal(size=(2 * M, n + 1))
    k = 4
    step = np.repeat(np.arange(n), k)
    frac = np.tile(np.arange(k) / k, n)  # 0 (the step's start), 1/4, 1/2, 3/4
    forcing = steps_mod.Forcing(g0=g0, dg=dg, shift=steps_mod.Shift(eps=eps, shifted=shifted))
    out = steps_mod.inner(steps, forcing, S, step, frac, np.empty((2 * M, step.size)))
    z0 = S[:M] + 1j * S[M:]
    for i, (j, u) in enumerate(zip(step, frac, strict=True)):
        s = (lam + np.where(shifted, eps[:, j], 0.0)) * h[j] * u
        p = modal.phi_functions(s, 2)
        want = p[0] * z0[:, j] + u * h[j] * (p[1] * g0[:, j] + u * p[2] * dg[:, j])
        np.testing.assert_allclose(out[:M, i] + 1j * out[M:, i], want, rtol=1e-11, atol=1e-14)
