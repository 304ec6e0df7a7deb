"""The grasp gait's planning on the paper's task: the paper's behaviour and switch times, every
constraint at every collocation point, a re-integration through a rigid-contact model, guarded landings,
sensitivities against finite differences, reachability and `switches="auto"`, infeasible tasks refused
before solving, failure diagnostics, the task's validation, and the paper's augmented Lagrangian solver."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from conftest import SMALL
from graspgait.models.state import CONE_AXIS_RAD, FINGER, FINGERS, PHI, PHI_DOT, STATE_NAMES
from graspgait.models.task import MAX_SWITCHES, Task, TaskError
from graspgait.planner import grasp
from graspgait.models.dynamics import dynamics_function, landing_push_N
from graspgait.planner.grasp import (PEAK_FORCE_RESOLVE_RTOL, SENSITIVITY_FIELDS, InfeasibleTaskError, PlannerOptions,
                                     build_problem, peak_input_estimate_N, peak_input_N, phase_grid, plan,
                                     plan_grasp_gait)
from graspgait.planner.ocp import HS_EXPORT_REFINE, Status, transcribe
from graspgait.planner.planfile import Plan, from_json_dict, to_json_dict
from oracles import reintegrate

# plan.json promises: a converged plan meets every constraint at every knot to this, in SI units.
KNOT_CONSTRAINT_TOL = 1e-6
# The largest constraint violation of a converged default plan (IPOPT's tolerance on the scaled NLP).
NLP_VIOLATION_TOL = 1e-8
PAPER_SWITCH_TIMES_S = (3.22, 7.01)  # paper §4.1
PAPER_SWITCH_TOL_S = 0.05  # the paper's figures carry two decimals and its discretisation is unknown
# Re-integrating u(t) by RK4 through the rigid-contact model must land within this of the planned angle:
# Hermite–Simpson's own error at 30 elements per phase is a few thousandths of a degree.
REINTEGRATION_TOL_DEG = 0.01
# Relative step of the central differences: J is smooth in each field while the active set stays put;
# its truncation error is O(h²)·J''' ~ 1e-6 relative, and IPOPT's cost error (~1e-11 at tol 1e-9)
# divided by the step (1e-3 × the field) stays below 1e-7, both far inside the 2 % asked of the
# recorded sensitivities.
FD_REL_STEP = 1e-3
SENSITIVITY_RTOL = 0.02


# --- the default plan: the paper's behaviour, its constraints, an independent re-integration ----------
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


def test_time_scaling_s_to_t():
    """Paper §3.2: s_i = i/(N+1) at the switches and t linear in s with slope (N+1)(t_{i+1} − t_i)
    (a property of the transcription, so the coarse grid shows it as well as the default one)."""
    task = Task()
    nlp = transcribe(build_problem(task, SMALL), "hermite-simpson")
    res = nlp.solve()
    P = task.n_switches + 1
    bt = np.concatenate([[0.0], res.switch_times, [task.duration_s]])
    for j in range(P):
        m = res.phase == j
        assert abs(res.s[m][0] - j / P) < 1e-12 and abs(res.s[m][-1] - (j + 1) / P) < 1e-12
        slope = P * (bt[j + 1] - bt[j])
        # the paper's form: t = (N+1)(t_{i+1} − t_i) s + (i+1) t_i − i t_{i+1}
        np.testing.assert_allclose(res.t[m], slope * res.s[m] + (j + 1) * bt[j] - j * bt[j + 1], atol=1e-9)


# --- guarded landings ------------------------------------------------------------------------------------
def test_peak_input_estimate_bounds_the_plan_and_spares_the_second_solve(default_plan):
    """The first solve's floor is sized from a lower bound of the peak input (f_min, or the landing push
    of a finger that lands at a switch); on the default plan it is within the re-solve tolerance, so the
    plan keeps it."""
    task, opts = default_plan.task, PlannerOptions()
    est = peak_input_estimate_N(task, opts)
    assert est == pytest.approx(max(task.min_normal_force_N,
                                    landing_push_N(opts.landing_push_s_inv, 1.0, task.landing_speed_m_s)))
    assert est <= peak_input_N(default_plan.u) <= est * (1 + PEAK_FORCE_RESOLVE_RTOL)
    assert default_plan.solver["floor_peak_input_N"] == est
    assert peak_input_estimate_N(task.replace(landing_speed_m_s=0.0), opts) == task.min_normal_force_N


def test_guarded_plan_windows_hold_at_their_points(default_plan):
    """In the approach window before each landing the free finger moves with the rim and pushes in; in
    the departure window after each lift-off it moves with the rim and is pulled out."""
    p, task, opts = default_plan, default_plan.task, PlannerOptions()
    R, Rc = task.disk_radius_m, task.contact_radius_m
    xd = np.asarray(dynamics_function(task).map(len(p.t))(p.x.T, p.u.T, p.contact_force.T)).T
    bounds = np.concatenate([[0.0], p.switch_times, [task.duration_s]])
    floor = p.solver["contact_floor_N"]
    scale = (task.duration_s / (task.n_switches + 1))  # the windows are sized from the guessed phase length
    for j in range(task.n_switches + 1):
        m = np.flatnonzero(p.phase == j)
        # the collocation points (knots and midpoints) among the exported points: HS_EXPORT_REFINE rows
        # per element, the knot first and the midpoint halfway
        col = np.sort(np.concatenate([m[::HS_EXPORT_REFINE], m[HS_EXPORT_REFINE // 2::HS_EXPORT_REFINE]]))
        i_free = 3 - task.contact_finger(j)
        free, mass = FINGER[i_free], task.finger_mass_kg[i_free - 1]
        t, x, a = p.t[col], p.x[col], xd[col]
        tau = (t - bounds[j]) / (bounds[j + 1] - bounds[j])
        approach = (tau > 1 - opts.approach_window_s / scale) & (tau < 1)
        # the guard at full strength: its ramp counts seconds before the landing
        full = approach & ((1 - tau) * (bounds[j + 1] - bounds[j]) <= opts.approach_window_s / 2)
        assert full.sum() >= 3
        # pushed in with 0.8 of the most that lets it descend through the window (m·v_n/(0.75·window)),
        # so it is still descending where the window begins, and never touches the rim before the end
        push = 0.8 * mass * task.landing_speed_m_s / (0.75 * opts.approach_window_s)
        assert np.all(mass * a[full, free.r_dot] <= -push + KNOT_CONSTRAINT_TOL)
        assert np.all(x[approach, free.r_dot] < 0)
        assert np.all(x[approach, free.r] > Rc)
        assert np.abs(Rc * x[approach, free.theta_dot] - R * x[approach, PHI + 1]).max() < KNOT_CONSTRAINT_TOL
        if j > 0:
            depart = (tau > 0) & (tau < opts.departure_window_s / scale)
            assert depart.sum() >= 3
            assert np.abs(Rc * x[depart, free.theta_dot] - R * x[depart, PHI + 1]).max() < KNOT_CONSTRAINT_TOL
            assert mass * a[np.flatnonzero(tau == 0)[0], free.r_dot] >= floor - KNOT_CONSTRAINT_TOL  # pulled out
            # the finger that has just landed presses hard enough not to rebound
            c_i = task.contact_finger(j)
            c = FINGER[c_i]
            k0 = col[np.flatnonzero(tau == 0)[0]]
            fn0 = -(p.contact_force[k0, c.fx] * math.cos(p.x[k0, c.theta])
                    + p.contact_force[k0, c.fy] * math.sin(p.x[k0, c.theta]))
            assert fn0 >= landing_push_N(opts.landing_push_s_inv, task.finger_mass_kg[c_i - 1], task.landing_speed_m_s) - KNOT_CONSTRAINT_TOL


# --- sensitivities ---------------------------------------------------------------------------------------
def test_sensitivities_match_central_differences(small_plan):
    """Each recorded dJ/d(field) is within 2 % of a central difference of the optimal cost (of the same
    NLP: the coarse grid's, whose solves are a fraction of the default one's)."""
    base = small_plan.task
    assert set(small_plan.sensitivity) == set(SENSITIVITY_FIELDS)
    for field in SENSITIVITY_FIELDS:
        v = getattr(base, field)
        h = FD_REL_STEP * abs(v)
        jp = plan_grasp_gait(base.replace(**{field: v + h}), SMALL)
        jm = plan_grasp_gait(base.replace(**{field: v - h}), SMALL)
        assert jp.ok and jm.ok
        fd = (jp.cost - jm.cost) / (2 * h)
        got = small_plan.sensitivity[field]
        assert abs(got - fd) <= SENSITIVITY_RTOL * abs(fd), f"{field}: {got} against {fd}"


# --- reach, switch counts and tasks refused before solving ------------------------------------------------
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


# --- switches="auto" and the one reach test ---------------------------------------------------------
def _boundary_alphas_rad(rotation_rad: float, task: Task) -> list[float]:
    """Workspace half-angles at which n switches just reach the rotation, and a hair either side."""
    k = task.disk_radius_m / task.contact_radius_m
    out = []
    for n in range(1, 5):
        a = rotation_rad / (1 + 2 * n) * k
        out += [a * (1 - 1e-12), a, a * (1 + 1e-12), a * (1 - 2e-9), a * (1 + 2e-9)]
    return out


@pytest.mark.parametrize("rotation_deg", [60.0, 100.0])
def test_auto_switches_only_solves_counts_the_reach_test_admits(monkeypatch, rotation_deg):
    """At and around every reach boundary, `plan(switches="auto")` hands the solver only counts that
    `check_reachable` accepts, starting at Task.min_switches() (alpha = 11.881188118811881, on the
    boundary for 60°, once died with a traceback)."""
    solved: list[int] = []

    def fake_solve(task, options, **_kw):
        grasp.check_reachable(grasp.planning_task(task, options))  # must not raise
        solved.append(task.n_switches)
        return dataclass_plan_stub(task)

    def dataclass_plan_stub(task):
        return Plan(status=Status.FAILED, message="stub", task=task, switch_times=np.zeros(task.n_switches),
                    t=np.zeros(2), phase=np.zeros(2, int), x=np.zeros((2, 10)), u=np.zeros((2, 4)),
                    contact_force=np.zeros((2, 4)), cost=0.0, solver={})

    monkeypatch.setattr(grasp, "plan_grasp_gait", fake_solve)
    base = Task(rotation_rad=math.radians(rotation_deg))
    for alpha in _boundary_alphas_rad(base.rotation_rad, base):
        try:
            task = base.replace(workspace_half_angle_rad=alpha)
        except TaskError:  # a task the validator refuses is fine, a crash in the planner is not
            continue
        solved.clear()
        p = grasp.plan(task, switches="auto")
        first = task.min_switches()
        assert solved == list(range(first, min(first + grasp.AUTO_EXTRA_COUNTS, MAX_SWITCHES) + 1))
        assert not p.ok and "no switch count gave a plan" in p.message
        assert all(task.reaches(n) for n in solved) and not any(task.reaches(n) for n in range(first))


# --- failures ---------------------------------------------------------------------------------------------
def test_failed_grasp_solve_names_where_and_keeps_last_iterate(tmp_path):
    """Stopped early, the plan says which constraint of which phase is violated when, and by how much;
    it keeps the last iterate and plan.json records where."""
    p = plan_grasp_gait(Task(), PlannerOptions(solver_options=(("ipopt.max_iter", 3),)))
    assert p.status is Status.MAX_ITERATIONS and not p.ok
    w = p.solver["worst_violation"]
    assert w["phase"] in p.modes and w["violation"] > 1e-6 and 0.0 <= w["time_s"] <= p.task.duration_s
    assert w["constraint"] in p.message and f"{w['violation']:.2e}" in p.message and "t =" in p.message
    assert p.x.shape == (p.t.size, 10) and np.all(np.isfinite(p.x))
    assert p.sensitivity == {}, "no sensitivities from an unconverged solve"
    back = from_json_dict(json.loads(json.dumps(to_json_dict(p))))
    assert back.solver["worst_violation"] == w and back.status is Status.MAX_ITERATIONS


# --- the task ---------------------------------------------------------------------------------------------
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


def test_landing_speed_field_validated_and_defaults_for_old_files():
    with pytest.raises(TaskError, match="landing_speed_m_s"):
        Task(landing_speed_m_s=-0.001)
    d = Task().to_dict()
    assert d["landing_speed_m_s"] == Task().landing_speed_m_s > 0
    del d["landing_speed_m_s"]
    assert Task.from_dict(d).landing_speed_m_s == 0.0  # files from before guarded landings: no impact


# --- the paper's solver -------------------------------------------------------------------------------
AUGLAG_ELEMENTS = 8
"""Main elements per phase for the paper's solver: the default task's formulation (guarded landings and
their graded windows included) on a grid coarser than the default 30; of the grids tried (6 to 15), the
one it solves fastest."""


def test_augmented_lagrangian_reaches_ipopt_solution():
    """The paper's own solver, from the same initial guess, converges to IPOPT's plan of the same NLP:
    switch times within 10 ms, cost within 0.5 %, constraints met to IPOPT's tolerance."""
    options = PlannerOptions(elements=AUGLAG_ELEMENTS, max_refinements=0)  # one NLP: the two solvers compared on it
    ipopt = plan_grasp_gait(Task(), options)
    al = plan_grasp_gait(Task(), dataclasses.replace(options, solver="auglag"))
    assert ipopt.ok and al.ok, (ipopt.message, al.message)
    assert np.max(np.abs(al.switch_times - ipopt.switch_times)) <= 0.01  # s
    assert abs(al.cost - ipopt.cost) <= 0.005 * ipopt.cost  # 0.5 %
    assert al.max_violation <= NLP_VIOLATION_TOL
