"""MuJoCo replay of a grasp-gait plan: open loop with its feedforward forces, or with feedback.

Control modes (`validate.control`): "feedforward" applies the plan's forces only; "tracking" adds
MuJoCo's own position and velocity servos on each finger slide, fed the planned slide positions and
velocities as ctrl, so the feedback runs inside the same rollout. A `Perturbation`
(`validate.perturb`) builds the simulated model from a perturbed task and perturbed simulator settings,
and adds force noise, a command delay and initial offsets; the plan and the controller stay nominal.

The whole control sequence is computed from the plan up front and the simulation runs in C through
`mujoco.rollout`, which returns every step's sensor readings; all derived quantities (polar state,
contact forces in the world frame, penetration, contact events) are computed afterwards with numpy.

Sampling: sample k is the state at t_k = k·dt, read from the sensors MuJoCo evaluates at the start of
step k (so state, contact and contact force of one sample belong to the same instant). The control of
step k is the exact average of the plan's u(t) over [t_k, t_k + dt] (per `u_interpolation`; at a switch
the new phase's row applies from the switch on), which gives the step the plan's impulse, the right
choice for MuJoCo's first-order-in-time integrators (for "linear" it is, within a phase, the value at
the step midpoint). The one exception is the step that holds a lift-off (`liftoff_step_correction`):
there the lifting finger gets its planned net force, since a contact cannot release mid-step.

Contact ("a MuJoCo contact between a finger tip and the disk with negative distance"): finger i is in
contact at a sample when its contact sensor found a tip–disk contact with dist < 0. Before t = 0 the
contact set is the plan's initial one (a finger whose planned r at t = 0 is R + ρ touches), so the
finger that leaves at t = 0 has a "break" event at the first sample it is not in contact.

Initial state: the plan's state at t = 0, except that a finger that pushes at t = 0 (planned normal
force > 0) starts at the penetration MuJoCo's soft contact needs to carry that force (a few
nanometres to micrometres), so the replay neither starts with a contact transient nor reports a
spurious break/make pair at t = 0.

Servo references (tracking): the planned tip position and velocity at the start of each step; after the
plan's end the final planned position at rest. In contact the reference is the rim itself: the finger
sits its penetration depth (nanometres) inside it, which the servo's Kp turns into ~2e-4 of the
planned normal force (validate.control), so the feedback does not fight the contact.

Commands: rows of ctrl (force motors, servo references) are computed for every step up front; a command
delay of d steps shifts every row d steps later (the first row fills the gap); force noise is added to
the force motors only. A duration that is not a whole number of steps is rounded up to the next step
(the plan holds its final state beyond its end).
"""

from __future__ import annotations

import copy
import math
import time
from typing import Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from graspgait.models import mjcf
from graspgait.models.dynamics import dynamics_function, landing_push_N
from graspgait.models.limits import replay_steps
from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import (FINGER, FINGERS, PHI, PHI_DOT, R_COLS, THETA_COLS, cartesian_to_polar,
                                    normal_tangential, polar_to_cartesian, polar_to_world)
from graspgait.models.task import Task
from graspgait.planner.interp import hermite_sample, knot_interval, sample_knots
from graspgait.planner.planfile import Plan
from graspgait.validate.control import Control, resolve_control
from graspgait.validate.perturb import Perturbation, perturbed_settings, perturbed_task
from graspgait.validate.types import ContactEvent, Replay

Progress = Callable[[str], None] | None

ROLLOUT_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what rollout starts from (time, qpos, qvel, act, ...)
SEED_ITERATIONS = 4  # secant steps to find the initial penetration (force is affine in depth: 2 suffice)
SETTLE_S = 0.1  # s simulated past the plan's end, holding the final grasp, so its last landing is seen
REFERENCE_BLEND_S = 0.2
"""Tracking references join the plan from the fingers' measured initial positions over this time. A
smooth step's peak acceleration is 6·e0/T²; for the robustness study's initial offsets (3σ = 0.15 mm)
moving a holding finger and the disk (≈ 2 kg at the default task) that costs 6·1.5e-4/0.2²·2 ≈ 0.045 N,
within the 20 % friction reserve of a 0.5 N contact (0.1 N); a step would ask Kp·e0 ≈ 1.5 N at once."""


class ReplayInputError(ValueError):
    """A plan the MuJoCo model cannot represent (one line says why and what would work)."""


class ReplayDivergedError(RuntimeError):
    """The simulation produced non-finite values or MuJoCo warnings (instability)."""


# --- small helpers --------------------------------------------------------------------------------------
def _sensor(model: mujoco.MjModel, name: str) -> slice:
    s = model.sensor(name)
    return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))


def _check_plan(plan: Plan, model: mujoco.MjModel | None, sim_task: Task | None = None) -> None:
    task = plan.task
    if task.tip_radius_m <= 0:
        raise ReplayInputError(
            f"tip_radius_m={task.tip_radius_m!r}: a point finger cannot be a MuJoCo sphere (radius must be > 0); "
            f"plan with a small tip radius, e.g. 0.001 m, to approximate the paper's point fingers")
    if model is not None:
        want = sim_task or task
        checks = {
            "disk_radius_m": (float(model.geom("disk").size[0]), want.disk_radius_m),
            "tip_radius_m": (float(model.geom("finger1_tip").size[0]), want.tip_radius_m),
            "disk_inertia_kgm2": (float(model.body("disk").inertia[2]), want.disk_inertia_kgm2),
            "finger_mass_kg[0]": (float(model.body("finger1").mass[0]), want.finger_mass_kg[0]),
            "finger_mass_kg[1]": (float(model.body("finger2").mass[0]), want.finger_mass_kg[1]),
        }
        for name, (got, want_v) in checks.items():
            if not math.isclose(got, want_v, rel_tol=1e-9, abs_tol=1e-12):
                raise ReplayInputError(f"the given model has {name}={got:g} but the plan's task has {want_v:g}; "
                                       f"build the model from the plan's task (models.mjcf.compile_model)")


def _knot_integral(tk: np.ndarray, v: np.ndarray, zoh: bool) -> Callable[[np.ndarray], np.ndarray]:
    """tau -> ∫ from tk[0] to tau of the knot series v (K, m), piecewise linear (or constant, `zoh`)
    between knots; at a repeated (switch) knot the later row applies from then on; beyond the last knot
    v holds its last value."""
    h = np.diff(tk)
    seg = h[:, None] * (v[:-1] if zoh else 0.5 * (v[:-1] + v[1:]))
    C = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(seg, axis=0)])  # the integral at each knot

    def integral(tau: np.ndarray) -> np.ndarray:
        tc = np.clip(tau, tk[0], tk[-1])
        k = np.clip(np.searchsorted(tk, tc, side="right") - 1, 0, len(tk) - 2)
        w = (tc - tk[k])[:, None]
        val = C[k] + w * v[k]
        if not zoh:
            hk = np.where(h[k] > 0, h[k], 1.0)[:, None]
            val = val + 0.5 * w**2 / hk * (v[k + 1] - v[k])
        beyond = np.maximum(tau - tk[-1], 0.0)[:, None]
        return val + beyond * v[-1]

    return integral


def control_averages(plan: Plan, t0: np.ndarray, dt: float) -> np.ndarray:
    """(n, 4) average of the plan's u(t) over each [t0_k, t0_k + dt], vectorised.

    u(t) is piecewise linear ("linear") or piecewise constant ("zoh") between knots; at a repeated
    (switch) knot the later row applies from then on; after the last knot u holds its last value.
    """
    integral = _knot_integral(np.asarray(plan.t, float), np.asarray(plan.u, float), plan.u_interpolation == "zoh")
    return (integral(t0 + dt) - integral(t0)) / dt


def liftoff_step_correction(plan: Plan, t0: np.ndarray, dt: float) -> np.ndarray:
    """(n, 4) N to add to `control_averages` so the step holding a lift-off gives the lifting finger its
    planned momentum change.

    A MuJoCo contact cannot release part-way through a step: in the step [t_k, t_k + dt] that holds a
    lift-off at t_s, the step's mean input still presses the finger in, so the contact carries it and
    the finger leaves with none of the outward impulse the plan gives it after t_s (up to
    a_out·dt, i.e. 17 µm/s at a 1 ms step on the default task: 45 µm after a 2.8 s flight). Over
    [t_k, t_s] the finger in the plan feels its input plus the rim's reaction (−F, F the force it exerts
    on the disk); that net force is what this step applies there, so the step's mean is the finger's
    planned momentum change per dt and the contact force is zero from the step on. Zero where a lift-off
    falls on a step boundary (t = 0, whole-step switch times).
    """
    task = plan.task
    tk = np.asarray(plan.t, float)
    F = _knot_integral(tk, np.asarray(plan.contact_force, float), False)
    out = np.zeros((len(t0), len(plan.input_names)))
    for j, ts in enumerate(np.asarray(plan.switch_times, float), start=1):
        i = 3 - task.contact_finger(j)  # free after switch j: it held the disk until ts
        k = int(np.searchsorted(t0, ts, side="right")) - 1
        if k < 0 or not t0[k] < ts < t0[k] + dt:
            continue
        impulse = F(np.array([ts]))[0] - F(np.array([t0[k]]))[0]  # ∫ F from t_k to t_s (pre-switch rows)
        f = FINGER[i]
        out[k, [f.ux, f.uy]] -= impulse[[f.fx, f.fy]] / dt
    return out


def sample_plan_states(plan: Plan, t: np.ndarray) -> np.ndarray:
    """(n, 10) planned state at times t: cubic Hermite per knot interval, using ẋ = f(x, u, F) of the
    planner's dynamics at the knots as the end slopes (exact for Hermite–Simpson's cubic states, and
    far closer than linear interpolation between coarse knots). At a switch the new phase applies."""
    tk, x = np.asarray(plan.t, float), np.asarray(plan.x, float)
    f = dynamics_function(plan.task).map(len(tk))
    xd = np.asarray(f(x.T, np.asarray(plan.u, float).T, np.asarray(plan.contact_force, float).T)).T
    return hermite_sample(tk, x, xd, t)


def _set_plan_state(model, data, x0: np.ndarray) -> None:
    """MuJoCo state from a plan-convention state, through the joints' names."""
    pos, vel = polar_to_cartesian(x0)
    mujoco.mj_resetData(model, data)
    jnt = model.joint("disk_hinge")
    data.qpos[jnt.qposadr[0]], data.qvel[jnt.dofadr[0]] = x0[PHI], x0[PHI_DOT]
    for k, i in enumerate(FINGERS):
        for axis, name in enumerate(("x", "y")):
            jnt = model.joint(f"finger{i}_{name}")
            data.qpos[jnt.qposadr[0]], data.qvel[jnt.dofadr[0]] = pos[k, axis], vel[k, axis]


def _seed_penetration(model, data, plan: Plan, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """x0 with each initially pushing finger moved radially in to the depth that carries its planned
    normal force in MuJoCo's soft contact (secant on depth; the force is affine in depth there)."""
    x0 = x0.copy()
    F0 = np.asarray(plan.contact_force[0], float)
    for i in FINGERS:
        f = FINGER[i]
        fn_plan = normal_tangential(x0[f.theta], F0[f.fx], F0[f.fy])[0]
        if fn_plan <= 0:
            continue
        sl = _sensor(model, f"finger{i}_contact")
        lay = mjcf.contact_sensor_layout()
        r_touch = x0[f.r]

        def normal_force(depth: float) -> float:
            x = x0.copy()
            x[f.r] = r_touch - depth
            _set_plan_state(model, data, x)
            data.ctrl[:] = u0
            mujoco.mj_forward(model, data)
            block = data.sensordata[sl]
            return float(block[lay["force"]][0]) if block[lay["found"]][0] > 0 else 0.0

        d0, d1 = 0.0, 1e-7
        f0, f1 = normal_force(d0), normal_force(d1)
        for _ in range(SEED_ITERATIONS):
            if f1 == f0:
                break
            d0, d1, f0 = d1, d1 + (fn_plan - f1) * (d1 - d0) / (f1 - f0), f1
            f1 = normal_force(d1)
        x0[f.r] = r_touch - max(d1, 0.0)
    return x0


def hold_controls(plan: Plan) -> np.ndarray:
    """(4,) N, controls after the plan ends: each finger pushes min_normal_force_N toward the disk axis
    from its planned final angle, the grasp a controller would hold (no torque on the disk); the finger
    that lands at the end pushes at least its landing push (`models.dynamics.landing_push_N`, with the
    plan's own `landing_push_s_inv`), as it would after a landing at a switch."""
    task = plan.task
    push_s_inv = plan.planner.landing_push_s_inv
    last = 3 - task.contact_finger(task.n_switches)
    u = np.zeros(len(plan.input_names))
    for i in FINGERS:
        f = FINGER[i]
        push = task.min_normal_force_N
        if i == last:
            push = max(push, landing_push_N(push_s_inv, task.finger_mass_kg[i - 1], task.landing_speed_m_s))
        u[f.ux], u[f.uy] = polar_to_world(plan.x[-1, f.theta], -push, 0.0)
    return u


def planned_mode(plan: Plan, t: np.ndarray) -> np.ndarray:
    """(n,) planned phase index at each time (the new phase from a switch time on)."""
    return np.asarray(plan.phase)[knot_interval(np.asarray(plan.t, float), t)].astype(int)


def contact_events(t: np.ndarray, in_contact: np.ndarray, initial: np.ndarray) -> tuple[ContactEvent, ...]:
    """Every make/break of each finger, time-ordered: an event at the first sample of the new state."""
    prev = np.vstack([np.asarray(initial, bool)[None, :], in_contact[:-1]])
    events = []
    for col, finger in enumerate(FINGERS):
        change = np.flatnonzero(in_contact[:, col] != prev[:, col])
        events += [ContactEvent(float(t[k]), finger, "make" if in_contact[k, col] else "break") for k in change]
    return tuple(sorted(events, key=lambda e: (e.time_s, e.finger)))


# --- the replay -----------------------------------------------------------------------------------------
def _initial_offsets(x0: np.ndarray, p: Perturbation) -> np.ndarray:
    """x0 with the perturbation's initial disk angle and finger displacements along the rim."""
    x0 = x0.copy()
    x0[PHI] += p.initial_angle_rad
    for i, off in ((1, p.finger1_offset_m), (2, p.finger2_offset_m)):
        x0[FINGER[i].theta] += off / x0[FINGER[i].r]
    return x0


def _blend_from_start(q_ref: np.ndarray, qd_ref: np.ndarray, q0: np.ndarray, t: np.ndarray):
    """Servo references that start at the fingers' actual initial positions q0 (4,) and join the plan
    smoothly over REFERENCE_BLEND_S (a smooth step), so an initial offset is not corrected by a step."""
    e0 = q0 - q_ref[0]
    x = np.clip(t / REFERENCE_BLEND_S, 0.0, 1.0)
    w = 1 - x * x * (3 - 2 * x)  # 1 → 0, zero slope at both ends
    wd = -6 * x * (1 - x) / REFERENCE_BLEND_S
    return q_ref + w[:, None] * e0[None, :], qd_ref + wd[:, None] * e0[None, :]


def _delayed(rows: np.ndarray, steps: int) -> np.ndarray:
    """rows shifted `steps` later in time, the first row filling the gap."""
    if steps <= 0:
        return rows
    return np.vstack([np.repeat(rows[:1], steps, axis=0), rows[:-steps]])


def simulation_model(plan: Plan, control: Control, settings: SimSettings, perturbation: Perturbation | None,
                     model: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """The model a replay steps: `model` or one generated from the (perturbed) task and settings, with
    the servo gains of `control` set (on a copy when `model` was given)."""
    sim_task = plan.task if perturbation is None else perturbed_task(plan.task, perturbation)
    if model is None:
        sim_settings = settings if perturbation is None else perturbed_settings(settings, perturbation)
        try:
            model = mjcf.compile_model(sim_task, sim_settings)
        except ValueError as e:  # the task cannot be a MuJoCo model (tip radius 0, ...)
            raise ReplayInputError(str(e)) from None
    else:
        _check_plan(plan, model, sim_task)
        if control.tracking:
            model = copy.deepcopy(model)
    if control.tracking:
        mjcf.set_servo_gains(model, control.kp_N_per_m, control.kd_N_s_per_m)
    return model


def replay(plan: Plan, *, model: mujoco.MjModel | None = None, control: Control | str | None = None,
           settings: SimSettings | None = None, perturbation: Perturbation | None = None,
           progress: Progress = None) -> Replay:
    """Replay `plan` in MuJoCo and record the time series (see module docstring).

    Args:
        plan: the grasp-gait plan; its task defines the model unless `model` is given.
        model: a compiled model of the (perturbed) task, e.g. `models.mjcf.compile_model(plan.task)`;
            default: generated from the task and `settings`.
        control: "feedforward" (default), "tracking" (the derived gains) or a `Control`.
        settings: simulator settings of the generated model (default `SimSettings()`).
        perturbation: model error, noise, delay and initial offsets (default: none).
        progress: called with short status messages.

    Raises:
        ReplayInputError: the plan cannot be represented by the model (e.g. tip radius 0).
        LimitError: the duration is not a whole number of steps, or beyond the memory budget.
        ReplayDivergedError: the simulation became non-finite or MuJoCo warned.
    """
    say = progress or (lambda msg: None)
    _check_plan(plan, None)
    task: Task = plan.task
    ctl = resolve_control(control, task)
    settings = settings or SimSettings()
    model = simulation_model(plan, ctl, settings, perturbation, model)
    pert = perturbation or Perturbation()
    data = mujoco.MjData(model)
    dt = float(model.opt.timestep)
    n_steps = replay_steps(task.duration_s, dt)  # whole steps, within the memory budget, before allocating
    n_settle = int(round(SETTLE_S / dt))
    n_run = n_steps + 1 + n_settle
    t_run = np.arange(n_run) * dt
    t = t_run[: n_steps + 1]  # samples t_0 .. t_N; N+1 steps give N+1 sensor rows

    ctrl = control_averages(plan, t, dt) + liftoff_step_correction(plan, t, dt)
    u_run = np.vstack([ctrl, np.repeat(hold_controls(plan)[None, :], n_settle, axis=0)])
    x_plan_run = sample_plan_states(plan, t_run)
    x_plan = x_plan_run[: n_steps + 1]
    x0 = _initial_offsets(np.asarray(plan.x[0], float), pert)
    q_ref = qd_ref = None
    if ctl.tracking:
        x_ref = x_plan_run.copy()
        x_ref[n_steps + 1:, [PHI_DOT] + [FINGER[i].r_dot for i in FINGERS] + [FINGER[i].theta_dot for i in FINGERS]] = 0
        pos_ref, vel_ref = polar_to_cartesian(x_ref)
        q_ref, qd_ref = pos_ref.reshape(n_run, 4), vel_ref.reshape(n_run, 4)  # slide order = input order
        q_ref, qd_ref = _blend_from_start(q_ref, qd_ref, polar_to_cartesian(x0)[0].reshape(4), t_run)
    if pert.force_noise_fraction > 0:
        sigma = pert.force_noise_fraction * float(np.max(np.abs(plan.u)))
        u_run = u_run + np.random.default_rng(pert.noise_seed).normal(0.0, sigma, u_run.shape)
    ctrl_run = _delayed(mjcf.control_matrix(model, u_run, q_ref, qd_ref), pert.control_delay_steps)
    x0 = _seed_penetration(model, data, plan, x0, ctrl_run[0])
    _set_plan_state(model, data, x0)
    state0 = np.empty(mujoco.mj_stateSize(model, ROLLOUT_STATE))
    mujoco.mj_getState(model, data, state0, ROLLOUT_STATE)

    say(f"replaying {n_steps} steps of {dt * 1e3:g} ms in MuJoCo {mujoco.__version__} ({ctl.mode})")
    wall0 = time.perf_counter()
    _, sens_run = mj_rollout.rollout(model, data, state0[None, :], ctrl_run[None, :, :], nstep=n_run)
    wall = time.perf_counter() - wall0
    sens_run = sens_run[0]
    sens = sens_run[: n_steps + 1]
    if not np.all(np.isfinite(sens)) or np.any(data.warning.number > 0):
        bad = [mujoco.mjtWarning(k).name for k in np.flatnonzero(data.warning.number)]
        raise ReplayDivergedError(f"MuJoCo replay diverged (non-finite state or warnings {bad})")

    def col(name):
        return sens[:, _sensor(model, name)]

    phi, phi_dot = col("disk_angle")[:, 0], col("disk_rate")[:, 0]
    pos = np.stack([np.hstack([col(f"finger{i}_x_pos"), col(f"finger{i}_y_pos")]) for i in FINGERS], axis=1)
    vel = np.stack([np.hstack([col(f"finger{i}_x_vel"), col(f"finger{i}_y_vel")]) for i in FINGERS], axis=1)
    x_sim = cartesian_to_polar(phi, phi_dot, pos, vel, tuple(x_plan[0, THETA_COLS]))
    pos_plan, _ = polar_to_cartesian(x_plan)

    lay = mjcf.contact_sensor_layout()
    force = np.zeros((len(t), len(plan.contact_force_names)))
    in_contact = np.zeros((len(t), 2), bool)
    penetration = np.zeros((len(t), 2))
    for k, i in enumerate(FINGERS):
        c = col(f"finger{i}_contact")
        found, fcf, dist = c[:, lay["found"]][:, 0] > 0, c[:, lay["force"]], c[:, lay["dist"]][:, 0]
        normal, tangent = c[:, lay["normal"]], c[:, lay["tangent"]]
        tangent2 = np.cross(normal, tangent)
        fw = fcf[:, :1] * normal + fcf[:, 1:2] * tangent + fcf[:, 2:3] * tangent2  # on the disk, world
        force[:, FINGER[i].f] = np.where(found[:, None], fw[:, :2], 0.0)
        in_contact[:, k] = found & (dist < 0)
        penetration[:, k] = np.where(in_contact[:, k], -dist, 0.0)
    u_feedback = None
    if ctl.tracking:  # servo + damper force on each slide, slide order = input order
        u_feedback = np.column_stack([
            col(mjcf.FEEDBACK_SENSOR[f"{j}_servo"])[:, 0] + col(mjcf.FEEDBACK_SENSOR[f"{j}_damper"])[:, 0]
            for j in mjcf.SLIDE_NAMES])

    initial = plan.x[0, R_COLS] <= task.contact_radius_m + 1e-9
    # events from the whole run, the settling window included (the plan's last landing is due at its
    # very end); every time series stops at the plan's duration
    in_contact_run = np.zeros((len(t_run), 2), bool)
    for k, i in enumerate(FINGERS):
        c = sens_run[:, _sensor(model, f"finger{i}_contact")]
        in_contact_run[:, k] = (c[:, lay["found"]][:, 0] > 0) & (c[:, lay["dist"]][:, 0] < 0)
    events = contact_events(t_run, in_contact_run, initial)
    say(f"replay done: {n_steps / max(wall, 1e-9):.3g} steps/s, {len(events)} contact events")
    motors = mjcf.motor_indices(model)
    u_applied = np.zeros_like(ctrl)
    u_applied[:, mjcf.ctrl_columns(model, plan.input_names)] = ctrl_run[: n_steps + 1][:, motors]
    return Replay(
        t=t, x_sim=x_sim, x_plan=x_plan, finger_pos_sim=pos, finger_pos_plan=pos_plan, u=u_applied,
        contact_force_sim=force, contact_force_plan=sample_knots(plan.t, plan.contact_force, t),
        in_contact=in_contact, penetration_m=penetration, mode=planned_mode(plan, t),
        contact_events=events, timestep_s=dt, wall_time_s=wall, u_feedback=u_feedback)


def mj_step_rate(model: mujoco.MjModel, n_steps: int = 20000, plan: Plan | None = None) -> float:
    """Bare simulator throughput, steps/s: a Python loop of `mujoco.mj_step` on a fresh MjData.

    With `plan`, the loop replays the same trajectory as `replay` (same initial state, one
    `data.ctrl[:] = row; mj_step` per step, nothing recorded) - the fair side-by-side baseline, since the
    contact solver's cost depends on the motion. Without it, the model idles in the grasp pose (both tips
    touching, zero controls). `replay` + `compute_report` must reach at least half this rate.
    """
    data = mujoco.MjData(model)
    if plan is None:
        mujoco.mj_forward(model, data)
        ctrl = np.zeros((n_steps, model.nu))
    else:
        dt = float(model.opt.timestep)
        t = np.arange(n_steps) * dt
        ctrl = mjcf.control_matrix(model, control_averages(plan, t, dt))
        x0 = _seed_penetration(model, data, plan, np.asarray(plan.x[0], float), ctrl[0])
        _set_plan_state(model, data, x0)
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for row in ctrl:
        data.ctrl[:] = row
        step(model, data)
    return n_steps / (time.perf_counter() - t0)
