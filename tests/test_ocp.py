"""The general multi-phase planner against analytic optima: both transcriptions on the double
integrator, constraints by value, a free switch time, reset maps, graded grids, parameter sensitivities,
exact switch knots, failure diagnostics, and the kernel assembly against the flat one."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from graspgait.planner.grasp import LINEAR_SOLVER_OPTIONS
from graspgait.planner.ocp import Problem, Status, solve, transcribe

TRANSCRIPTIONS = ("hermite-simpson", "trapezoid")
# Both transcriptions integrate ẋ = u exactly when u is constant over each phase (the optima below), so
# what is left is IPOPT's convergence: tol 1e-9 on the scaled KKT conditions.
SOLVE_TOL = 1e-6
# Constraint rows and bounds hold to IPOPT's constraint tolerance (1e-10) and the bound push-off.
ROW_TOL = 1e-8
# A converged plan meets its constraints at every knot to this (SI units), as plan.json promises.
KNOT_TOL = 1e-6

# Two phases on [0, T]: ẋ = u; phase A costs ½u² + c_A per second, phase B ½·w·u²; x(0) = 0, x(T) = 1.
T_S, W, C_A = 2.0, 4.0, 0.375
# With durations d and T − d the split of the displacement D gives J(d) = D²w / (2(T + (w−1)d)) + c_A·d,
# minimal where (T + (w−1)d)² = D²w(w−1)/(2c_A): d* = 2/3 s, J* = 0.75, u = 1 in A and 1/4 in B.
D_STAR, J_STAR, U_A, U_B = 2.0 / 3.0, 0.75, 1.0, 0.25


def two_phase(c_a=C_A, w=W, t_final=T_S, elements=10, reset=None, params=False):
    """The two-phase problem above (optionally with c_A, the jump and T as parameters)."""
    ocp = Problem(["x"], ["u"], [], 0.0, t_final)
    syms = {}
    if params:
        syms = {"c_a": ocp.parameter("c_a", c_a), "T": ocp.parameter("T", t_final)}
        c_a = syms["c_a"]
        ocp.t_final = syms["T"]
    a = ocp.add_phase("A", lambda x, u, z: u, lambda x, u, z: 0.5 * u[0] ** 2 + c_a, elements=elements)
    b = ocp.add_phase("B", lambda x, u, z: u, lambda x, u, z: 0.5 * w * u[0] ** 2, elements=elements)
    ocp.link_phases(reset)
    ocp.subject_to_initial(lambda pt: pt.x)
    ocp.subject_to_final(lambda pt: pt.x - 1.0)
    # a guess on the straight line x = t/T, each phase half the time
    a.set_guess(lambda tau: (0.5 * tau, np.full(tau.size, 1.0 / T_S), np.zeros((tau.size, 0))))
    b.set_guess(lambda tau: (0.5 + 0.5 * tau, np.full(tau.size, 1.0 / T_S), np.zeros((tau.size, 0))))
    ocp.set_switch_guess([1.0])
    return ocp, a, b, syms


def phase_rows(r, j):
    return r.phase == j


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
def test_free_switch_time_matches_analytic_optimum(tr):
    ocp, *_ = two_phase()
    r = solve(ocp, tr)
    assert r.status is Status.SOLVED
    assert abs(r.switch_times[0] - D_STAR) < SOLVE_TOL
    assert abs(r.cost - J_STAR) < SOLVE_TOL
    np.testing.assert_allclose(r.u[r.phase == 0, 0], U_A, atol=SOLVE_TOL)
    np.testing.assert_allclose(r.u[r.phase == 1, 0], U_B, atol=SOLVE_TOL)


def _constrained_optimum(x_min=0.9):
    """J*(d) with x(t1) = x_min forced (the B-phase bound is active at the switch), minimised over d by
    a dense grid and golden-section refinement (an oracle independent of the planner)."""
    def J(d):
        return x_min**2 / (2 * d) + C_A * d + W * (1 - x_min) ** 2 / (2 * (T_S - d))

    grid = np.linspace(0.01, T_S - 0.01, 20001)
    d = grid[np.argmin(J(grid))]
    lo, hi = d - 1e-3, d + 1e-3
    g = (math.sqrt(5) - 1) / 2
    for _ in range(80):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        lo, hi = (lo, b) if J(a) < J(b) else (a, hi)
    d = (lo + hi) / 2
    return d, J(d)


CASES = {
    "A unbounded": lambda a, b: b.bound("x", 0.9),
    "A loosely bounded": lambda a, b: (a.bound("x", -10.0, 10.0), b.bound("x", 0.9)),
    "path constraints of one name": lambda a, b: (a.subject_to_path("x_limit", lambda p: p["x"] - 10.0, "<="),
                                                  b.subject_to_path("x_limit", lambda p: 0.9 - p["x"], "<=")),
}


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
@pytest.mark.parametrize("case", list(CASES))
def test_phase_b_constraint_holds_at_every_point(tr, case):
    """Phase B asks x >= 0.9; the unconstrained optimum has x(t1) = 2/3, so the
    constraint is active at B's first point, whatever phase A imposes there under whatever name."""
    ocp, a, b, _ = two_phase()
    CASES[case](a, b)
    r = solve(ocp, tr)
    assert r.status is Status.SOLVED, r.message
    xb = r.x[r.phase == 1, 0]
    assert np.all(xb >= 0.9 - ROW_TOL), f"x = {xb.min():.4f} at a phase-B point"
    assert abs(xb[0] - 0.9) < SOLVE_TOL  # active where B starts
    d, J = _constrained_optimum()
    assert abs(r.switch_times[0] - d) < SOLVE_TOL and abs(r.cost - J) < SOLVE_TOL


def test_bounds_meeting_at_a_switch_are_intersected():
    ocp, a, b, _ = two_phase()
    a.bound("x", -10.0, 10.0)
    b.bound("x", 0.9, 20.0)
    nlp = transcribe(ocp, "trapezoid")
    lb, ub = nlp.bounds()
    shared = nlp.xi[0][0, -1]
    assert shared == nlp.xi[1][0, 0], "the switch knot's state is one variable"
    assert (lb[shared], ub[shared]) == (0.9, 10.0)


def test_identical_rows_at_a_switch_are_imposed_once_and_others_kept():
    """A state-only constraint both phases impose identically holds once at the shared knot; one that
    differs in value (another bound, or one that reads the input) is imposed by both."""
    def count(fa, fb):
        ocp, a, b, _ = two_phase(elements=4)
        a.subject_to_path("floor", fa, "<=")
        b.subject_to_path("floor", fb, "<=")
        base, *_ = two_phase(elements=4)
        return transcribe(ocp, "trapezoid").ng - transcribe(base, "trapezoid").ng

    npts = 5  # trapezoid, 4 elements: 5 points per phase
    same = lambda p: -1.0 - p["x"]  # noqa: E731
    assert count(same, same) == 2 * npts - 1
    assert count(same, lambda p: -2.0 - p["x"]) == 2 * npts
    assert count(lambda p: -1.0 - p["x"] - p["u"], lambda p: -1.0 - p["x"] - p["u"]) == 2 * npts


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
def test_reset_map_jump_matches_analytic_optimum(tr):
    """x(t1⁺) = x(t1⁻) + 0.5: u need only cover D = 0.5, so with c_A = 0.09375 the same algebra gives
    d* = 2/3 s, J* = 0.1875, u = 0.5 in A and 0.125 in B, and x jumps from 1/3 to 5/6."""
    jump = 0.5
    ocp, *_ = two_phase(c_a=0.09375, reset=lambda j, x: x + jump)
    r = solve(ocp, tr)
    assert r.status is Status.SOLVED, r.message
    assert abs(r.switch_times[0] - D_STAR) < SOLVE_TOL and abs(r.cost - 0.1875) < SOLVE_TOL
    k = np.flatnonzero(r.phase == 1)[0]
    assert abs(r.x[k - 1, 0] - 1 / 3) < SOLVE_TOL and abs(r.x[k, 0] - 5 / 6) < SOLVE_TOL
    assert r.t[k - 1] == r.t[k] == r.switch_times[0]


def test_reset_map_that_keeps_a_component_shares_its_variable():
    """A reset that changes only the velocity keeps the position one variable across the switch."""
    ocp = Problem(["p", "v"], ["u"], [], 0.0, 1.0)
    for name in ("A", "B"):
        ocp.add_phase(name, lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2, elements=6)
    ocp.link_phases(lambda j, x: ca.vertcat(x[0], 0.5 * x[1]))
    ocp.subject_to_initial(lambda pt: pt.x)
    ocp.subject_to_final(lambda pt: pt.x - ca.DM([1.0, 0.0]))
    nlp = transcribe(ocp)
    assert nlp.xi[0][0, -1] == nlp.xi[1][0, 0] and nlp.xi[0][1, -1] != nlp.xi[1][1, 0]
    r = nlp.solve()
    assert r.status is Status.SOLVED
    k = np.flatnonzero(r.phase == 1)[0]
    assert abs(r.x[k, 1] - 0.5 * r.x[k - 1, 1]) < ROW_TOL and r.x[k, 0] == r.x[k - 1, 0]


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
def test_sensitivities_match_envelope_theorem(tr):
    """dJ/dc_A = d* (envelope theorem) and dJ/dT = −D²w/(2(T + (w−1)d*)²) = −1/8; T enters through the
    last phase's end time and the switch time's upper bound."""
    ocp, _, _, syms = two_phase(params=True)
    r = solve(ocp, tr)
    assert r.status is Status.SOLVED
    assert abs(r.sensitivity["c_a"] - D_STAR) < 1e-6
    assert abs(r.sensitivity["T"] - (-1.0 / 8.0)) < 1e-6


def test_parametric_nlp_serves_every_parameter_value():
    """One transcription, solved at other parameter values, gives those values' optimum."""
    ocp, _, _, _ = two_phase(params=True)
    nlp = transcribe(ocp, "trapezoid")
    for c_a in (0.2, 0.375, 0.6):
        d = (math.sqrt(W * (W - 1) / (2 * c_a)) - T_S) / (W - 1)
        r = nlp.solve(p=[c_a, T_S])
        assert r.status is Status.SOLVED and abs(r.switch_times[0] - d) < SOLVE_TOL
    assert len(nlp._solvers) == 1


def test_mumps_workspace_changes_no_arithmetic():
    """The planner's MUMPS workspace is a memory setting, chosen for speed (fewer fresh pages per
    factorisation): every solve is the same to the last bit with IPOPT's own, ten times larger."""
    ocp, _, _, _ = two_phase(elements=30)
    nlp = transcribe(ocp, "hermite-simpson")
    assert LINEAR_SOLVER_OPTIONS["ipopt.mumps_mem_percent"] < 1000
    ours, stock = nlp.solve(options=LINEAR_SOLVER_OPTIONS), nlp.solve(options={**LINEAR_SOLVER_OPTIONS,
                                                                               "ipopt.mumps_mem_percent": 1000})
    assert ours.status is stock.status is Status.SOLVED
    assert ours.stats["iterations"] == stock.stats["iterations"]
    np.testing.assert_array_equal(ours.x, stock.x)
    np.testing.assert_array_equal(ours.u, stock.u)
    np.testing.assert_array_equal(ours.switch_times, stock.switch_times)


def test_switch_knots_are_exact_and_times_never_decrease():
    """The two rows of a switch carry exactly the switch time, over random switch times and grids."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        P = int(rng.integers(2, 5))
        t_final = float(rng.uniform(0.3, 20.0))
        ocp = Problem(["x"], ["u"], [], 0.0, t_final)
        for j in range(P):
            ocp.add_phase(f"P{j}", lambda x, u, z: u, lambda x, u, z: 0.5 * u[0] ** 2, elements=int(rng.integers(1, 9)))
        ocp.link_phases()
        nlp = transcribe(ocp, rng.choice(TRANSCRIPTIONS))
        w = nlp.initial_guess()
        w[nlp.T_idx] = np.sort(rng.uniform(0, t_final, P - 1))
        r = nlp.result(w, 0.0, 0.0, Status.SOLVED, "", {})
        assert np.all(np.diff(r.t) >= 0)
        for j, ts in enumerate(r.switch_times):
            last, first = np.flatnonzero(r.phase == j)[-1], np.flatnonzero(r.phase == j + 1)[0]
            assert r.t[last] == ts and r.t[first] == ts
        assert r.t[0] == 0.0 and r.t[-1] == t_final


def test_kernel_assembly_matches_flat_graph_derivatives():
    """Jacobian and Hessian of the Lagrangian assembled from kernels equal CasADi's derivatives of the
    flat graph at random points (round-off of the same arithmetic in another order)."""
    ocp = Problem(["p", "v"], ["u"], ["z"], 0.0, 3.0)
    k = ocp.parameter("k", 1.7)
    for name, s in (("A", 1.0), ("B", -1.0)):
        ph = ocp.add_phase(name, lambda x, u, z, s=s: ca.vertcat(x[1], s * k * ca.sin(x[0]) + u[0] * x[1] + z[0]),
                           lambda x, u, z: 0.5 * u[0] ** 2 + x[0] ** 2 * x[1] ** 2, elements=5)
        ph.set_outputs(lambda x, u: ca.cos(x[0]) * u[0])
        ph.subject_to_path("c", lambda p: ca.vertcat(p["p"] * p["u"] - p.tau * p.duration, p.dot("v") ** 2 - 4), "<=")
        ph.bound("p", -2.0, lambda tau: 2.0 + tau)
    ocp.link_phases(lambda j, x: ca.vertcat(x[0], -x[1]))
    ocp.subject_to_initial(lambda pt: pt.x - ca.DM([0.1, 0.0]))
    nlp = transcribe(ocp, "hermite-simpson", compile=False)
    fns = nlp.functions()
    w, p, f, g = nlp.flat_functions()
    lam_f, lam_g = ca.SX.sym("lf"), ca.SX.sym("lg", g.numel())
    lag = lam_f * f + ca.dot(lam_g, g)
    ref = ca.Function("ref", [w, p, lam_f, lam_g], [f, g, ca.jacobian(g, w), ca.triu(ca.hessian(lag, w)[0]),
                                                   ca.gradient(f, w), ca.gradient(lag, p)])
    rng = np.random.default_rng(3)
    for _ in range(3):
        wv, pv = rng.normal(size=nlp.nw), np.array([1.7])
        lf, lg = rng.normal(), rng.normal(size=nlp.ng)
        F, G, J, H, gf, gp = (ca.DM(a).full() for a in ref(wv, pv, lf, lg))
        Jk = ca.DM(fns["gg_jac_g"](wv, pv)[1]).full()
        Hk = ca.DM(fns["gg_hess_l"](wv, pv, lf, lg)).full()
        gfk = ca.DM(fns["gg_grad_f"](wv, pv)[1]).full()
        gpk = ca.DM(fns["adj1_gg_nlp"](wv, pv, 0, 0, lf, lg)[1]).full()
        scale = 1 + np.abs(H).max()
        np.testing.assert_allclose(Jk, J, atol=1e-12 * (1 + np.abs(J).max()))
        np.testing.assert_allclose(Hk, H, atol=1e-12 * scale)
        np.testing.assert_allclose(gfk, gf, atol=1e-12 * (1 + np.abs(gf).max()))
        np.testing.assert_allclose(gpk, gp, atol=1e-12 * (1 + np.abs(gp).max()))


def test_failed_solve_names_phase_constraint_time_and_size():
    """An infeasible requirement: the message names the worst row, its phase and time, and its size."""
    ocp, a, b, _ = two_phase()
    b.subject_to_path("ceiling", lambda p: p["x"] - 0.5, "<=")  # x(T) = 1 cannot hold
    r = solve(ocp, "trapezoid", options={"ipopt.max_iter": 50})
    assert r.status is not Status.SOLVED
    assert r.worst["phase"] == "B" and r.worst["violation"] > 0.1
    assert 0.0 <= r.worst["time_s"] <= T_S
    assert "violated by" in r.message and "phase 1" in r.message and "t =" in r.message
    assert r.x.shape[0] == r.t.shape[0]  # the last iterate is kept


# --- the double integrator: both transcriptions against the analytic optimum ---------------------------
def test_double_integrator_matches_analytic_solution():
    """min ½∫u², (0,0) → (1,0) in 1 s has u = 6 − 12t and J = 6; Hermite–Simpson is exact here."""
    for tr in ("hermite-simpson", "trapezoid"):
        ocp = Problem(["p", "v"], ["u"], [], 0.0, 1.0)
        ocp.add_phase("only", lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2, elements=10)
        ocp.subject_to_initial(lambda pt: pt.x - np.array([0.0, 0.0]))
        ocp.subject_to_final(lambda pt: pt.x - np.array([1.0, 0.0]))
        r = solve(ocp, tr)
        assert r.status is Status.SOLVED
        # the trapezoid's piecewise-linear u is off by O(h·|u̇|) ≈ 0.1 s × 12 N/s/3 at the ends
        tol = 1e-6 if tr == "hermite-simpson" else 0.5
        np.testing.assert_allclose(r.u[:, 0], 6 - 12 * r.t, atol=tol)
        assert abs(r.cost - 6.0) < (1e-6 if tr == "hermite-simpson" else 0.05 * 6.0)  # trapezoid: O(h²) ≈ 4%


# --- reset maps and graded grids ----------------------------------------------------------------------
def _impact_problem(grid=None, reset=True):
    """A point mass x'' = u in two phases with a fixed switch window: it must reach x = 1 at the switch
    and stop there with a plastic impact (v -> 0 by the reset), then reach x = 2 at rest at t = 2."""
    ocp = Problem(["x", "v"], ["u"], [], 0.0, 2.0, min_phase_duration=0.5)
    f = lambda x, u, z: ca.vertcat(x[1], u[0])  # noqa: E731
    L = lambda x, u, z: 0.5 * u[0] ** 2  # noqa: E731
    p0 = ocp.add_phase("a", f, L, elements=8, grid=grid)
    p1 = ocp.add_phase("b", f, L, elements=8, grid=grid)
    p0.subject_to_end("arrive", lambda p: p["x"] - 1.0)
    p0.subject_to_end("impact_speed", lambda p: p["v"] - 0.5)  # it hits at 0.5 m/s
    ocp.link_phases((lambda j, x: ca.vertcat(x[0], 0)) if reset else None)
    ocp.subject_to_initial(lambda pt: pt.x - np.array([0.0, 0.0]))
    ocp.subject_to_final(lambda pt: pt.x - np.array([2.0, 0.0]))
    ocp.set_switch_guess([1.0])
    return ocp, p1


def test_reset_map_jumps_only_its_component_and_meets_the_optimum():
    ocp, _ = _impact_problem()
    r = solve(ocp, "hermite-simpson")
    assert r.status is Status.SOLVED
    k = np.flatnonzero(np.diff(r.phase) == 1)[0]
    assert r.t[k] == r.t[k + 1] == r.switch_times[0]
    assert r.x[k, 1] == pytest.approx(0.5, abs=KNOT_TOL) and r.x[k + 1, 1] == pytest.approx(0.0, abs=KNOT_TOL)
    assert r.x[k, 0] == pytest.approx(r.x[k + 1, 0], abs=KNOT_TOL) == pytest.approx(1.0, abs=KNOT_TOL)
    # The analytic optimum: with fixed end states each phase's energy-optimal path is a cubic (which
    # Hermite-Simpson represents exactly), so only the switch time is left to choose.
    def cost_a(T):  # from rest at 0 to x = 1 moving at 0.5 m/s: x = a t² + b t³
        A = np.array([[T**2, T**3], [2 * T, 3 * T**2]])
        a, b = np.linalg.solve(A, [1.0, 0.5])
        ts = np.linspace(0, T, 20001)
        return 0.5 * np.trapezoid((2 * a + 6 * b * ts) ** 2, ts)

    def cost_b(T):
        return 6.0 * 1.0**2 / T**3  # ½∫u² of the rest-to-rest cubic over distance 1
    Ts = np.linspace(0.5, 1.5, 2001)
    best = min(Ts, key=lambda T: cost_a(T) + cost_b(2.0 - T))
    assert r.switch_times[0] == pytest.approx(best, abs=2e-3)  # the grid of candidate switch times is 5e-4 s
    assert r.cost == pytest.approx(cost_a(best) + cost_b(2.0 - best), rel=1e-4)


def test_continuity_without_reset_map():
    ocp, _ = _impact_problem(reset=False)
    r = solve(ocp, "hermite-simpson")
    assert r.status is Status.SOLVED  # x = 1 at 0.5 m/s at the switch, continuing through it
    k = np.flatnonzero(np.diff(r.phase) == 1)[0]
    np.testing.assert_allclose(r.x[k], r.x[k + 1], atol=KNOT_TOL)


def test_graded_grid_keeps_hermite_simpson_exact_on_the_double_integrator():
    """min ½∫u², (0,0) -> (1,0) in 1 s has u = 6 - 12t, J = 6: exact for Hermite-Simpson on any grid."""
    grid = np.array([0.0, 0.01, 0.03, 0.07, 0.2, 0.5, 0.8, 0.95, 1.0])
    ocp = Problem(["p", "v"], ["u"], [], 0.0, 1.0)
    ocp.add_phase("only", lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2, grid=grid)
    ocp.subject_to_initial(lambda pt: pt.x - np.array([0.0, 0.0]))
    ocp.subject_to_final(lambda pt: pt.x - np.array([1.0, 0.0]))
    r = solve(ocp, "hermite-simpson")
    assert r.status is Status.SOLVED and abs(r.cost - 6.0) < 1e-6
    np.testing.assert_allclose(r.u[:, 0], 6 - 12 * r.t, atol=1e-6)
    assert set(np.round(grid, 12)) <= set(np.round(r.t, 12))  # the knots are the grid


def test_bad_grid_is_refused():
    from graspgait.planner.ocp import ProblemError

    ocp = Problem(["p"], ["u"], [], 0.0, 1.0)
    with pytest.raises(ProblemError, match="grid"):
        ocp.add_phase("x", lambda x, u, z: u, grid=[0.0, 0.6, 0.5, 1.0])
