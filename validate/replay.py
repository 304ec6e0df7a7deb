"""Open-loop MuJoCo replay of a grasp-gait plan with its feedforward forces (SPEC §2).

The whole control sequence is computed from the plan up front and the simulation runs in C through
`mujoco.rollout`, which returns every step's sensor readings; all derived quantities (polar state,
contact forces in the world frame, penetration, contact events) are computed afterwards with numpy.

Sampling: sample k is the state at t_k = k·dt, read from the sensors MuJoCo evaluates at the start of
step k (so state, contact and contact force of one sample belong to the same instant). The control of
step k is the exact average of the plan's u(t) over [t_k, t_k + dt] (per `u_interpolation`; at a switch
the new phase's row applies from the switch on), which gives the step the plan's impulse, the right
choice for MuJoCo's first-order-in-time integrators (for "linear" it is, within a phase, the value at
the step midpoint).

Contact ("a MuJoCo contact between a finger tip and the disk with negative distance"): finger i is in
contact at a sample when its contact sensor found a tip–disk contact with dist < 0. Before t = 0 the
contact set is the plan's initial one (a finger whose planned r at t = 0 is R + ρ touches), so the
finger that leaves at t = 0 has a "break" event at the first sample it is not in contact.

Initial state: the plan's state at t = 0, except that a finger that pushes at t = 0 (planned normal
force > 0) starts at the penetration MuJoCo's soft contact needs to carry that force (a few
nanometres to micrometres), so the replay neither starts with a contact transient nor reports a
spurious break/make pair at t = 0.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from models import mjcf
from models.task import Task
from planner.dynamics import dynamics_function
from planner.result import GraspPlan, sample_knots
from validate.types import ContactEvent, Replay

Progress = Callable[[str], None] | None

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what rollout starts from (time, qpos, qvel, act, ...)
SEED_ITERATIONS = 4  # secant steps to find the initial penetration (force is affine in depth: 2 suffice)
SETTLE_S = 0.1  # s simulated past the plan's end, holding the final grasp, so its last landing is seen


class ReplayInputError(ValueError):
    """A plan the MuJoCo model cannot represent (one line says why and what would work)."""


class ReplayDivergedError(RuntimeError):
    """The simulation produced non-finite values or MuJoCo warnings (instability)."""


# --- small helpers --------------------------------------------------------------------------------------
def _sensor(model: mujoco.MjModel, name: str) -> slice:
    s = model.sensor(name)
    return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))


def _check_plan(plan: GraspPlan, model: mujoco.MjModel | None) -> None:
    task = plan.task
    if task.tip_radius_m <= 0:
        raise ReplayInputError(
            f"tip_radius_m={task.tip_radius_m!r}: a point finger cannot be a MuJoCo sphere (radius must be > 0); "
            f"plan with a small tip radius, e.g. 0.001 m, to approximate the paper's point fingers")
    if model is not None:
        checks = {
            "disk_radius_m": (float(model.geom("disk").size[0]), task.disk_radius_m),
            "tip_radius_m": (float(model.geom("finger1_tip").size[0]), task.tip_radius_m),
            "disk_inertia_kgm2": (float(model.body("disk").inertia[2]), task.disk_inertia_kgm2),
            "finger_mass_kg[0]": (float(model.body("finger1").mass[0]), task.finger_mass_kg[0]),
            "finger_mass_kg[1]": (float(model.body("finger2").mass[0]), task.finger_mass_kg[1]),
        }
        for name, (got, want) in checks.items():
            if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12):
                raise ReplayInputError(f"the given model has {name}={got:g} but the plan's task has {want:g}; "
                                       f"build the model from the plan's task (models.mjcf.compile_model)")
    dt = mjcf.TIMESTEP_S if model is None else float(model.opt.timestep)
    n = task.duration_s / dt
    if abs(n - round(n)) > 1e-6:
        raise ReplayInputError(f"duration_s={task.duration_s:g} is not a whole number of {dt:g} s steps; "
                               f"use a duration that is a multiple of the timestep")
    if task.duration_s / dt > 5e7:
        raise ReplayInputError(f"duration_s={task.duration_s:g} needs more than 5e7 steps of {dt:g} s")


def control_averages(plan: GraspPlan, t0: np.ndarray, dt: float) -> np.ndarray:
    """(n, 4) average of the plan's u(t) over each [t0_k, t0_k + dt], vectorised.

    u(t) is piecewise linear ("linear") or piecewise constant ("zoh") between knots; at a repeated
    (switch) knot the later row applies from then on; after the last knot u holds its last value.
    """
    tk, u = np.asarray(plan.t, float), np.asarray(plan.u, float)
    h = np.diff(tk)
    zoh = plan.u_interpolation == "zoh"
    seg = h[:, None] * (u[:-1] if zoh else 0.5 * (u[:-1] + u[1:]))
    C = np.vstack([np.zeros((1, u.shape[1])), np.cumsum(seg, axis=0)])  # ∫u from t_0 to each knot

    def integral(tau: np.ndarray) -> np.ndarray:
        tc = np.clip(tau, tk[0], tk[-1])
        k = np.clip(np.searchsorted(tk, tc, side="right") - 1, 0, len(tk) - 2)
        w = (tc - tk[k])[:, None]
        val = C[k] + w * u[k]
        if not zoh:
            hk = np.where(h[k] > 0, h[k], 1.0)[:, None]
            val = val + 0.5 * w**2 / hk * (u[k + 1] - u[k])
        beyond = np.maximum(tau - tk[-1], 0.0)[:, None]
        return val + beyond * u[-1]

    return (integral(t0 + dt) - integral(t0)) / dt


def sample_plan_states(plan: GraspPlan, t: np.ndarray) -> np.ndarray:
    """(n, 10) planned state at times t: cubic Hermite per knot interval, using ẋ = f(x, u, F) of the
    planner's dynamics at the knots as the end slopes (exact for Hermite–Simpson's cubic states, and
    far closer than linear interpolation between coarse knots). At a switch the new phase applies."""
    tk, x = np.asarray(plan.t, float), np.asarray(plan.x, float)
    f = dynamics_function(plan.task).map(len(tk))
    xd = np.asarray(f(x.T, np.asarray(plan.u, float).T, np.asarray(plan.contact_force, float).T)).T
    tc = np.clip(t, tk[0], tk[-1])
    k = np.clip(np.searchsorted(tk, tc, side="right") - 1, 0, len(tk) - 2)
    h = tk[k + 1] - tk[k]
    hs = np.where(h > 0, h, 1.0)
    s = np.where(h > 0, (tc - tk[k]) / hs, 1.0)[:, None]
    h = h[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * x[k] + h10 * h * xd[k] + h01 * x[k + 1] + h11 * h * xd[k + 1]


def polar_to_cartesian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plan-convention states (n, 10) -> finger tip positions and velocities (n, 2, 2), world frame."""
    pos, vel = np.empty(x.shape[:-1] + (2, 2)), np.empty(x.shape[:-1] + (2, 2))
    for i in range(2):
        r, th, rd, thd = (x[..., 2 + 4 * i + j] for j in range(4))
        c, s = np.cos(th), np.sin(th)
        pos[..., i, 0], pos[..., i, 1] = r * c, r * s
        vel[..., i, 0], vel[..., i, 1] = rd * c - r * thd * s, rd * s + r * thd * c
    return pos, vel


def cartesian_to_polar(phi, phi_dot, pos, vel, theta_ref) -> np.ndarray:
    """Inverse of `polar_to_cartesian` (plus the disk), θ unwrapped and on the branch of theta_ref[i]."""
    n = pos.shape[0]
    x = np.empty((n, 10))
    x[:, 0], x[:, 1] = phi, phi_dot
    for i in range(2):
        px, py, vx, vy = pos[:, i, 0], pos[:, i, 1], vel[:, i, 0], vel[:, i, 1]
        r = np.hypot(px, py)
        th = np.unwrap(np.arctan2(py, px))
        th += 2 * np.pi * np.round((theta_ref[i] - th[0]) / (2 * np.pi))
        c, s = np.cos(th), np.sin(th)
        x[:, 2 + 4 * i] = r
        x[:, 3 + 4 * i] = th
        x[:, 4 + 4 * i] = vx * c + vy * s
        x[:, 5 + 4 * i] = (-vx * s + vy * c) / r
    return x


def _set_plan_state(model, data, x0: np.ndarray) -> None:
    pos, vel = polar_to_cartesian(x0)
    mujoco.mj_resetData(model, data)
    data.qpos[:] = [x0[0], pos[0, 0], pos[0, 1], pos[1, 0], pos[1, 1]]
    data.qvel[:] = [x0[1], vel[0, 0], vel[0, 1], vel[1, 0], vel[1, 1]]


def _seed_penetration(model, data, plan: GraspPlan, x0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """x0 with each initially pushing finger moved radially in to the depth that carries its planned
    normal force in MuJoCo's soft contact (secant on depth; the force is affine in depth there)."""
    x0 = x0.copy()
    F0 = np.asarray(plan.contact_force[0], float)
    for i in range(2):
        th = x0[3 + 4 * i]
        fn_plan = -(F0[2 * i] * math.cos(th) + F0[2 * i + 1] * math.sin(th))
        if fn_plan <= 0:
            continue
        sl = _sensor(model, f"finger{i + 1}_contact")
        lay = mjcf.contact_sensor_layout()
        r_touch = x0[2 + 4 * i]

        def normal_force(depth: float) -> float:
            x = x0.copy()
            x[2 + 4 * i] = r_touch - depth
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
        x0[2 + 4 * i] = r_touch - max(d1, 0.0)
    return x0


def hold_controls(plan: GraspPlan) -> np.ndarray:
    """(4,) N, controls after the plan ends: each finger pushes min_normal_force_N toward the disk axis
    from its planned final angle, the grasp a controller would hold (no torque on the disk)."""
    th = plan.x[-1, [3, 7]]
    f = plan.task.min_normal_force_N
    return np.array([-f * np.cos(th[0]), -f * np.sin(th[0]), -f * np.cos(th[1]), -f * np.sin(th[1])])


def planned_mode(plan: GraspPlan, t: np.ndarray) -> np.ndarray:
    """(n,) planned phase index at each time (the new phase from a switch time on)."""
    k = np.clip(np.searchsorted(plan.t, t, side="right") - 1, 0, len(plan.t) - 1)
    return np.asarray(plan.phase)[k].astype(int)


def contact_events(t: np.ndarray, in_contact: np.ndarray, initial: np.ndarray) -> tuple[ContactEvent, ...]:
    """Every make/break of each finger, time-ordered: an event at the first sample of the new state."""
    prev = np.vstack([np.asarray(initial, bool)[None, :], in_contact[:-1]])
    events = []
    for i in range(in_contact.shape[1]):
        change = np.flatnonzero(in_contact[:, i] != prev[:, i])
        events += [ContactEvent(float(t[k]), i + 1, "make" if in_contact[k, i] else "break") for k in change]
    return tuple(sorted(events, key=lambda e: (e.time_s, e.finger)))


# --- the replay -----------------------------------------------------------------------------------------
def replay(plan: GraspPlan, *, model: mujoco.MjModel | None = None, progress: Progress = None) -> Replay:
    """Replay `plan` open loop in MuJoCo and record the time series (see module docstring).

    Args:
        plan: the grasp-gait plan; its task defines the model unless `model` is given.
        model: a compiled model of the same task (e.g. from `models.mjcf.compile_model(plan.task)`).
        progress: called with short status messages.

    Raises:
        ReplayInputError: the plan cannot be represented by the model (e.g. tip radius 0).
        ReplayDivergedError: the simulation became non-finite or MuJoCo warned.
    """
    say = progress or (lambda msg: None)
    _check_plan(plan, model)
    task: Task = plan.task
    if model is None:
        model = mjcf.compile_model(task)
    data = mujoco.MjData(model)
    dt = float(model.opt.timestep)
    n_steps = int(round(task.duration_s / dt))
    t = np.arange(n_steps + 1) * dt  # samples t_0 .. t_N = duration; N+1 steps give N+1 sensor rows

    ctrl = control_averages(plan, t, dt)
    n_settle = int(round(SETTLE_S / dt))
    ctrl_run = np.vstack([ctrl, np.repeat(hold_controls(plan)[None, :], n_settle, axis=0)])
    x0 = np.asarray(plan.x[0], float)
    x0 = _seed_penetration(model, data, plan, x0, ctrl[0])
    _set_plan_state(model, data, x0)
    state0 = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state0, STATE_SPEC)

    say(f"replaying {n_steps} steps of {dt * 1e3:g} ms in MuJoCo {mujoco.__version__}")
    wall0 = time.perf_counter()
    _, sens_run = mj_rollout.rollout(model, data, state0[None, :], ctrl_run[None, :, :],
                                     nstep=n_steps + 1 + n_settle)
    wall = time.perf_counter() - wall0
    sens_run = sens_run[0]
    sens = sens_run[: n_steps + 1]
    if not np.all(np.isfinite(sens)) or np.any(data.warning.number > 0):
        bad = [mujoco.mjtWarning(k).name for k in np.flatnonzero(data.warning.number)]
        raise ReplayDivergedError(f"MuJoCo replay diverged (non-finite state or warnings {bad})")

    def col(name):
        return sens[:, _sensor(model, name)]

    phi, phi_dot = col("disk_angle")[:, 0], col("disk_rate")[:, 0]
    pos = np.stack([np.hstack([col(f"finger{i}_x_pos"), col(f"finger{i}_y_pos")]) for i in (1, 2)], axis=1)
    vel = np.stack([np.hstack([col(f"finger{i}_x_vel"), col(f"finger{i}_y_vel")]) for i in (1, 2)], axis=1)
    x_plan = sample_plan_states(plan, t)
    x_sim = cartesian_to_polar(phi, phi_dot, pos, vel, (x_plan[0, 3], x_plan[0, 7]))
    pos_plan, _ = polar_to_cartesian(x_plan)

    lay = mjcf.contact_sensor_layout()
    force = np.zeros((len(t), 4))
    in_contact = np.zeros((len(t), 2), bool)
    penetration = np.zeros((len(t), 2))
    for i in range(2):
        c = col(f"finger{i + 1}_contact")
        found, fcf, dist = c[:, lay["found"]][:, 0] > 0, c[:, lay["force"]], c[:, lay["dist"]][:, 0]
        normal, tangent = c[:, lay["normal"]], c[:, lay["tangent"]]
        tangent2 = np.cross(normal, tangent)
        fw = fcf[:, :1] * normal + fcf[:, 1:2] * tangent + fcf[:, 2:3] * tangent2  # on the disk, world
        force[:, 2 * i: 2 * i + 2] = np.where(found[:, None], fw[:, :2], 0.0)
        in_contact[:, i] = found & (dist < 0)
        penetration[:, i] = np.where(in_contact[:, i], -dist, 0.0)

    initial = np.asarray([plan.x[0, 2 + 4 * i] <= task.contact_radius_m + 1e-9 for i in range(2)])
    # events from the whole run, the settling window included (the plan's last landing is due at its
    # very end); every time series stops at the plan's duration
    t_run = np.arange(n_steps + 1 + n_settle) * dt
    in_contact_run = np.zeros((len(t_run), 2), bool)
    for i in range(2):
        c = sens_run[:, _sensor(model, f"finger{i + 1}_contact")]
        in_contact_run[:, i] = (c[:, lay["found"]][:, 0] > 0) & (c[:, lay["dist"]][:, 0] < 0)
    events = contact_events(t_run, in_contact_run, initial)
    say(f"replay done: {n_steps / max(wall, 1e-9):.3g} steps/s, {len(events)} contact events")
    return Replay(
        t=t, x_sim=x_sim, x_plan=x_plan, finger_pos_sim=pos, finger_pos_plan=pos_plan, u=ctrl,
        contact_force_sim=force, contact_force_plan=sample_knots(plan.t, plan.contact_force, t),
        in_contact=in_contact, penetration_m=penetration, mode=planned_mode(plan, t),
        contact_events=events, timestep_s=dt, wall_time_s=wall)


def mj_step_rate(model: mujoco.MjModel, n_steps: int = 20000, plan: GraspPlan | None = None) -> float:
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
        ctrl = control_averages(plan, t, dt)
        x0 = _seed_penetration(model, data, plan, np.asarray(plan.x[0], float), ctrl[0])
        _set_plan_state(model, data, x0)
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for row in ctrl:
        data.ctrl[:] = row
        step(model, data)
    return n_steps / (time.perf_counter() - t0)
