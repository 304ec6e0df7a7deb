"""The variational planner and the grasp gait: dynamics, time scaling, constraints, paper results."""

from __future__ import annotations

import json
import math
import re

import casadi as ca
import numpy as np
import pytest

from graspgait.models.task import Task, TaskError
from oracles import reintegrate
from graspgait.models.dynamics import finger_disk_rhs
from graspgait.planner.grasp import (InfeasibleTaskError, PlannerOptions, build_problem, phase_grid, plan,
                                     plan_grasp_gait)
from graspgait.planner.ocp import HS_EXPORT_REFINE, Problem, solve, transcribe
from graspgait.models.state import (CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, PHI, PHI_DOT,
                                    STATE_NAMES)
from graspgait.planner.ocp import Status
from graspgait.planner.planfile import (PlanFileError, from_json_dict,
                            load_plan, save_plan, to_json_dict)

# plan.json promises: a converged plan meets every constraint at every knot to this, in SI units.
KNOT_CONSTRAINT_TOL = 1e-6
# Issue acceptance: max constraint violation of the default NLP solution.
NLP_VIOLATION_TOL = 1e-8
PAPER_SWITCH_TIMES_S = (3.22, 7.01)  # paper §4.1
PAPER_SWITCH_TOL_S = 0.05  # the paper's figures carry two decimals and its discretisation is unknown
# Re-integrating u(t) by RK4 through the rigid-contact model must land within this of the planned angle:
# Hermite–Simpson's own error at 30 elements per phase is a few thousandths of a degree.
REINTEGRATION_TOL_DEG = 0.01


def _fd_cartesian_check(task, x, u, F, h=1e-4):
    """Finger accelerations and disk acceleration by central differences of Cartesian positions."""
    xs = ca.SX.sym("x", 10)
    f = ca.Function("f", [xs], [finger_disk_rhs(task, xs, ca.DM(u), ca.DM(F))])

    def rk4(x0, dt):
        k1 = np.asarray(f(x0)).ravel()
        k2 = np.asarray(f(x0 + dt / 2 * k1)).ravel()
        k3 = np.asarray(f(x0 + dt / 2 * k2)).ravel()
        k4 = np.asarray(f(x0 + dt * k3)).ravel()
        return x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    xp, xm = rk4(x, h), rk4(x, -h)

    def cart(xx, i):
        r, th = xx[FINGER[i].r], xx[FINGER[i].theta]
        return np.array([r * math.cos(th), r * math.sin(th)])

    acc = {i: (cart(xp, i) - 2 * cart(x, i) + cart(xm, i)) / h**2 for i in FINGERS}
    phi_dd = (xp[PHI] - 2 * x[PHI] + xm[PHI]) / h**2
    return acc, phi_dd


def test_dynamics_match_eqs_17_18_by_finite_differences():
    """m·p̈ = u − F for each finger (eq. 18) and I·φ̈ = Σ (R e_r) × F (eq. 17), in Cartesian form."""
    task = Task(disk_inertia_kgm2=0.7, finger_mass_kg=(1.3, 0.8))
    rng = np.random.default_rng(0)
    fd_tol = 1e-5  # central differences at h = 1e-4 s: O(h²) truncation and O(eps/h²) round-off
    for _ in range(5):
        x = np.zeros(len(STATE_NAMES))
        x[PHI], x[PHI_DOT] = rng.uniform(-1, 1, 2)
        for i in FINGERS:
            f = FINGER[i]
            x[f.r], x[f.theta] = rng.uniform(1.0, 1.3), CONE_AXIS_RAD[i] + rng.uniform(-0.3, 0.3)
            x[f.r_dot], x[f.theta_dot] = rng.uniform(-1, 1, 2)
        u, F = rng.normal(size=4), rng.normal(size=4)
        acc, phi_dd = _fd_cartesian_check(task, x, u, F)
        for i in FINGERS:
            np.testing.assert_allclose(task.finger_mass_kg[i - 1] * acc[i], u[FINGER[i].u] - F[FINGER[i].f],
                                       atol=fd_tol * 10)
        R = task.disk_radius_m
        torque = sum(R * (math.cos(x[FINGER[i].theta]) * F[FINGER[i].fy] - math.sin(x[FINGER[i].theta]) * F[FINGER[i].fx])
                     for i in FINGERS)
        assert abs(task.disk_inertia_kgm2 * phi_dd - torque) < fd_tol * 10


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


def test_time_scaling_s_to_t(default_plan):
    """Paper §3.2: s_i = i/(N+1) at the switches and t linear in s with slope (N+1)(t_{i+1} − t_i)."""
    task = default_plan.task
    nlp = transcribe(build_problem(task), "hermite-simpson")
    res = nlp.solve()
    P = task.n_switches + 1
    bt = np.concatenate([[0.0], res.switch_times, [task.duration_s]])
    for j in range(P):
        m = res.phase == j
        assert abs(res.s[m][0] - j / P) < 1e-12 and abs(res.s[m][-1] - (j + 1) / P) < 1e-12
        slope = P * (bt[j + 1] - bt[j])
        # the paper's form: t = (N+1)(t_{i+1} − t_i) s + (i+1) t_i − i t_{i+1}
        np.testing.assert_allclose(res.t[m], slope * res.s[m] + (j + 1) * bt[j] - j * bt[j + 1], atol=1e-9)


def test_default_plan_converges_with_paper_behaviour(default_plan):
    p = default_plan
    assert p.ok and p.max_violation <= NLP_VIOLATION_TOL
    x = p.x
    deg = np.degrees
    a = deg(p.task.workspace_half_angle_rad)
    ph = [x[p.phase == j] for j in range(3)]
    assert deg(ph[0][-1, 7] - ph[0][0, 7]) >= 12.0, "phase 1: finger 2 turns the disk at least 12°"
    assert abs(deg(ph[0][-1, 3]) - (-a)) <= 3.0, "phase 1: finger 1 ends within 3° of its lower edge"
    assert deg(ph[1][-1, 0] - ph[1][0, 0]) >= 24.0, "phase 2: finger 1 turns the disk at least 24°"
    assert abs(x[-1, PHI] - p.task.rotation_rad) < KNOT_CONSTRAINT_TOL and abs(x[-1, PHI_DOT]) < KNOT_CONSTRAINT_TOL


def test_default_plan_constraints_at_every_knot(default_plan):
    """Friction cone, minimum normal force, workspace, clearance, sticking contact, at every collocation
    point (Hermite–Simpson element knots and midpoints: every HS_EXPORT_REFINE/2-th exported row; the
    rows between are the transcription's interpolation)."""
    p, task = default_plan, default_plan.task
    Rc, R, a = task.contact_radius_m, task.disk_radius_m, task.workspace_half_angle_rad
    x, F = p.x, p.contact_force
    for i in FINGERS:
        assert np.all(np.abs(x[:, FINGER[i].theta] - CONE_AXIS_RAD[i]) <= a + KNOT_CONSTRAINT_TOL)
    bounds = np.concatenate([[0.0], p.switch_times, [task.duration_s]])
    for j in range(task.n_switches + 1):
        rows = np.flatnonzero(p.phase == j)
        m = rows[::HS_EXPORT_REFINE // 2]
        c, f = FINGER[task.contact_finger(j)], FINGER[3 - task.contact_finger(j)]
        th = x[m, c.theta]
        Fx, Fy = F[m, c.fx], F[m, c.fy]
        Fn, Ft = -(Fx * np.cos(th) + Fy * np.sin(th)), -Fx * np.sin(th) + Fy * np.cos(th)
        tau = (p.t[m] - bounds[j]) / (bounds[j + 1] - bounds[j])
        opts = PlannerOptions()
        floor = p.solver["contact_floor_N"]
        # the noise floor is sized from the plan's peak input (PlannerOptions.noise_sigmas·σ)
        assert floor == pytest.approx(opts.noise_sigmas * opts.force_noise_fraction * p.solver["floor_peak_input_N"])
        # min_normal_force_N holds except where the force is unloaded toward a lift-off, and even there
        # the finger still pushes with at least the noise floor
        unloading = (tau > 1 - opts.unload_fraction) & (j < task.n_switches)
        assert np.all(Fn[~unloading] >= task.min_normal_force_N - KNOT_CONSTRAINT_TOL)
        assert np.all(Fn >= min(floor, task.min_normal_force_N) - KNOT_CONSTRAINT_TOL)
        assert np.all(np.abs(Ft) <= task.friction_coefficient * Fn + KNOT_CONSTRAINT_TOL)
        assert np.all(np.abs(F[m, f.f]) <= KNOT_CONSTRAINT_TOL), "free finger exerts no force"
        np.testing.assert_allclose(x[m, c.r], Rc, atol=KNOT_CONSTRAINT_TOL)
        np.testing.assert_allclose(Rc * x[m, c.theta_dot], R * x[m, PHI_DOT], atol=KNOT_CONSTRAINT_TOL)
        # the clearance bump spans the phase between its departure and approach windows (sized from the
        # guessed phase length), zero with zero slope at their edges
        guess = task.duration_s / (task.n_switches + 1)
        lo, hi = (opts.departure_window_s / guess if j > 0 else 0.0), opts.approach_window_s / guess
        sb = np.clip((tau - lo) / (1 - lo - hi), 0.0, 1.0)
        clear = Rc + task.clearance_m * (4 * sb * (1 - sb)) ** 2
        assert np.all(x[m, f.r] >= clear - KNOT_CONSTRAINT_TOL)
        # the free finger is really clear mid-phase (not just touching)
        mid = (tau > 0.25) & (tau < 0.75)
        assert np.all(x[m, f.r][mid] > Rc + task.clearance_m / 2)
        # guarded landing: the free finger reaches the rim at the phase's end moving in at v_n
        assert m[-1] == rows[-1]  # the phase's last row is a knot
        assert x[m, f.r][-1] == pytest.approx(Rc, abs=KNOT_CONSTRAINT_TOL)
        assert x[m, f.r_dot][-1] == pytest.approx(-task.landing_speed_m_s, abs=KNOT_CONSTRAINT_TOL)
    # each switch is a duplicated knot with equal state, but for the landing finger's radial speed,
    # which the plastic impact takes from -v_n to 0
    assert task.landing_speed_m_s > 0
    for j, ts in enumerate(p.switch_times, start=1):
        k = np.flatnonzero(np.abs(p.t - ts) < 1e-12)
        assert len(k) == 2 and p.phase[k[1]] == p.phase[k[0]] + 1 and p.t[k[0]] == p.t[k[1]] == ts
        col = FINGER[task.contact_finger(j)].r_dot
        assert x[k[0], col] == pytest.approx(-task.landing_speed_m_s, abs=KNOT_CONSTRAINT_TOL)
        assert x[k[1], col] == pytest.approx(0.0, abs=KNOT_CONSTRAINT_TOL)
        same = [i for i in range(len(STATE_NAMES)) if i != col]
        np.testing.assert_allclose(x[k[0], same], x[k[1], same], atol=KNOT_CONSTRAINT_TOL)
    assert np.all(np.diff(p.t) >= 0) and p.t[0] == 0 and abs(p.t[-1] - task.duration_s) < 1e-12
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(p.u)) and np.all(np.isfinite(F))


def test_reintegration_through_rigid_contact_model(default_plan):
    t, x = reintegrate(default_plan)
    assert abs(t[-1] - default_plan.task.duration_s) < 1e-9
    err = abs(math.degrees(x[-1, PHI] - default_plan.x[-1, PHI]))
    assert err <= REINTEGRATION_TOL_DEG


def test_plan_json_round_trip_and_spec_keys(default_plan, tmp_path):
    path = tmp_path / "plan.json"
    save_plan(default_plan, path)
    d = json.loads(path.read_text())
    for key in ("format", "task", "modes", "switch_times", "t", "phase", "state_names", "x", "input_names", "u",
                "u_interpolation", "contact_force_names", "contact_force", "cost", "solver"):
        assert key in d
    assert d["format"] == "graspgait.plan/1"
    assert d["state_names"] == list(STATE_NAMES) and d["input_names"] == list(INPUT_NAMES)
    assert d["contact_force_names"] == list(CONTACT_FORCE_NAMES)
    assert d["modes"] == ["D1", "D2", "D1"] and len(d["switch_times"]) == 2
    for key in ("disk_radius_m", "disk_inertia_kgm2", "finger_mass_kg", "tip_radius_m", "workspace_half_angle_rad",
                "friction_coefficient", "min_normal_force_N", "rotation_rad", "duration_s"):
        assert key in d["task"]
    assert len(d["task"]["finger_mass_kg"]) == 2
    for key in ("name", "status", "iterations", "solve_time_s", "transcription", "elements_per_phase"):
        assert key in d["solver"]
    assert len(d["x"]) == len(d["t"]) == len(d["u"]) == len(d["contact_force"]) == len(d["phase"])
    back = load_plan(path)
    assert back == default_plan
    np.testing.assert_array_equal(back.x, default_plan.x)
    assert back.sample("phi", 5.0) == pytest.approx(default_plan.sample("phi", 5.0))


def test_plan_file_columns_read_by_name(default_plan):
    d = to_json_dict(default_plan)
    # reorder the state columns and add an extra one: readers go by name
    order = list(reversed(range(len(STATE_NAMES))))
    d["state_names"] = [STATE_NAMES[i] for i in order] + ["extra"]
    d["x"] = [[row[i] for i in order] + [0.0] for row in d["x"]]
    np.testing.assert_array_equal(from_json_dict(d).x, default_plan.x)


@pytest.mark.parametrize("mutate, fragment", [
    (lambda d: d.pop("x"), "lacks required keys"),
    (lambda d: d.update(format="graspgait.plan/99"), "unknown plan format"),
    (lambda d: d["x"][3].__setitem__(0, float("nan")), "NaN"),
    (lambda d: d["u"].pop(), "rows, expected"),
    (lambda d: d["task"].update(disk_radius_m=-1.0), "disk_radius_m"),
])
def test_bad_plan_files_are_rejected(default_plan, tmp_path, mutate, fragment):
    d = to_json_dict(default_plan)
    mutate(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(PlanFileError, match=fragment) as e:
        load_plan(path)
    assert "\n" not in str(e.value)


def test_determinism_identical_plans(default_plan, tmp_path):
    """Two solves of the same task give the same plan.json, apart from wall-clock figures in 'solver'."""
    again = plan_grasp_gait(Task(), PlannerOptions())
    a, b = to_json_dict(default_plan), to_json_dict(again)
    for d in (a, b):
        d["solver"] = {k: v for k, v in d["solver"].items() if not k.endswith("_time_s") and not k.startswith("t_proc")}
    assert json.dumps(a) == json.dumps(b)


def test_paper_constraint_set_reproduces_switch_times():
    p = plan_grasp_gait(Task(), PlannerOptions(constraints="paper"))
    assert p.ok
    for got, want in zip(p.switch_times, PAPER_SWITCH_TIMES_S):
        assert abs(got - want) <= PAPER_SWITCH_TOL_S


def test_one_switch_infeasible_at_15_deg_feasible_at_25():
    with pytest.raises(InfeasibleTaskError, match=r"at most 2·alpha.*try --switches 2"):
        plan_grasp_gait(Task(n_switches=1))
    p = plan_grasp_gait(Task(n_switches=1, workspace_half_angle_rad=math.radians(25)))
    assert p.ok and p.modes == ("D1", "D2") and abs(p.x[-1, PHI] - math.radians(60)) < KNOT_CONSTRAINT_TOL


def test_frictionless_fingers_are_refused_before_solving_unless_the_paper_set_drops_the_cone():
    """With μ = 0 the realistic set allows no tangential force, and the normal force has no torque about
    the disk's centre: no switch count turns it, so neither a count nor 'auto' reaches the solver."""
    task = Task(friction_coefficient=0.0)
    for switches in (None, "auto"):
        with pytest.raises(InfeasibleTaskError, match=r"friction coefficient 0.*--friction > 0"):
            plan(task, switches=switches)
    assert plan_grasp_gait(task, PlannerOptions(constraints="paper", elements=6)).ok


def test_too_few_elements_for_the_landing_windows_names_a_count_that_fits():
    """Long phases with too few elements: the grading from the guarded landings' windows fills the
    phase. The message names the fewest elements whose grid fits every phase, and that count plans."""
    task = Task()
    with pytest.raises(InfeasibleTaskError, match=r"with 3 elements per phase.*use --elements (\d+)") as e:
        [phase_grid(task, PlannerOptions(elements=3), j) for j in range(task.n_switches + 1)]
    enough = int(re.search(r"--elements (\d+)", str(e.value)).group(1))
    grids = [phase_grid(task, PlannerOptions(elements=enough), j) for j in range(task.n_switches + 1)]
    assert all(np.all(np.diff(g) > 0) and g[0] == 0.0 and g[-1] == 1.0 for g in grids)
    with pytest.raises(InfeasibleTaskError, match=r"use --elements"):
        [phase_grid(task, PlannerOptions(elements=enough - 1), j) for j in range(task.n_switches + 1)]
    # a phase shorter than twice its windows cannot be graded at any count: the message says so instead
    with pytest.raises(InfeasibleTaskError, match=r"too short for the .* windows"):
        phase_grid(task.replace(duration_s=0.3), PlannerOptions(), 1)


@pytest.mark.parametrize("field, value", [
    ("finger_mass_kg", (1.0, 0.0)), ("disk_radius_m", 0.0), ("workspace_half_angle_rad", math.radians(90)),
    ("workspace_half_angle_rad", 0.0), ("friction_coefficient", -0.1), ("rotation_rad", 0.0),
    ("rotation_rad", 100.0), ("duration_s", -1.0), ("disk_inertia_kgm2", float("nan")), ("n_switches", -1),
])
def test_task_validation_names_field_value_and_range(field, value):
    with pytest.raises(TaskError) as e:
        Task(**{field: value})
    msg = str(e.value)
    assert field in msg and "allowed" in msg


@pytest.mark.slow
def test_augmented_lagrangian_reaches_ipopt_solution(default_plan):
    """The paper's own solver, from the same initial guess, converges to IPOPT's plan (~10 s)."""
    al = plan_grasp_gait(Task(), PlannerOptions(solver="auglag"))
    assert al.ok, al.message
    assert np.max(np.abs(al.switch_times - default_plan.switch_times)) <= 0.01  # s, issue acceptance
    assert abs(al.cost - default_plan.cost) <= 0.005 * default_plan.cost  # 0.5 %, issue acceptance
    assert al.max_violation <= NLP_VIOLATION_TOL


def test_closed_form_sticking_force_solves_the_contact_conditions():
    """The closed-form sticking force equals the one solved numerically from r̈ = 0, (R+ρ)θ̈ = Rφ̈."""
    from graspgait.models.dynamics import sticking_contact_force
    from oracles import rigid_contact_force

    task = Task(disk_inertia_kgm2=0.7, finger_mass_kg=(1.3, 0.8))
    rng = np.random.default_rng(1)
    for finger in (1, 2):
        for _ in range(5):
            x = rng.normal(size=10)
            x[2], x[6] = 1.01 + abs(x[2]), 1.01 + abs(x[6])
            u = rng.normal(size=4)
            closed = np.asarray(ca.DM(sticking_contact_force(task, ca.DM(x), ca.DM(u), finger))).ravel()
            # round-off of a 2×2 solve on O(1) numbers
            np.testing.assert_allclose(closed, rigid_contact_force(task, x, u, finger), atol=1e-12)
