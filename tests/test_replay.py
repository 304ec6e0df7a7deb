"""MuJoCo replay: control sampling and the lift-off step, a toy plan, bad plan files, tracking control,
the default plan's replay (determinism, the report, every threshold, common user settings)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import FINGER, PHI, R_COLS
from graspgait.models.task import Task
from graspgait.planner.ocp import Status
from graspgait.planner.options import PlannerRecord
from graspgait.planner.planfile import Plan, PlanFileError, save_plan, to_json_dict
from graspgait.validate import metrics
from graspgait.planner.controls import control_averages, liftoff_step_correction
from graspgait.validate.replay import ReplayInputError, replay
from graspgait.validate.logs import write_logs
from graspgait.validate.simulate import simulate


# --- a small synthetic plan (no planner needed) -------------------------------------------------------
def _toy_plan(task: Task = Task(), u_interpolation: str = "linear") -> Plan:
    """Both fingers resting on a disk at rest, finger 2 pressing with the minimum normal force: the
    physics is trivial, but the file is a complete, valid plan (two switches, no-impact landings)."""
    task = task.replace(landing_speed_m_s=0.0)
    T = task.duration_s
    sw = np.array([T / 3, 2 * T / 3])
    t = np.array([0, T / 6, sw[0], sw[0], T / 2, sw[1], sw[1], 5 * T / 6, T])
    phase = np.array([0, 0, 0, 1, 1, 1, 2, 2, 2])
    x = np.zeros((len(t), 10))
    x[:, R_COLS] = task.contact_radius_m
    x[:, FINGER[2].theta] = math.pi
    fn = task.min_normal_force_N
    F = np.zeros((len(t), 4))
    F[phase != 1, FINGER[2].fx] = fn         # finger 2 at θ = π pushes toward +x
    F[phase == 1, FINGER[1].fx] = -fn        # finger 1 at θ = 0 pushes toward −x
    u = F.copy()                    # at rest: u balances the contact reaction
    # a trapezoid plan (one point per element) whose cost is its own ½∫|u|²: it agrees with itself
    return Plan(status=Status.SOLVED, message="toy", task=task, switch_times=sw, t=t, phase=phase, x=x,
                     u=u, contact_force=F, cost=0.5 * fn**2 * T, solver={"name": "toy"}, u_interpolation=u_interpolation,
                     max_violation=0.0, planner=PlannerRecord(transcription="trapezoid"))


def test_control_averages_are_exact_cell_means():
    plan = _toy_plan()
    t = np.array([0.0, 1.0])
    ramp = dataclasses.replace(plan, t=np.array([0.0, 2.0]), phase=np.array([0, 0]),
                               u=np.array([[0.0, 0, 0, 0], [2.0, 0, 0, 0]]), x=plan.x[:2],
                               contact_force=plan.contact_force[:2])
    assert control_averages(ramp, t, 0.5)[:, 0] == pytest.approx([0.25, 1.25])  # midpoint values
    zoh = dataclasses.replace(ramp, u_interpolation="zoh")
    assert control_averages(zoh, t, 0.5)[:, 0] == pytest.approx([0.0, 0.0])
    # across a switch knot the new row applies from the switch on
    sw = dataclasses.replace(ramp, t=np.array([0.0, 1.0, 1.0, 2.0]), phase=np.array([0, 0, 1, 1]),
                             u=np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [3.0, 0, 0, 0], [3.0, 0, 0, 0]]),
                             x=plan.x[:4], contact_force=plan.contact_force[:4])
    assert control_averages(sw, np.array([0.75]), 0.5)[:, 0] == pytest.approx([2.0])
    assert control_averages(sw, np.array([2.0]), 0.5)[:, 0] == pytest.approx([3.0])  # held after the end


def test_liftoff_step_gives_the_lifting_finger_its_planned_net_force():
    """In the step that holds a lift-off, the lifting finger's mean input is its planned net force (input
    plus the rim's reaction before the lift-off, input after); every other row and column is unchanged,
    and a lift-off on a step boundary needs nothing."""
    plan = _toy_plan()  # finger 2 lifts at T/3, finger 1 at 2T/3; both at rest, u = F while pressing
    T, dt = plan.task.duration_s, 1e-3
    t = np.arange(int(round(T / dt)) + 1) * dt
    corr = liftoff_step_correction(plan, t, dt)
    mean = control_averages(plan, t, dt) + corr
    rows = set()
    for ts, finger in zip(plan.switch_times, (2, 1)):
        k = int(np.searchsorted(t, ts, side="right")) - 1
        rows.add(k)
        f = FINGER[finger]
        before = (ts - t[k]) / dt
        assert control_averages(plan, t, dt)[k, f.ux] == pytest.approx(plan.u[0 if finger == 2 else 3, f.ux] * before)
        assert mean[k, [f.ux, f.uy]] == pytest.approx([0.0, 0.0], abs=1e-12)  # at rest: no net force
    assert set(np.flatnonzero(np.any(corr != 0, axis=1))) == rows
    on_boundary = dataclasses.replace(plan, switch_times=np.array([3.0, 6.0]),
                                      t=np.where(plan.t == plan.switch_times[0], 3.0,
                                                 np.where(plan.t == plan.switch_times[1], 6.0, plan.t)))
    assert not np.any(liftoff_step_correction(on_boundary, np.arange(0, T + 0.25, 0.5), 0.5))


USER_SETTINGS = SimSettings(timestep_s=0.001, contact_timeconst_s=0.002, contact_dampratio=1.0)
"""MuJoCo the way many users leave it: 1 ms step, 2 ms contact time constant, critical damping."""

LIFTOFF_VELOCITY_LOSS_PER_STEP_GAIN = 0.1
"""A lift-off may change the lifting finger's radial-velocity error by at most this fraction of the
outward speed the plan gives it in one step (a·dt): a tenth of a step's impulse. Without the lift-off
step's correction the 1 ms step loses 25 % and 33 % of it on the default plan (the contact carries the
finger through the step), which a 2.8 s flight turns into a landing 16 ms early."""


def test_liftoff_keeps_the_lifting_finger_on_its_planned_velocity_at_a_1ms_step(default_plan):
    r = replay(default_plan, settings=USER_SETTINGS)
    dt = r.timestep_s
    for j, ts in enumerate(default_plan.switch_times, start=1):
        f = FINGER[3 - default_plan.task.contact_finger(j)]
        k = int(np.ceil(ts / dt))  # the first sample after the lift-off
        err = r.x_sim[:, f.r_dot] - r.x_plan[:, f.r_dot]
        gain = r.x_plan[k + 2, f.r_dot] - r.x_plan[k + 1, f.r_dot]
        assert abs(err[k + 5] - err[k - 10]) <= LIFTOFF_VELOCITY_LOSS_PER_STEP_GAIN * gain


def test_toy_replay_is_finite_and_holds_the_grasp():
    plan = _toy_plan(Task(duration_s=1.0))
    rep = replay(plan)
    n = round(plan.task.duration_s / rep.timestep_s) + 1
    for f in dataclasses.fields(rep):
        v = getattr(rep, f.name)
        if isinstance(v, np.ndarray):
            assert v.shape[0] == n, f.name
            assert np.all(np.isfinite(v.astype(float))), f.name
    assert rep.t[0] == 0 and rep.t[-1] == pytest.approx(plan.task.duration_s)
    assert rep.in_contact[0, 1] and not rep.in_contact[0, 0]  # finger 2 starts loaded, finger 1 leaves
    assert rep.contact_events[0].finger == 1 and rep.contact_events[0].kind == "break"
    assert rep.contact_events[0].time_s == 0.0
    assert np.abs(rep.x_sim[:, PHI]).max() < 1e-9  # nothing turns the disk
    assert rep.penetration_m.max() < 1e-6
    # the loaded finger's contact force on the disk matches the plan while it stays loaded
    k = (rep.mode == 0) & (rep.t + rep.timestep_s <= plan.switch_times[0])  # steps not straddling the switch
    assert rep.contact_force_sim[k, FINGER[2].fx] == pytest.approx(rep.contact_force_plan[k, FINGER[2].fx], abs=1e-6)


# --- bad input ------------------------------------------------------------------------------------------
def _write(path, d):
    path.write_text(json.dumps(d))
    return path


def _bad_variants(d):
    missing = dict(d)
    del missing["x"]
    shape = dict(d, u=[row[:3] for row in d["u"]])
    nan = dict(d, x=[[float("nan")] + row[1:] for row in d["x"]])
    fmt = dict(d, format="graspgait.plan/99")
    return {"missing key": missing, "wrong shape": shape, "NaN": nan, "unknown format": fmt}


@pytest.mark.parametrize("kind", ["missing key", "wrong shape", "NaN", "unknown format"])
def test_bad_plan_file_raises(tmp_path, kind):
    d = to_json_dict(_toy_plan())
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(_bad_variants(d)[kind]))  # json.dumps writes NaN as the NaN token
    with pytest.raises(PlanFileError):
        simulate(path)


def test_tip_radius_zero_raises_replay_input_error(tmp_path):
    plan = _toy_plan(Task(tip_radius_m=0.0))
    path = tmp_path / "plan.json"
    save_plan(plan, path)
    with pytest.raises(ReplayInputError, match="tip radius|tip_radius"):
        simulate(path)
    with pytest.raises(ReplayInputError):
        simulate(plan)
    with pytest.raises(ReplayInputError):
        replay(plan)


# --- tracking control -------------------------------------------------------------------------------
def test_tracking_replay_of_the_default_plan_in_the_nominal_model(default_plan):
    """The bench controller in the nominal model (no sensor noise, the one-step loop delay): every
    threshold, the planned events per finger, and the feedforward and feedback shares apart."""
    r = simulate(default_plan, control="tracking")
    assert r.passed, r.failed
    assert r.metrics["n_spurious_contact_events"] == r.metrics["n_missing_contact_events"] == 0
    assert r.metrics["final_angle_error_deg"] < 0.005
    rep = r.replay
    assert rep.u_feedback is not None and np.abs(rep.u_feedback).max() > 0
    c = r.to_dict()["control"]
    assert c["mode"] == "tracking" and c["gains"]["kp_N_per_m"] == pytest.approx([3196.55, 3196.55], rel=1e-4)
    assert replay(default_plan).u_feedback is None  # open loop: no feedback share


# --- the default plan's replay -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_plan_path(default_plan, tmp_path_factory):
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    save_plan(default_plan, path)
    return path


@pytest.fixture(scope="module")
def default_report(default_plan_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    report = simulate(default_plan_path)
    write_logs(report, out, figure=False)
    return report, report.replay, report.plan, out


def test_replay_is_deterministic(default_plan_path, default_report, tmp_path):
    report, _, _, out = default_report
    report2 = simulate(default_plan_path)
    write_logs(report2, tmp_path / "again", figure=False)
    assert (tmp_path / "again" / "report.json").read_text() == (out / "report.json").read_text()
    assert metrics.report_text(report) == metrics.report_text(report2)


def test_report_format_and_finite(default_report):
    report, rep, plan, out = default_report
    assert json.loads((out / "report.json").read_text()) == json.loads(metrics.report_text(report))
    report = report.to_dict()
    assert report["format"] == "graspgait.report/1" and report["duration_s"] == plan.task.duration_s
    for name, v in report["metrics"].items():
        assert name.startswith("n_") or name.endswith(("_deg", "_mm", "_ms", "_s", "_N", "_ratio", "_per_s")), name
        assert v is None or (isinstance(v, (int, float)) and math.isfinite(v)), name
    assert set(report["passed"]) == set(report["thresholds"]) == set(metrics.THRESHOLDS)
    assert report["ok"] == all(report["passed"].values())
    assert len(report["switch_events"]) == 2 * plan.task.n_switches + 2
    for f in dataclasses.fields(rep):
        v = getattr(rep, f.name)
        if isinstance(v, np.ndarray):
            assert np.all(np.isfinite(v.astype(float))), f.name


@pytest.mark.parametrize("name", list(metrics.THRESHOLDS))
def test_default_plan_meets_threshold(default_report, name):
    report = default_report[0]
    value, limit = report.metrics[name], metrics.THRESHOLDS[name]
    assert value is not None and value <= limit, f"{name} = {value} > {limit}"


def test_default_plan_with_common_user_settings(default_plan):
    """Under the user's settings the default plan makes and breaks contact exactly as planned and ends
    within 0.1°: the lift-off step gives the lifting finger its planned impulse (without it the 1 ms step
    sends finger 1 off 17 µm/s short, 45 µm inside the plan after its 2.8 s flight, and it touches 16 ms
    early), and the approach push holds a touch that comes early."""
    r = simulate(default_plan, settings=USER_SETTINGS)
    assert r.to_dict()["simulator"]["timestep_s"] == 0.001
    assert r.metrics["n_missing_contact_events"] == 0
    assert r.metrics["n_spurious_contact_events"] == 0
    planned = [(e["finger"], e["kind"]) for e in sorted(r.switch_events, key=lambda e: e["planned_time_s"])]
    assert [(e.finger, e.kind) for e in r.contact_events] == planned
    assert r.metrics["final_angle_error_deg"] <= 0.1
