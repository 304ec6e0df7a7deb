"""MuJoCo replay of a grasp-gait plan: open loop with its feedforward forces, or with the bench's
tracking controller in the loop.

Control modes (`validate.control`): "feedforward" applies the plan's forces only, the whole control
sequence computed up front and the simulation run in C by one `mujoco.rollout` call; "tracking" runs
the controller (`validate.tracking`) at its own rate on the bench's simulated sensors
(`validate.bench`): the simulator advances one controller tick per `mujoco.rollout` call (its state
and solver warm start carried over, so the steps are those of one long rollout), and between ticks
the controller reads the tick's sensor rows and writes its command into the rows where it acts. A
`Perturbation` (`validate.perturb`) builds the simulated model from a perturbed task, perturbed
simulator settings and, by name, the disk's geometry error and the motors' lag (`validate.bench`),
and adds the motors' force noise, the delays, initial offsets and the sensors' noise; the plan and
the controller stay nominal.

Every step's sensor readings (the true state) are recorded; all derived quantities (polar state,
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

Initial state: the plan's state at t = 0 with the perturbation's offsets, each finger on the simulated
rim (the planned one unless the disk's geometry is perturbed), except that a finger that pushes at
t = 0 (planned normal force > 0) starts at the penetration MuJoCo's soft contact needs to carry that
force (a few nanometres to micrometres), so the replay neither starts with a contact transient nor
reports a spurious break/make pair at t = 0. Lagged motors start at their first command.

Commands, feedforward: rows of ctrl are computed for every step up front; a command delay of d steps
shifts every row d steps later (the first row fills the gap). Tracking (N simulator steps per tick,
D = the loop delay in whole steps, at least one): tick j measures at step jN from the rows of steps
jN − N + 1 … jN, and its command fills the rows [jN + D, jN + D + N); before the first command arrives
the motors hold it (the loop ran before t = 0). In both modes the motors' force noise is a force on
the slides (`qfrc_applied`) after their lag. A duration that is not a whole number of steps is
rounded up to the next step (the plan holds its final state beyond its end).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from graspgait.models import mjcf
from graspgait.models.limits import replay_steps
from graspgait.models.literals import plural, rate_text
from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import (FINGER, FINGERS, PHI, PHI_DOT, R_COLS, THETA_COLS, cartesian_to_polar,
                                    normal_tangential, polar_to_cartesian)
from graspgait.models.task import Task
from graspgait.planner.interp import sample_knots
from graspgait.planner.planfile import Plan
from graspgait.models.mjstate import seed_penetration, set_motor_lag_state, set_plan_state
from graspgait.planner.controls import SETTLE_S, control_averages, settle_steps, sphere_tip_plan, step_inputs
from graspgait.validate.bench import Sensors, build_model, place_on_rim
from graspgait.validate.control import Control, resolve_control
from graspgait.validate.perturb import Perturbation, perturbed_task
from graspgait.validate.plansample import planned_mode, sample_plan_states
from graspgait.validate.tracking import Controller
from graspgait.validate.types import ContactEvent, Replay

Progress = Callable[[str], None] | None

ROLLOUT_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what rollout starts from (time, qpos, qvel, act, ...)
CONTROL_SPEC = mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_QFRC_APPLIED.value
"""A control row: the motors' ctrl, then the force noise on every dof (qfrc_applied)."""


class ReplayInputError(ValueError):
    """A plan the MuJoCo model cannot represent (one line says why and what would work)."""


class ReplayDivergedError(RuntimeError):
    """The simulation produced non-finite values or MuJoCo warnings (instability)."""


# --- small helpers --------------------------------------------------------------------------------------
def _check_plan(plan: Plan, model: mujoco.MjModel | None, sim_task: Task | None = None) -> None:
    task = plan.task
    if task.tip_radius_m <= 0:
        raise ReplayInputError(
            f"tip_radius_m={task.tip_radius_m!r}: a point finger (the paper's constraint set) cannot be a MuJoCo "
            f"sphere; replay it with sphere tips of a small radius: graspgait simulate PLAN --tip-radius 0.001 "
            f"(SimSettings(point_tip_radius_m=0.001))")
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


def _delayed(rows: np.ndarray, steps: int) -> np.ndarray:
    """rows shifted `steps` later in time, the first row filling the gap."""
    if steps <= 0:
        return rows
    return np.vstack([np.repeat(rows[:1], steps, axis=0), rows[:-steps]])


def simulation_model(plan: Plan, settings: SimSettings, perturbation: Perturbation | None,
                     model: mujoco.MjModel | None = None) -> mujoco.MjModel:
    """The model a replay steps: `model` (checked against the perturbed task) or one built from the
    (perturbed) task and settings (`validate.bench.build_model`)."""
    p = perturbation or Perturbation()
    if model is None:
        try:
            return build_model(plan.task, settings, p)
        except ValueError as e:  # the task cannot be a MuJoCo model (tip radius 0, ...)
            raise ReplayInputError(str(e)) from None
    if p.geometry_changed or p.actuator_lag_s > 0:
        raise ReplayInputError("a given model cannot take the perturbation's disk geometry or motor lag; "
                               "leave model=None so the replay builds the perturbed model")
    _check_plan(plan, model, perturbed_task(plan.task, p))
    return model


def _initial_state(model, data, plan: Plan, p: Perturbation, ctrl0: np.ndarray) -> np.ndarray:
    """The FULLPHYSICS state the replay starts from (module docstring), `data` left there after
    `mj_forward`."""
    x0 = _initial_offsets(np.asarray(plan.x[0], float), p)
    if p.geometry_changed:  # on the real rim, read from the compiled geometry
        set_plan_state(model, data, x0)
        mujoco.mj_forward(model, data)
        x0 = place_on_rim(model, data, x0)
    x0 = seed_penetration(model, data, x0, plan.contact_force[0], ctrl0)
    set_plan_state(model, data, x0)
    data.ctrl[:] = ctrl0
    set_motor_lag_state(model, data, ctrl0)
    mujoco.mj_forward(model, data)
    state0 = np.empty(mujoco.mj_stateSize(model, ROLLOUT_STATE))
    mujoco.mj_getState(model, data, state0, ROLLOUT_STATE)
    return state0


def _motor_noise(plan: Plan, p: Perturbation, n: int, rng: np.random.Generator) -> np.ndarray | None:
    """(n, 4) N of white force noise per step (σ = fraction × the plan's largest |u|), or None."""
    if p.force_noise_fraction <= 0:
        return None
    return rng.normal(0.0, 1.0, (n, 4)) * (p.force_noise_fraction * float(np.max(np.abs(plan.u))))


def _slide_dofs(model) -> np.ndarray:
    """The dof of each slide in input order (finger1_x, finger1_y, finger2_x, finger2_y)."""
    return np.array([model.joint(name).dofadr[0] for name in mjcf.SLIDE_NAMES])


def replay(plan: Plan, *, model: mujoco.MjModel | None = None, control: Control | str | None = None,
           settings: SimSettings | None = None, perturbation: Perturbation | None = None,
           progress: Progress = None) -> Replay:
    """Replay `plan` in MuJoCo and record the time series (see module docstring).

    Args:
        plan: the grasp-gait plan; its task defines the model unless `model` is given.
        model: a compiled model of the (perturbed) task, e.g. `models.mjcf.compile_model(plan.task)`;
            default: generated from the task and `settings` (required for a perturbed disk or motor lag).
        control: "feedforward" (default), "tracking" (the bench controller, `validate.control`) or a
            `Control`.
        settings: simulator settings of the generated model (default `SimSettings()`).
        perturbation: model error, noise, delays and initial offsets (default: none).
        progress: called with short status messages.

    Raises:
        ReplayInputError: the plan cannot be represented by the model (e.g. tip radius 0), or the
            controller's tick is not a whole number of simulator steps.
        LimitError: the duration is not a whole number of steps, or beyond the memory budget.
        ReplayDivergedError: the simulation became non-finite or MuJoCo warned.
    """
    say = progress or (lambda msg: None)
    settings = settings or SimSettings()
    plan = sphere_tip_plan(plan, settings)  # a point-finger plan on the settings' sphere tips
    _check_plan(plan, None)
    ctl = resolve_control(control, plan)
    model = simulation_model(plan, settings, perturbation, model)
    p = perturbation or Perturbation()
    dt = float(model.opt.timestep)
    n_steps = replay_steps(plan.task.duration_s, dt)  # whole steps, within the memory budget, before allocating
    n_settle = settle_steps(dt)
    say(f"replaying {n_steps} steps of {dt * 1e3:g} ms in MuJoCo {mujoco.__version__} ({ctl.mode})")
    if ctl.tracking:
        rep = _tracking(plan, model, ctl, p, n_steps, n_settle)
    else:
        rep = _feedforward(plan, model, p, n_steps, n_settle)
    say(f"replay done: {rate_text(n_steps / max(rep.wall_time_s, 1e-9), 'steps')}, "
        f"{plural(len(rep.contact_events), 'contact event')}")
    return rep


def _feedforward(plan: Plan, model, p: Perturbation, n_steps: int, n_settle: int) -> Replay:
    """The open-loop replay: every ctrl row computed up front, one rollout."""
    data = mujoco.MjData(model)
    dt = float(model.opt.timestep)
    n_run = n_steps + 1 + n_settle
    u_run, _ = step_inputs(plan, dt, n_steps, n_settle)  # the recipe (planner.controls)
    ctrl = u_run[: n_steps + 1]
    ctrl_run = _delayed(mjcf.control_matrix(model, u_run), p.control_delay_steps)
    state0 = _initial_state(model, data, plan, p, ctrl_run[0])
    noise = _motor_noise(plan, p, n_run, np.random.default_rng(p.noise_seed))
    if noise is None:
        control, spec = ctrl_run, mujoco.mjtState.mjSTATE_CTRL.value
    else:
        control = np.zeros((n_run, model.nu + model.nv))
        control[:, :model.nu] = ctrl_run
        control[:, model.nu + _slide_dofs(model)] = noise
        spec = CONTROL_SPEC
    wall0 = time.perf_counter()
    _, sens_run = mj_rollout.rollout(model, data, state0[None, :], control[None, :, :], control_spec=spec, nstep=n_run)
    wall = time.perf_counter() - wall0
    _check_finite(sens_run[0, : n_steps + 1], data)
    motors = mjcf.motor_indices(model)
    u_applied = np.zeros_like(ctrl)
    u_applied[:, mjcf.ctrl_columns(model, plan.input_names)] = ctrl_run[: n_steps + 1][:, motors]
    return _replay_from_rows(plan, model, sens_run[0], n_steps, u_applied, None, wall)


def _check_finite(sens: np.ndarray, data) -> None:
    if not np.all(np.isfinite(sens)) or np.any(data.warning.number > 0):
        bad = [mujoco.mjtWarning(k).name for k in np.flatnonzero(data.warning.number)]
        raise ReplayDivergedError(f"MuJoCo replay diverged (non-finite state or warnings {bad})")


def _tracking(plan: Plan, model, ctl: Control, p: Perturbation, n_steps: int, n_settle: int) -> Replay:
    """The closed loop: the controller between ticks, the simulator one tick per rollout call."""
    data = mujoco.MjData(model)
    dt = float(model.opt.timestep)
    n_run = n_steps + 1 + n_settle
    N = int(round(ctl.spec.tick_s / dt))
    if N < 1 or not math.isclose(N * dt, ctl.spec.tick_s, rel_tol=1e-9):
        raise ReplayInputError(f"the controller's tick {ctl.spec.tick_s:g} s is not a whole number of "
                               f"{dt:g} s simulator steps")
    D = max(1, int(round(p.loop_delay_s / dt)) + int(p.control_delay_steps))
    n_ticks = (n_run - 1) // N + 1
    nu, nv = model.nu, model.nv
    motors = mjcf.motor_indices(model)
    if not (nu == 4 and np.array_equal(motors[mjcf.ctrl_columns(model, plan.input_names)], np.arange(4))):
        raise ReplayInputError("the tracking replay needs the generated model's four force motors in input "
                               "order (models/mjcf.py)")
    # noise, in this order: the sensors' (validate.bench.Sensors), then the motors'
    rng = np.random.default_rng(p.noise_seed)
    sensors = Sensors(model, p, n_ticks, n_run, rng, ctl.gains.touch_threshold_N)
    noise = _motor_noise(plan, p, n_run, rng)
    controls = np.zeros((1, n_run + N + D + 1, nu + nv))
    C = controls[0]
    if noise is not None:
        C[:n_run, nu + _slide_dofs(model)] = noise

    ctrl0 = control_averages(plan, np.array([0.0]), dt)[0]
    state = _initial_state(model, data, plan, p, ctrl0)[None, :]
    controller = Controller(plan, ctl, SETTLE_S)
    cmds: list = []
    ffs: list = []
    c, ff = controller.step(0, sensors.read(0, data.sensordata[None, :].copy(), 0))
    cmds.append(c)
    ffs.append(ff)
    C[:, :4] = c  # the motors hold the first command until the next one acts
    if model.na:  # ... and a lagged motor's filter starts there
        mujoco.mj_setState(model, data, state[0], ROLLOUT_STATE)
        set_motor_lag_state(model, data, np.asarray(c, float))
        mujoco.mj_getState(model, data, state[0], ROLLOUT_STATE)
    sens = np.empty((1, n_run, model.nsensordata))
    states = np.empty((1, n_run, state.shape[1]))
    warm = np.zeros((1, nv))
    roll = mj_rollout.Rollout(nthread=0)
    core = roll.rollout_.rollout
    models, datas = [model], [data]
    read, step = sensors.read, controller.step
    S = sens[0]

    wall0 = time.perf_counter()
    end = min(N + 1, n_run)  # tick 0 also runs step 0
    core(models, datas, end, CONTROL_SPEC, state, warm, controls[:, 0:end], states[:, 0:end], sens[:, 0:end], None)
    state = states[:, end - 1]
    warm[0] = data.qacc_warmstart
    for j in range(1, n_ticks):
        m = j * N
        c, ff = step(j, read(j, S[m - N + 1: m + 1], m - N + 1))
        cmds.append(c)
        ffs.append(ff)
        C[m + D: m + D + N, :4] = c
        end = min(m + N + 1, n_run)
        if end > m + 1:
            core(models, datas, end - m - 1, CONTROL_SPEC, state, warm, controls[:, m + 1:end], states[:, m + 1:end],
                 sens[:, m + 1:end], None)
            state = states[:, end - 1]
            warm[0] = data.qacc_warmstart
    wall = time.perf_counter() - wall0
    roll.close()
    _check_finite(S[: n_steps + 1], data)
    # each row's command: tick j's from row jN + D on, tick 0's before
    rows = np.clip((np.arange(n_steps + 1) - D) // N, 0, len(cmds) - 1)
    cmd, ffr = np.asarray(cmds, float)[rows], np.asarray(ffs, float)[rows]
    return _replay_from_rows(plan, model, S, n_steps, ffr, cmd - ffr, wall)


def _replay_from_rows(plan: Plan, model, sens_run: np.ndarray, n_steps: int, u: np.ndarray,
                      u_feedback: np.ndarray | None, wall: float) -> Replay:
    """The Replay from every step's sensor rows (the settling window included for the events)."""
    task = plan.task
    dt = float(model.opt.timestep)
    t_run = np.arange(len(sens_run)) * dt
    t = t_run[: n_steps + 1]
    sens = sens_run[: n_steps + 1]

    def col(name):
        return sens[:, mjcf.sensor_slice(model, name)]

    x_plan = sample_plan_states(plan, t)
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

    initial = plan.x[0, R_COLS] <= task.contact_radius_m + 1e-9
    # events from the whole run, the settling window included (the plan's last landing is due at its
    # very end); every time series stops at the plan's duration
    in_contact_run = np.zeros((len(t_run), 2), bool)
    for k, i in enumerate(FINGERS):
        c = sens_run[:, mjcf.sensor_slice(model, f"finger{i}_contact")]
        in_contact_run[:, k] = (c[:, lay["found"]][:, 0] > 0) & (c[:, lay["dist"]][:, 0] < 0)
    events = contact_events(t_run, in_contact_run, initial)
    return Replay(
        t=t, x_sim=x_sim, x_plan=x_plan, finger_pos_sim=pos, finger_pos_plan=pos_plan, u=u,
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
        x0 = seed_penetration(model, data, np.asarray(plan.x[0], float), plan.contact_force[0], ctrl[0])
        set_plan_state(model, data, x0)
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for row in ctrl:
        data.ctrl[:] = row
        step(model, data)
    return n_steps / (time.perf_counter() - t0)
