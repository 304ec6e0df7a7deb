"""The integration defect of a plan (its own inputs integrated against its own states), its tolerance,
and the mesh refinement that meets it."""

from __future__ import annotations

import dataclasses
import json
import math

import casadi as ca
import numpy as np
import pytest

from graspgait.models.state import FINGER, other
from graspgait.models.task import Task
from graspgait.planner import grasp
from graspgait.planner.grasp import (DEFECT_FRACTION, FINAL_ANGLE_THRESHOLD_RAD, LANDING_TIMING_THRESHOLD_S,
                                     PlannerOptions, defect_tolerance, integration_defect, phase_dynamics, phase_grid,
                                     plan_grasp_gait, refined_elements, slip_tolerance_m_s, structure_key)
from graspgait.planner.integrate import integrate_converged, integrate_inputs, integrate_intervals
from graspgait.planner.ocp import Problem, solve
from graspgait.planner.options import PlannerRecord
from graspgait.planner.planfile import from_json_dict, to_json_dict
from graspgait.validate.metrics import THRESHOLDS


# --- the general integrator ----------------------------------------------------------------------------
def _decay() -> ca.Function:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return ca.Function("f", [x, u], [ca.vertcat(x[1], -x[0] + u[0])])  # x'' = -x + u


def _decay_exact(t, a, b):
    """x'' = -x + a + b·t from rest at t = 0."""
    return np.column_stack([a + b * t - a * np.cos(t) - b * np.sin(t), b + a * np.sin(t) - b * np.cos(t)])


def test_rk4_through_piecewise_linear_inputs_converges_at_fourth_order_to_the_exact_solution():
    t = np.linspace(0.0, 3.0, 7)
    a, b = 0.3, -0.2
    u = (a + b * t)[:, None]  # linear inputs: linear interpolation between the rows is exact
    exact = _decay_exact(t, a, b)
    errors = [np.abs(integrate_inputs(_decay(), t, np.zeros(2), u, n) - exact).max() for n in (2, 4, 8)]
    assert errors[0] / errors[1] == pytest.approx(16, rel=0.15) and errors[1] / errors[2] == pytest.approx(16, rel=0.15)
    run = integrate_converged(_decay(), t, np.zeros(2), u, lambda fine, coarse: np.abs(fine - coarse).max() < 1e-10)
    assert np.abs(run.x - exact).max() < 1e-10 and run.substeps >= 8 and run.change.max() < 1e-10
    # each interval from its own exact start state: the local defect is the integrator's error only
    local = integrate_intervals(_decay(), t, exact, u, 64) - exact[1:]
    assert np.abs(local).max() < 1e-9


def test_held_inputs_are_integrated_as_held():
    t = np.array([0.0, 1.0, 2.0])
    u = np.array([[1.0], [0.0], [0.0]])  # held: 1 on [0, 1), 0 after
    x = integrate_inputs(_decay(), t, np.zeros(2), u, 64, zoh=True)
    assert x[1] == pytest.approx(_decay_exact(np.array([1.0]), 1.0, 0.0)[0], abs=1e-9)


def test_a_solution_warm_starts_a_problem_on_another_mesh():
    """`OCPResult.phase_guesses` interpolates a solution onto another grid: the finer problem starts
    from it and converges to the same switch time in fewer iterations than from its own guess."""
    def build(n):
        ocp = Problem(["y", "v"], ["a"], t_final=2.0)
        for name in ("up", "down"):
            ph = ocp.add_phase(name, lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2,
                               elements=n)
            ph.bound("a", -1.0, 1.0)
        ocp.link_phases()
        ocp.subject_to_initial(lambda p: p.x - ca.DM([0.0, 0.0]))
        ocp.subject_to_final(lambda p: p.x - ca.DM([0.5, 0.0]))
        ocp.phases[0].subject_to_end("turn", lambda p: p["v"] - 0.4)
        return ocp
    coarse = solve(build(10), transcription="trapezoid")
    assert coarse.ok
    guesses = coarse.phase_guesses()
    x, u, z = guesses[0](np.array([0.0, 1.0]))
    assert np.allclose(x, coarse.x[coarse.phase == 0][[0, -1]]) and u.shape == (2, 1) and z.shape == (2, 0)
    from graspgait.planner.ocp import transcribe

    fine = transcribe(build(40), "trapezoid")
    cold = fine.solve()
    warm = fine.solve(w0=fine.initial_guess(guesses, coarse.switch_times))
    assert warm.ok and cold.ok and warm.switch_times == pytest.approx(cold.switch_times, abs=1e-6)
    assert warm.stats["iterations"] <= cold.stats["iterations"]


# --- the tolerance -------------------------------------------------------------------------------------------
def test_the_tolerance_uses_report_json_thresholds():
    assert LANDING_TIMING_THRESHOLD_S * 1e3 == THRESHOLDS["landing_timing_error_max_ms"]
    assert math.degrees(FINAL_ANGLE_THRESHOLD_RAD) == pytest.approx(THRESHOLDS["final_angle_error_deg"])
    tol = defect_tolerance(Task(), "realistic")
    assert tol["touch_shift_s"] == pytest.approx(DEFECT_FRACTION * 0.05)
    assert tol["landing_radial_m"] == pytest.approx(15e-6) and tol["landing_radial_velocity_m_s"] == pytest.approx(3e-4)
    assert math.degrees(tol["angle_rad"]) == pytest.approx(0.005)
    # slip: 0.4·μ·floor·0.4 ms·(1 + 1 + 1)/(1·1) at the default task's 0.0305 N floor
    assert slip_tolerance_m_s(Task(), 1, 0.0305, 0.6) == pytest.approx(0.4 * 0.0305 * 4e-4 * 3, rel=1e-9)
    assert defect_tolerance(Task(), "paper") is None
    assert defect_tolerance(Task(landing_speed_m_s=0.0, clearance_m=0.0), "realistic") is None
    no_impact = defect_tolerance(Task(landing_speed_m_s=0.0), "realistic")
    assert "landing_radial_m" not in no_impact
    # a no-impact landing's radial bound from the clearance: a·(5 ms)², a = 16c/T²
    shift, ratio = grasp.landing_ratio(Task(landing_speed_m_s=0.0), no_impact, 16 * 0.01 / 3.3**2 * 0.005**2, 0.0, 3.3)
    assert shift == pytest.approx(0.005) and ratio == pytest.approx(1.0)


def test_refinement_blames_the_phase_a_defect_came_from():
    tol = defect_tolerance(Task(), "realistic")
    land = lambda j, own, came: {"phase": j, "ratio": own + came, "own_ratio": own, "carried_ratio": came}
    defect = {"tolerance": tol, "angle_sum_rad": 0.0, "phases": [{"max_angle_rad": 0.0}] * 3,
              "landings": [land(0, 0.2, 0.0), land(1, 0.3, 1.5), land(2, 0.1, 0.1)]}
    # landing 1 mostly carried from phase 0: phase 0 refined for it, phase 1 (0.3 < 1/2) not
    out, windows = refined_elements((30, 30, 30), (4, 4, 4), defect, "trapezoid", most=1000)
    assert out[0] == math.ceil(30 * 1.2 * 3.0**0.5) and out[1:] == (30, 30)
    assert windows == (math.ceil(4 * 1.2 * 3.0**0.5), 4, 4)  # its windows' elements too
    hs = refined_elements((30, 30, 30), (4, 4, 4), defect, "hermite-simpson", most=1000)[0]
    assert hs[0] == math.ceil(30 * 1.2 * 3.0**0.25)
    assert refined_elements((30, 30, 30), (4, 4, 4), defect, "trapezoid", most=40)[0][0] == 40  # the budget caps it
    defect["landings"][1] = land(1, 0.3, 100.0)
    assert refined_elements((30, 30, 30), (4, 4, 4), defect, "trapezoid", most=1000)[0][0] == 120  # at most 4×


def test_equal_counts_per_phase_are_the_structure_of_elements_n():
    task, o = Task(), PlannerOptions(elements=45)
    assert structure_key(task, PlannerOptions(), (45, 45, 45)) == structure_key(task, o)
    assert structure_key(task, o, (45, 60, 45)) != structure_key(task, o)
    assert np.array_equal(phase_grid(task, PlannerOptions(), 1, 45), phase_grid(task, o, 1))


# --- the default plan ---------------------------------------------------------------------------------------
def test_the_default_plan_records_its_defect_and_meets_its_tolerance_unrefined(default_plan):
    d = default_plan.defect
    assert d["within_tolerance"] is True and default_plan.planner.refinements == 0
    assert default_plan.planner.phase_elements == (30, 30, 30) and "solves" not in default_plan.solver
    tol = d["tolerance"]
    for ld in d["landings"]:
        shift = abs(ld["radial_m"] + ld["carried_radial_m"]) / default_plan.task.landing_speed_m_s
        assert ld["touch_shift_s"] == pytest.approx(shift) and shift <= tol["touch_shift_s"]
        assert abs(ld["slip_m_s"] + ld["carried_slip_m_s"]) <= ld["slip_tolerance_m_s"]
    assert [ld["finger"] for ld in d["landings"]] == [1, 2, 1]
    assert d["angle_sum_rad"] <= tol["angle_rad"]
    # converged: halving the step changed the defect by less than 1 nm
    assert d["step_halving_change_m"] < 1e-9
    grids = [phase_grid(default_plan.task, PlannerOptions(), j) for j in range(3)]
    assert all(np.array_equal(np.array(g), want) for g, want in zip(default_plan.planner.grid, grids))


def test_the_free_finger_landing_defect_matches_its_exact_flight(default_plan):
    """The free finger feels its input only (F = 0): with u linear between rows its Cartesian motion
    is a cubic per interval, integrated exactly here; its radial position at the landing agrees with
    the recorded defect."""
    p = default_plan
    for ld in p.defect["landings"]:
        j, f = ld["phase"], FINGER[ld["finger"]]
        m = p.phase == j
        t, x, u = p.t[m], p.x[m], p.u[m][:, [f.ux, f.uy]] / p.task.finger_mass_kg[ld["finger"] - 1]
        r, th, rd, thd = x[0, f.r], x[0, f.theta], x[0, f.r_dot], x[0, f.theta_dot]
        pos = r * np.array([math.cos(th), math.sin(th)])
        vel = rd * np.array([math.cos(th), math.sin(th)]) + r * thd * np.array([-math.sin(th), math.cos(th)])
        for k, h in enumerate(np.diff(t)):
            pos = pos + vel * h + h * h / 6 * (2 * u[k] + u[k + 1])
            vel = vel + h / 2 * (u[k] + u[k + 1])
        assert np.hypot(*pos) - x[-1, f.r] == pytest.approx(ld["radial_m"], abs=1e-10)


def test_the_defect_round_trips_through_plan_json(default_plan):
    d = json.loads(json.dumps(to_json_dict(default_plan)))
    back = from_json_dict(d)
    assert back.defect == default_plan.defect and back.planner == default_plan.planner
    assert back.planner.grid == default_plan.planner.grid
    # a file from before: no defect, no mesh record
    for key in ("phase_elements", "grid", "refinements", "max_refinements"):
        d["planner"].pop(key)
    d.pop("defect")
    old = from_json_dict(d)
    assert old.defect == {} and old.planner.phase_elements == () and "defect" not in to_json_dict(old)
    with pytest.raises(ValueError, match=r"planner.phase_elements must be a list of integers"):
        PlannerRecord.from_dict({"phase_elements": [30, 0]})
    with pytest.raises(ValueError, match=r"planner.refinements must be an integer >= 0"):
        PlannerRecord.from_dict({"refinements": -1})


def test_re_measuring_a_plan_gives_its_record(default_plan):
    assert integration_defect(default_plan) == default_plan.defect


# --- refinement ----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_trapezoid_plan_is_refined_until_it_meets_its_tolerance_and_says_so():
    o = PlannerOptions(transcription="trapezoid")
    coarse = plan_grasp_gait(Task(), dataclasses.replace(o, max_refinements=0))
    assert coarse.ok and coarse.defect["within_tolerance"] is False
    assert "exceeds its tolerance after 0 mesh refinements" in coarse.message
    worst = max(ld["touch_shift_s"] for ld in coarse.defect["landings"])
    assert worst > 0.02  # the trapezoid's 30 elements land tens of ms off
    p = plan_grasp_gait(Task(), o)
    assert p.ok and p.defect["within_tolerance"] is True and p.planner.refinements >= 1
    assert "the mesh was refined" in p.message and p.status.value == "solved"
    solves = p.solver["solves"]
    assert len(solves) == p.planner.refinements + 1 and solves[0]["phase_elements"] == [30, 30, 30]
    assert list(p.planner.phase_elements) == solves[-1]["phase_elements"]
    assert p.solver["iterations"] == sum(s["iterations"] for s in solves)
    assert p.solver["elements_per_phase"] == [len(g) - 1 for g in p.planner.grid]
    windows = list(p.planner.phase_window_elements)
    assert len(windows) == 3 and solves[-1]["phase_window_elements"] == windows
    # deterministic: the same task gives the same file (timings aside)
    again = plan_grasp_gait(Task(), o)
    a, b = to_json_dict(p), to_json_dict(again)
    for d in (a, b):
        d["solver"] = {k: v for k, v in d["solver"].items() if not k.endswith("_time_s") and not k.startswith("t_proc")}
        for s in d["solver"]["solves"]:
            s.pop("solve_time_s")
    assert json.dumps(a) == json.dumps(b)


@pytest.mark.slow
def test_the_trapezoid_windows_do_not_ring():
    """Over a trapezoid plan's approach windows the landing finger's tangential input is smooth (no
    knot-to-knot zig-zag), so between the knots its slip against the rim stays within the slip a touch
    may bring."""
    p = plan_grasp_gait(Task(), PlannerOptions(transcription="trapezoid", max_refinements=0))
    for ld in p.defect["landings"][:-1]:
        j = ld["phase"]
        f = FINGER[ld["finger"]]
        m = p.phase == j
        t, x, u = p.t[m], p.x[m], p.u[m]
        window = t >= t[-1] - p.planner.approach_window_s - 1e-9
        # dense times inside the window's elements, inputs linear between the rows
        tt = np.concatenate([np.linspace(t[k], t[k + 1], 11)[:-1] for k in range(len(t) - 1)] + [t[-1:]])
        uu = np.column_stack([np.interp(tt, t, u[:, i]) for i in range(u.shape[1])])
        xx = integrate_inputs(phase_dynamics(p.task, p.task.contact_finger(j)), tt, x[0], uu, 8)
        inside = tt >= t[window][0]
        slip = p.task.contact_radius_m * xx[inside, f.theta_dot] - p.task.disk_radius_m * xx[inside, 1]
        at_knots = p.task.contact_radius_m * x[window, f.theta_dot] - p.task.disk_radius_m * x[window, 1]
        # the integrated slip departs from the knots' smoothly: no ±hundreds of µm/s between them
        assert np.abs(slip).max() < np.abs(at_knots).max() + 1e-4
        assert other(ld["finger"]) == p.task.contact_finger(j)


# --- durations sharing one structure -----------------------------------------------------------------------
def test_durations_of_the_same_grading_share_one_nlp_and_plan_as_if_alone():
    """The guarded windows' elements are fixed in seconds and the grid moves with the duration (an NLP
    parameter): durations whose grading counts agree share one transcription, and each plans exactly as
    a fresh process would."""
    from graspgait.planner.grasp import transcribed

    def timeless(p):
        d = to_json_dict(p)
        d["solver"] = {k: v for k, v in d["solver"].items() if not k.endswith("_time_s") and not k.startswith("t_proc")}
        return json.dumps(d)
    a, b = Task(duration_s=8.0), Task(duration_s=12.0)
    assert structure_key(a, PlannerOptions()) == structure_key(b, PlannerOptions())
    assert structure_key(Task(duration_s=20.0), PlannerOptions()) != structure_key(a, PlannerOptions())
    grasp.clear_solver_cache()
    plan_grasp_gait(a)
    nlp, _ = transcribed(a, PlannerOptions())
    shared = plan_grasp_gait(b)
    assert transcribed(b, PlannerOptions())[0] is nlp and shared.solver["build_time_s"] == 0.0
    pv = list(grasp.parameter_values(b, PlannerOptions()).values())
    for j in range(3):  # the shared NLP's grid at 12 s is the 12 s task's own
        assert np.allclose(nlp.grid_at(j, pv), phase_grid(b, PlannerOptions(), j), rtol=0, atol=1e-14)
    grasp.clear_solver_cache()
    assert timeless(plan_grasp_gait(b)) == timeless(shared)
