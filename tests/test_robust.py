"""Plans that hold: guarded landings, the reset map and graded grids of the planner, tracking control,
simulator settings, perturbations, the local executor and the robustness study."""

from __future__ import annotations

import dataclasses
import json
import math

import casadi as ca
import mujoco
import numpy as np
import pytest

from graspgait.models import mjcf
from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import FINGER, FINGERS, PHI, STATE_NAMES
from graspgait.models.task import Task, TaskError
from graspgait.planner.ocp import HS_EXPORT_REFINE, Problem, Status, solve
from graspgait.planner.planfile import PlanFileError, from_json_dict, load_plan, save_plan, to_json_dict
from graspgait.validate.control import Control, ControlError, resolve_control
from graspgait.validate.perturb import DEFAULT_DISTRIBUTION, Perturbation, perturbed_settings, perturbed_task

# A converged plan meets its constraints at every knot to this (SI units), as plan.json promises.
KNOT_TOL = 1e-6


# --- the general planner: reset maps and graded grids ---------------------------------------------------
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


# --- the grasp gait's guarded landings ----------------------------------------------------------------
def test_landing_speed_field_validated_and_defaults_for_old_files():
    with pytest.raises(TaskError, match="landing_speed_m_s"):
        Task(landing_speed_m_s=-0.001)
    d = Task().to_dict()
    assert d["landing_speed_m_s"] == Task().landing_speed_m_s > 0
    del d["landing_speed_m_s"]
    assert Task.from_dict(d).landing_speed_m_s == 0.0  # files from before guarded landings: no impact


def test_switch_knot_rule_of_plan_files(default_plan, tmp_path):
    d = to_json_dict(default_plan)
    assert from_json_dict(d) == default_plan
    # the landing finger's radial speed may jump (−v_n → 0); any other jump is refused, by name
    t = np.asarray(d["t"])
    k = int(np.flatnonzero(np.diff(np.asarray(d["phase"])) == 1)[0])
    bad = json.loads(json.dumps(d))
    bad["x"][k + 1][STATE_NAMES.index("phi_dot")] += 1e-3
    with pytest.raises(PlanFileError, match="phi_dot jumps"):
        from_json_dict(bad)
    bad = json.loads(json.dumps(d))
    bad["task"]["landing_speed_m_s"] = 0.004  # the knots say 0.003
    with pytest.raises(PlanFileError, match="radial speed before the switch"):
        from_json_dict(bad)
    assert t[k] == t[k + 1]


def test_peak_input_estimate_bounds_the_plan_and_spares_the_second_solve(default_plan):
    """The first solve's floor is sized from a lower bound of the peak input (f_min, or the landing push
    of a finger that lands at a switch); on the default plan it is within the re-solve tolerance, so the
    plan keeps it."""
    from graspgait.planner.grasp import (PEAK_FORCE_RESOLVE_RTOL, PlannerOptions, landing_push_N, peak_input_N,
                                         peak_input_estimate_N)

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
    from graspgait.models.dynamics import dynamics_function
    from graspgait.planner.grasp import PlannerOptions, landing_push_N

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
        assert np.all(mass * a[full, free.r_dot] <= -push + KNOT_TOL)
        assert np.all(x[approach, free.r_dot] < 0)
        assert np.all(x[approach, free.r] > Rc)
        assert np.abs(Rc * x[approach, free.theta_dot] - R * x[approach, PHI + 1]).max() < KNOT_TOL
        if j > 0:
            depart = (tau > 0) & (tau < opts.departure_window_s / scale)
            assert depart.sum() >= 3
            assert np.abs(Rc * x[depart, free.theta_dot] - R * x[depart, PHI + 1]).max() < KNOT_TOL
            assert mass * a[np.flatnonzero(tau == 0)[0], free.r_dot] >= floor - KNOT_TOL  # pulled out
            # the finger that has just landed presses hard enough not to rebound
            c_i = task.contact_finger(j)
            c = FINGER[c_i]
            k0 = col[np.flatnonzero(tau == 0)[0]]
            fn0 = -(p.contact_force[k0, c.fx] * math.cos(p.x[k0, c.theta])
                    + p.contact_force[k0, c.fy] * math.sin(p.x[k0, c.theta]))
            assert fn0 >= landing_push_N(opts.landing_push_s_inv, task.finger_mass_kg[c_i - 1], task.landing_speed_m_s) - KNOT_TOL


# --- control ----------------------------------------------------------------------------------------------
def test_tracking_gains_derived_from_mass_bandwidth_damping():
    task = Task(finger_mass_kg=(0.5, 2.0))
    c = Control.for_task(task, bandwidth_rad_s=50.0, damping_ratio=0.8)
    assert c.kp_N_per_m == pytest.approx((0.5 * 2500, 2.0 * 2500))
    assert c.kd_N_s_per_m == pytest.approx((2 * 0.8 * 0.5 * 50, 2 * 0.8 * 2.0 * 50))
    assert resolve_control("tracking", task).kp_N_per_m == pytest.approx((0.5e4, 2e4))
    assert resolve_control(None, task).to_dict() == {"mode": "feedforward"}
    with pytest.raises(ControlError):
        resolve_control("pid", task)


def test_servo_actuators_apply_pd_force_through_names():
    """MuJoCo's servos, with the gains set through their names, apply Kp·(ref − q) + Kd·(vref − v):
    the finger's acceleration (free, far from the disk) matches Newton's law."""
    task = Task(finger_mass_kg=(1.5, 0.7))
    model = mjcf.compile_model(task)
    mjcf.set_servo_gains(model, (300.0, 120.0), (11.0, 7.0))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(1.5, 2.0, 4) * np.array([1, 1, -1, 1])  # well clear of the disk
        v = rng.normal(size=4)
        for k, name in enumerate(mjcf.SLIDE_NAMES):
            data.qpos[model.joint(name).qposadr[0]] = q[k]
            data.qvel[model.joint(name).dofadr[0]] = v[k]
        u, qr, vr = rng.normal(size=(1, 4)), q + rng.normal(0, 0.01, 4), v + rng.normal(0, 0.1, 4)
        data.ctrl[:] = mjcf.control_matrix(model, u, qr[None], vr[None])[0]
        mujoco.mj_forward(model, data)
        assert data.ncon == 0
        for k, name in enumerate(mjcf.SLIDE_NAMES):
            i = 1 if k < 2 else 2
            kp, kd, m = (300.0, 120.0)[i - 1], (11.0, 7.0)[i - 1], task.finger_mass_kg[i - 1]
            force = u[0, k] + kp * (qr[k] - q[k]) + kd * (vr[k] - v[k])
            # MuJoCo's implicitfast integrates the velocity servo implicitly, but qacc of mj_forward is the
            # explicit acceleration: Newton's law to round-off
            assert data.qacc[model.joint(name).dofadr[0]] * m == pytest.approx(force, abs=1e-9)


def test_zero_gain_tracking_is_the_feedforward_replay(default_plan):
    """Servos with zero gain apply nothing: the same replay, to the bit, as feedforward."""
    from graspgait.validate.replay import replay

    short = dataclasses.replace(default_plan)
    ff = replay(short)
    zero = replay(short, control=Control("tracking", 1.0, 1.0, (0.0, 0.0), (0.0, 0.0)))
    np.testing.assert_array_equal(ff.x_sim, zero.x_sim)
    assert ff.u_feedback is None and np.all(zero.u_feedback == 0)
    assert ff.contact_events == zero.contact_events


# --- simulator settings and perturbations ----------------------------------------------------------------
def test_sim_settings_build_the_model_and_refuse_nonsense():
    st = SimSettings(timestep_s=0.001, contact_timeconst_s=0.002, contact_dampratio=1.0)
    model = mjcf.compile_model(Task(), st)
    assert model.opt.timestep == 0.001
    assert list(model.pair_solref[0]) == [0.002, 1.0]
    assert SimSettings(contact_timeconst_s=1e-4).effective_contact_timeconst_s == 2e-4  # MuJoCo's floor
    assert SimSettings.from_dict(st.to_dict()) == st
    for bad in ({"timestep_s": 0.0}, {"contact_dampratio": -1.0}, {"cone": "round"}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            SimSettings(**bad)


def test_perturbation_draws_depend_on_seed_and_index_only():
    a = DEFAULT_DISTRIBUTION.sample(3, 17, 1e-4)
    assert a == DEFAULT_DISTRIBUTION.sample(3, 17, 1e-4)
    assert a != DEFAULT_DISTRIBUTION.sample(3, 18, 1e-4) and a != DEFAULT_DISTRIBUTION.sample(4, 17, 1e-4)
    draws = [DEFAULT_DISTRIBUTION.sample(0, i, 1e-4) for i in range(400)]
    inertia = np.array([d.disk_inertia_factor for d in draws])
    delay = np.array([d.control_delay_steps for d in draws])
    assert inertia.min() >= 0.9 and inertia.max() <= 1.1
    assert set(delay) == set(range(11))  # 0 .. 1 ms in 0.1 ms steps
    task = Task()
    pt = perturbed_task(task, a)
    assert pt.disk_inertia_kgm2 == pytest.approx(task.disk_inertia_kgm2 * a.disk_inertia_factor)
    assert pt.friction_coefficient == pytest.approx(task.friction_coefficient * a.friction_factor)
    ps = perturbed_settings(SimSettings(), a)
    assert ps.contact_dampratio == a.contact_dampratio
    assert ps.contact_timeconst_s == pytest.approx(SimSettings().contact_timeconst_s * a.contact_timeconst_factor)


# --- end to end ---------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("args, control", [
    ("--switches 4", "feedforward"),
    ("--alpha 35 --switches auto", "feedforward"),
    ("--duration 25", "tracking"),
    ("--rotation 100 --switches auto", "tracking"),
])
def test_grid_sample_passes(args, control):
    """A sample of issue 8's grid: each passes every threshold (the full grid runs in
    `python -m tools.harness grid`)."""
    from tools.harness import run_case

    row = run_case({"args": args, "control": control})
    assert row["passed"], row


@pytest.mark.slow
def test_every_plan_the_planner_writes_is_accepted_by_simulate(tmp_path):
    """Property: random valid tasks -> plan -> plan.json -> simulate reads and replays it."""
    from tools.harness import random_family
    from graspgait.pipeline import cli
    from graspgait.planner.grasp import plan
    from graspgait.validate.simulate import simulate
    import shlex

    for i, args in enumerate(random_family(3, seed=2024)):
        a = cli.build_parser().parse_args(["run", *shlex.split(args)])
        task, options = cli._task_and_options(a)
        p = plan(task, options, switches=a.switches)
        if not p.ok:
            continue
        path = tmp_path / f"plan{i}.json"
        save_plan(p, path)
        assert load_plan(path) == p
        report = simulate(path)  # raises on a plan it cannot accept
        assert report.metrics["n_planned_contact_events"] == 2 * p.task.n_switches + 2


USER_SETTINGS = SimSettings(timestep_s=0.001, contact_timeconst_s=0.002, contact_dampratio=1.0)
"""MuJoCo the way many users leave it: 1 ms step, 2 ms contact time constant, critical damping."""


@pytest.mark.slow
def test_default_plan_with_common_user_settings(default_plan):
    """Under the user's settings the default plan makes and breaks contact exactly as planned and ends
    within 0.1°: the lift-off step gives the lifting finger its planned impulse (without it the 1 ms step
    sends finger 1 off 17 µm/s short, 45 µm inside the plan after its 2.8 s flight, and it touches 16 ms
    early), and the approach push holds a touch that comes early."""
    from graspgait.validate.simulate import simulate

    r = simulate(default_plan, settings=USER_SETTINGS)
    assert r.to_dict()["simulator"]["timestep_s"] == 0.001
    assert r.metrics["n_missing_contact_events"] == 0
    assert r.metrics["n_spurious_contact_events"] == 0
    planned = [(e["finger"], e["kind"]) for e in sorted(r.switch_events, key=lambda e: e["planned_time_s"])]
    assert [(e.finger, e.kind) for e in r.contact_events] == planned
    assert r.metrics["final_angle_error_deg"] <= 0.1


@pytest.mark.slow
def test_robustness_study_same_file_with_one_and_two_workers(default_plan, tmp_path):
    from graspgait.validate.study import ROBUSTNESS_FORMAT, run_study, study_text, write_study

    a = run_study(default_plan, trials=10, seed=5, control="tracking", workers=1)
    b = run_study(default_plan, trials=10, seed=5, control="tracking", workers=2)
    assert study_text(a) == study_text(b)
    d = json.loads(study_text(a))
    assert d["format"] == ROBUSTNESS_FORMAT and d["trials"] == 10 and d["seed"] == 5
    assert set(d) == {"format", "plan", "control", "trials", "seed", "distribution", "n_passed", "success_rate",
                      "results"}
    assert [r["index"] for r in d["results"]] == list(range(10))
    assert d["n_passed"] == sum(r["passed"] for r in d["results"])
    assert d["control"]["mode"] == "tracking" and d["control"]["kp_N_per_m"] == [1e4, 1e4]
    for r in d["results"]:
        assert r["passed"] == (r["failed"] == [])
        assert Perturbation(**r["perturbation"]) == DEFAULT_DISTRIBUTION.sample(5, r["index"], 1e-4)
    paths = write_study(a, tmp_path / "study")
    assert paths["json"].read_text() == study_text(a)
    assert paths["figure"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
