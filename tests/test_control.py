"""The bench and its controller: the perturbation's fields and distributions, the bench model built by
name, the sensors (noise, the latched touch, the load cell's frame), the controller's derived design,
the tick-by-tick rollout, and the tracking replay's outputs and determinism."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from graspgait.models import mjcf
from graspgait.models.mjstate import set_plan_state
from graspgait.models.sim_settings import SimSettings
from graspgait.models.task import Task
from graspgait.validate import bench
from graspgait.validate.control import (BenchSpec, Control, ControlError, Margins, design, resolve_control,
                                        steady_kalman)
from graspgait.validate.metrics import compute_report, planned_events
from graspgait.validate.perturb import (BENCH, DISTRIBUTIONS, NOMINAL, Distribution, Perturbation, PerturbationError,
                                        resolve_distribution)
from graspgait.planner.controls import control_averages
from graspgait.validate.replay import CONTROL_SPEC, ROLLOUT_STATE, _initial_state, replay


# --- the perturbation and its distributions ---------------------------------------------------------------
def test_perturbation_fields_and_their_ranges():
    p = Perturbation()
    assert p.nominal and not p.geometry_changed
    for name in ("position_noise_m", "velocity_noise_m_s", "angle_noise_rad", "rate_noise_rad_s", "loop_delay_s",
                 "actuator_lag_s", "disk_offset_m", "disk_offset_angle_rad", "disk_radius_factor",
                 "force_sensor_noise_N"):
        assert name in p.to_dict()
    assert Perturbation(disk_radius_factor=1.00001).geometry_changed
    for bad in ({"position_noise_m": -1e-6}, {"loop_delay_s": math.inf}, {"disk_radius_factor": 0.0},
                {"friction_factor": -0.5}):
        with pytest.raises(PerturbationError, match=list(bad)[0]):
            Perturbation(**bad)


def test_bench_distribution_draws_stay_in_their_ranges():
    draws = [BENCH.sample(0, i, 1e-4) for i in range(300)]

    def col(name):
        return np.array([getattr(d, name) for d in draws])
    assert col("disk_inertia_factor").min() >= 0.8 and col("disk_inertia_factor").max() <= 1.2
    assert col("friction_factor").min() >= 0.5 and col("friction_factor").max() <= 1.3
    assert 1e-3 <= col("loop_delay_s").min() and col("loop_delay_s").max() <= 2e-3
    assert 0 <= col("actuator_lag_s").min() and col("actuator_lag_s").max() <= 1e-3
    assert col("disk_offset_m").max() <= 1e-4 and np.abs(col("disk_radius_factor") - 1).max() <= 5e-5
    assert set(col("position_noise_m")) == {10e-6} and set(col("force_noise_fraction")) == {0.03}
    assert np.std(col("initial_angle_rad")) == pytest.approx(math.radians(0.03), rel=0.15)
    assert (col("disk_radius_factor") > 1).any() and (col("disk_radius_factor") < 1).any()
    assert BENCH.sample(0, 7, 1e-4) == BENCH.sample(0, 7, 1e-4) != BENCH.sample(1, 7, 1e-4)


def test_nominal_distribution_keeps_its_draws_and_has_no_sensor_noise():
    """The nominal factors are drawn first, in their old order: a nominal study's trials are unchanged
    (this draw was recorded before the bench's fields existed)."""
    p = NOMINAL.sample(0, 0, 1e-4)
    assert p.disk_inertia_factor == 1.027392337464291 and p.control_delay_steps == 5
    assert p.noise_seed == 1302740407
    assert p.position_noise_m == p.loop_delay_s == p.disk_offset_m == p.disk_offset_angle_rad == 0.0
    assert p.disk_radius_factor == 1.0
    assert resolve_distribution("nominal") is NOMINAL and resolve_distribution("bench") is BENCH
    assert set(DISTRIBUTIONS) == {"nominal", "bench"}
    custom = Distribution(friction_range=(0.9, 1.0))
    assert resolve_distribution(custom) is custom and custom.to_dict()["name"] == "custom"
    with pytest.raises(PerturbationError, match="unknown distribution"):
        resolve_distribution("lab")
    d = BENCH.to_dict()
    assert d["name"] == "bench" and d["loop_delay_s"] == {"kind": "uniform", "of": "value", "low": 1e-3, "high": 2e-3}


def test_bench_spec_is_the_bench_distributions_largest_magnitudes():
    """The controller is designed for the bench it is studied on: its specification is the distribution's
    worst case (or, for the delays, its mean and worst)."""
    s, b = BenchSpec(), BENCH
    assert s.position_noise_m == b.position_noise_m and s.velocity_noise_m_s == b.velocity_noise_m_s
    assert s.angle_noise_rad == b.angle_noise_rad and s.rate_noise_rad_s == b.rate_noise_rad_s
    assert s.force_sensor_noise_N == b.force_sensor_noise_N and s.force_noise_fraction == b.force_noise_fraction
    assert s.loop_delay_s == pytest.approx(np.mean(b.loop_delay_range_s))
    assert s.actuator_lag_s == pytest.approx(np.mean(b.actuator_lag_range_s))
    assert s.worst_delay_s == pytest.approx(b.loop_delay_range_s[1] + b.actuator_lag_range_s[1])
    assert s.friction_low_factor == b.friction_range[0]
    assert s.inertia_rel_error == pytest.approx(b.disk_inertia_range[1] - 1)
    assert s.mass_rel_error == pytest.approx(b.finger_mass_range[1] - 1)
    assert s.disk_radius_rel_error == b.disk_radius_rel_max and s.disk_offset_max_m == b.disk_offset_max_m


# --- the controller's design ------------------------------------------------------------------------------
def test_kalman_filter_converges_and_beats_its_sensor():
    K, P = steady_kalman(1e-3, 0.05, 0.01, 10e-6, 1e-3)
    assert K.shape == (3, 2) and np.all(np.linalg.eigvalsh(0.5 * (P + P.T)) > 0)
    assert 0 < math.sqrt(P[0, 0]) < 10e-6 and 0 < math.sqrt(P[1, 1]) < 1e-3
    K2, _ = steady_kalman(1e-3, 0.05, 0.01, 10e-6, 1e-3, iters=20000)
    np.testing.assert_allclose(K, K2, rtol=1e-12)


def test_design_derives_the_gains_from_the_spec_and_the_task(small_plan):
    task = small_plan.task.replace(finger_mass_kg=(0.5, 2.0))
    plan = dataclasses.replace(small_plan, task=task)
    spec, mg = BenchSpec(), Margins()
    g = design(plan, spec, mg)
    w = mg.phase_margin_loss_rad / (2.058 * spec.worst_delay_s)
    assert g.free_bandwidth_rad_s == pytest.approx(w) == pytest.approx(56.5, abs=0.1)
    assert g.kp_N_per_m == pytest.approx((0.5 * w * w, 2.0 * w * w))
    assert g.kd_N_s_per_m == pytest.approx((2 * 0.5 * w, 2 * 2.0 * w))
    assert g.motor_noise_N == pytest.approx(0.03 * np.abs(plan.u).max())
    assert g.normal_force_floor_N == pytest.approx(8 * g.motor_noise_N)
    assert min(g.release_pull_N) >= 2 * g.normal_force_floor_N
    assert g.angle_bandwidth_rad_s <= min(w, mg.angle_bandwidth_max_rad_s)
    # the angle loop's estimate jitter stays within its noise budget
    jitter = max(g.effective_mass_kg) * task.disk_radius_m * (g.angle_bandwidth_rad_s**2 * g.disk_filter_sigma_rad
                                                               + 2 * g.angle_bandwidth_rad_s * g.disk_filter_sigma_rad_s)
    assert jitter <= mg.angle_noise_budget_N * (1 + 1e-9)
    assert g.effective_mass_kg == pytest.approx((0.5 + task.disk_inertia_kgm2 / task.disk_radius_m**2,
                                                 2.0 + task.disk_inertia_kgm2 / task.disk_radius_m**2))
    assert g.touch_threshold_N == pytest.approx(6 * spec.force_sensor_noise_N)
    assert g.predict_s == pytest.approx(spec.loop_delay_s + spec.actuator_lag_s)
    # twice the worst delay halves the bandwidth
    g2 = design(plan, dataclasses.replace(spec, worst_delay_s=2 * spec.worst_delay_s), mg)
    assert g2.free_bandwidth_rad_s == pytest.approx(w / 2)


def test_control_block_and_resolution(small_plan):
    c = resolve_control("tracking", small_plan)
    d = c.to_dict()
    assert d["mode"] == "tracking" and set(d) == {"mode", "spec", "margins", "gains"}
    assert d["spec"]["tick_s"] == 1e-3 and d["margins"]["press_N"] == 4.0
    assert d["gains"]["kp_N_per_m"] == list(c.gains.kp_N_per_m)
    assert resolve_control(c, small_plan) is c
    wide = resolve_control(Control("tracking", BenchSpec(worst_delay_s=6e-3), Margins()), small_plan)
    assert wide.gains.free_bandwidth_rad_s == pytest.approx(c.gains.free_bandwidth_rad_s / 2)
    assert resolve_control(None, small_plan).to_dict() == {"mode": "feedforward"}
    with pytest.raises(ControlError):
        resolve_control("pid", small_plan)
    with pytest.raises(ControlError, match="tick_s"):
        BenchSpec(tick_s=0.0)
    with pytest.raises(ControlError, match="press_N"):
        Margins(press_N=-1.0)


# --- the bench model --------------------------------------------------------------------------------------
def test_bench_model_is_edited_by_name():
    task = Task()
    nominal = bench.build_model(task, SimSettings(), Perturbation())
    assert nominal.nu == 4 and nominal.na == 0
    assert [nominal.actuator(a).name for a in range(nominal.nu)] == list(mjcf.ACTUATOR_INPUT)
    p = Perturbation(disk_offset_m=1e-4, disk_offset_angle_rad=math.pi / 2, disk_radius_factor=1 + 5e-5,
                     actuator_lag_s=1e-3, friction_factor=0.5)
    m = bench.build_model(task, SimSettings(), p)
    assert m.geom("disk").size[0] == pytest.approx(task.disk_radius_m * (1 + 5e-5), rel=1e-12)
    assert m.geom("disk").pos[:2] == pytest.approx([0.0, 1e-4], abs=1e-12)
    assert m.body("disk").ipos[:2] == pytest.approx([0.0, 0.0])  # the mass stays on the hinge axis
    assert m.na == 4
    for name in mjcf.ACTUATOR_INPUT:
        act = m.actuator(name)
        assert act.dyntype[0] == mujoco.mjtDyn.mjDYN_FILTEREXACT and act.dynprm[0] == pytest.approx(1e-3)
    assert m.pair_friction[0][0] == pytest.approx(0.5 * task.friction_coefficient)
    # the fingers put on the real rim touch it
    data = mujoco.MjData(m)
    x0 = np.asarray([0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 1.0, math.pi + 0.2, 0.0, 0.0])
    set_plan_state(m, data, x0)
    mujoco.mj_forward(m, data)
    x = bench.place_on_rim(m, data, x0)
    centre = data.geom("disk").xpos[:2]
    for r, th in ((x[2], x[3]), (x[6], x[7])):
        tip = np.array([r * math.cos(th), r * math.sin(th)])
        assert np.linalg.norm(tip - centre) == pytest.approx(task.disk_radius_m * (1 + 5e-5) + task.tip_radius_m,
                                                              abs=1e-12)


def test_tick_by_tick_rollout_is_one_long_rollout(small_plan):
    """The tracking replay's stepping (one rollout call per tick, state and warm start carried) gives
    the steps of one long rollout to the bit."""
    p = Perturbation(actuator_lag_s=5e-4, force_noise_fraction=0.02, noise_seed=3)
    model = bench.build_model(small_plan.task, SimSettings(), p)
    data = mujoco.MjData(model)
    n = 3001
    u = control_averages(small_plan, np.arange(n) * 1e-4, 1e-4)
    state0 = _initial_state(model, data, small_plan, p, u[0])[None, :]
    controls = np.zeros((1, n, model.nu + model.nv))
    controls[0, :, :4] = u
    controls[0, :, 4:] = np.random.default_rng(0).normal(0, 0.02, (n, model.nv))

    def run(chunk):
        sens = np.empty((1, n, model.nsensordata))
        states = np.empty((1, n, state0.shape[1]))
        warm = np.zeros((1, model.nv))
        roll = mujoco.rollout.Rollout(nthread=0)
        d = mujoco.MjData(model)
        st, a = state0.copy(), 0
        while a < n:
            b = min(a + chunk, n)
            roll.rollout_.rollout([model], [d], b - a, CONTROL_SPEC, st, warm, controls[:, a:b], states[:, a:b],
                                  sens[:, a:b], None)
            st, a = states[:, b - 1], b
            warm[0] = d.qacc_warmstart
        roll.close()
        return sens
    assert ROLLOUT_STATE == mujoco.mjtState.mjSTATE_FULLPHYSICS
    np.testing.assert_array_equal(run(10), run(n))


# --- the sensors ------------------------------------------------------------------------------------------
def _rows(model, n=10):
    """n sensor rows of the nominal grasp (finger 2 touching, finger 1 just clear)."""
    data = mujoco.MjData(model)
    rows = np.zeros((n, model.nsensordata))
    for k in range(n):
        mujoco.mj_resetData(model, data)
        data.qpos[model.joint("finger2_x").qposadr[0]] += 2e-7  # pressed a little into the disk
        data.qpos[model.joint("finger1_x").qposadr[0]] += 1e-3
        mujoco.mj_forward(model, data)
        rows[k] = data.sensordata
    return rows


def test_sensors_are_noisy_deterministic_and_latch_the_touch():
    model = mjcf.compile_model(Task())
    rows = _rows(model)
    lay = mjcf.contact_sensor_layout()
    a2 = int(model.sensor("finger2_contact").adr[0])
    fn = rows[0, a2 + lay["force"].start]
    assert fn > 0.05
    quiet = bench.Sensors(model, Perturbation(), 5, 100, np.random.default_rng(0), touch_threshold_N=0.03)
    r = quiet.read(0, rows, 0)
    assert r.touch == (False, True)
    assert r.force[2] == pytest.approx(fn * rows[0, a2 + lay["normal"].start], rel=1e-9) and r.force[0] == 0.0
    assert r.pos[0] == rows[-1, model.sensor("finger1_x_pos").adr[0]]
    # the comparator is latched over the tick: one step above the threshold in the middle is a touch
    spike = rows.copy()
    spike[:, a2:a2 + 11] = 0.0
    assert quiet.read(1, spike, 10).touch == (False, False)
    spike[4, a2:a2 + 11] = rows[4, a2:a2 + 11]
    r = quiet.read(1, spike, 10)
    assert r.touch == (False, True) and r.force[2] == pytest.approx(fn * rows[0, a2 + lay["normal"].start] / 10)
    # noise: drawn up front from the seed, at the perturbation's sigma
    p = Perturbation(position_noise_m=1e-5, velocity_noise_m_s=1e-3, angle_noise_rad=1e-4, force_sensor_noise_N=5e-3)
    s1 = bench.Sensors(model, p, 2000, 100, np.random.default_rng(7), touch_threshold_N=0.03)
    s2 = bench.Sensors(model, p, 2000, 100, np.random.default_rng(7), touch_threshold_N=0.03)
    reads = [s1.read(j, rows, 0) for j in range(2000)]
    assert reads[5] == s2.read(5, rows, 0)
    pos = np.array([x.pos[0] for x in reads]) - rows[-1, model.sensor("finger1_x_pos").adr[0]]
    assert np.std(pos) == pytest.approx(1e-5, rel=0.1)
    assert np.std([x.phi for x in reads]) == pytest.approx(1e-4, rel=0.1)
    assert np.std([x.force[0] for x in reads]) == pytest.approx(5e-3, rel=0.1)


# --- the tracking replay ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bench_trial(default_plan):
    p = BENCH.sample(0, 3, 1e-4)
    return p, replay(default_plan, control="tracking", perturbation=p)


def test_tracking_replay_outputs_are_complete_and_deterministic(default_plan, bench_trial):
    p, rep = bench_trial
    n = round(default_plan.task.duration_s / rep.timestep_s) + 1
    assert rep.x_sim.shape == (n, 10) and rep.u.shape == rep.u_feedback.shape == (n, 4)
    assert np.all(np.isfinite(rep.x_sim)) and np.all(np.isfinite(rep.u_feedback))
    # the feedforward share is the plan's input at the time the command acts, held per tick
    assert np.abs(rep.u_feedback).max() > 0.01 and np.array_equal(rep.u[1000:1010], np.repeat(rep.u[1000:1001], 10, 0)) \
        or np.array_equal(rep.u[1000 + 15:1010 + 15], np.repeat(rep.u[1015:1016], 10, 0))
    again = replay(default_plan, control="tracking", perturbation=p)
    np.testing.assert_array_equal(rep.x_sim, again.x_sim)
    np.testing.assert_array_equal(rep.u_feedback, again.u_feedback)
    assert rep.contact_events == again.contact_events
    other = replay(default_plan, control="tracking", perturbation=dataclasses.replace(p, noise_seed=p.noise_seed + 1))
    assert not np.array_equal(rep.x_sim, other.x_sim)


def test_tracking_passes_a_bench_trial_with_exactly_the_planned_events(default_plan, bench_trial):
    _, rep = bench_trial
    report = compute_report(default_plan, rep)
    assert report.passed, report.failed
    for finger in (1, 2):  # per finger, in order (a landing finger touches a few ms before its switch)
        planned = [e.kind for e in planned_events(default_plan) if e.finger == finger]
        assert [e.kind for e in rep.contact_events if e.finger == finger] == planned  # the last one after the end


def test_tracking_corrects_the_disks_own_angle(default_plan):
    """A 0.1° initial disk angle (nominal model otherwise) ends within 0.05° with exactly the planned
    events; the largest error is the start, plus 7e-6° in the first 8 ms (the commands lead the plan by
    the prediction horizon there; report.json's largest angle error counts t = 0, docs/bench.md)."""
    rep = replay(default_plan, control="tracking", perturbation=Perturbation(initial_angle_rad=math.radians(0.1)))
    report = compute_report(default_plan, rep)
    m = report.metrics
    assert m["final_angle_error_deg"] <= 0.005
    assert 0.1 <= m["max_angle_error_deg"] <= 0.1 + 2e-5
    assert m["n_spurious_contact_events"] == m["n_missing_contact_events"] == 0


def test_tracking_refuses_a_tick_that_is_not_whole_steps(small_plan):
    from graspgait.validate.replay import ReplayInputError

    with pytest.raises(ReplayInputError, match="whole number"):
        replay(small_plan, control="tracking", settings=SimSettings(timestep_s=4e-4))
