"""A plan-convention state as a MuJoCo state of the two-finger / disk model, read and written by joint name,
and the initial penetration that lets a pushing finger carry its planned force from t = 0.

MuJoCo's contact is soft: a tip pressed on the disk carries a normal force only while it penetrates. A
finger that pushes at t = 0 started exactly on the rim would carry no force in the first steps, so the
disk would lag the plan and the finger's contact would chatter; started at the depth whose contact force
equals the planned one (a few nanometres to micrometres), it carries the planned force from the first step.
That depth is a property of the model's contact softness (solref, solimp, timestep), so it is found in the
very model that is stepped (`seed_penetration`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from graspgait.models import mjcf
from graspgait.models.state import FINGER, FINGERS, PHI, PHI_DOT, normal_tangential, polar_to_cartesian

SEED_ITERATIONS = 4  # secant steps to find the initial penetration (force is affine in depth: 2 suffice)
SEED_FIRST_DEPTH_M = 1e-7  # the secant's second point: inside the contact, far below any planned depth's scale


def joint_state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel), each (5,) in `models.mjcf.JOINT_NAMES` order, of the plan-convention state x (10,):
    the hinge's angle (rad) and rate (rad/s), each slide's tip-centre world coordinate (m) and rate (m/s)."""
    pos, vel = polar_to_cartesian(np.asarray(x, float))
    qpos, qvel = [x[PHI]], [x[PHI_DOT]]
    for k, _ in enumerate(FINGERS):
        for axis in (0, 1):
            qpos.append(pos[k, axis])
            qvel.append(vel[k, axis])
    return np.array(qpos, float), np.array(qvel, float)


def set_plan_state(model: mujoco.MjModel, data: mujoco.MjData, x: np.ndarray) -> None:
    """Reset `data` and set its joints, by name, to the plan-convention state x (10,)."""
    qpos, qvel = joint_state(x)
    mujoco.mj_resetData(model, data)
    for name, q, v in zip(mjcf.JOINT_NAMES, qpos, qvel):
        jnt = model.joint(name)
        data.qpos[jnt.qposadr[0]], data.qvel[jnt.dofadr[0]] = q, v


def set_motor_lag_state(model: mujoco.MjModel, data: mujoco.MjData, ctrl: np.ndarray) -> None:
    """Each lagged motor's filter state = its ctrl: the command was held before t = 0, so the replay does
    not start with a lag transient."""
    for a in range(model.nu):
        adr = model.actuator_actadr[a]
        if adr >= 0:
            data.act[adr] = ctrl[a]


def seed_penetration(model: mujoco.MjModel, data: mujoco.MjData, x0: np.ndarray, contact_force0: np.ndarray,
                     ctrl0: np.ndarray) -> np.ndarray:
    """x0 (10,) with each initially pushing finger moved radially in to the depth that carries its planned
    normal force in `model`'s soft contact (secant on depth; the force is affine in depth there).

    Args:
        x0: the plan-convention initial state, each finger of the initial grasp on the rim.
        contact_force0: (4,) N, the planned force each finger exerts on the disk at t = 0 (F1x, F1y, F2x, F2y).
        ctrl0: (nu,) the first step's ctrl row (the push the contact answers).

    Returns:
        (10,) the seeded state; `data` is left at some trial depth (set the state again before use).
    """
    x0 = np.asarray(x0, float).copy()
    F0 = np.asarray(contact_force0, float)
    lay = mjcf.contact_sensor_layout()
    for i in FINGERS:
        f = FINGER[i]
        fn_plan = normal_tangential(x0[f.theta], F0[f.fx], F0[f.fy])[0]
        if fn_plan <= 0:
            continue
        sl = mjcf.sensor_slice(model, f"finger{i}_contact")
        r_touch = x0[f.r]

        def normal_force(depth: float) -> float:
            x = x0.copy()
            x[f.r] = r_touch - depth
            set_plan_state(model, data, x)
            data.ctrl[:] = ctrl0
            set_motor_lag_state(model, data, ctrl0)
            mujoco.mj_forward(model, data)
            block = data.sensordata[sl]
            return float(block[lay["force"]][0]) if block[lay["found"]][0] > 0 else 0.0

        d0, d1 = 0.0, SEED_FIRST_DEPTH_M
        f0, f1 = normal_force(d0), normal_force(d1)
        for _ in range(SEED_ITERATIONS):
            if f1 == f0:
                break
            d_next = d1 + (fn_plan - f1) * (d1 - d0) / (f1 - f0)
            if d_next <= 0:  # the force near zero depth is the applied push's reaction, not the spring's:
                d_next = 0.5 * d1  # stay in contact (at depth 0 exactly no contact is found)
            d0, d1, f0 = d1, d_next, f1
            f1 = normal_force(d1)
        x0[f.r] = r_touch - max(d1, 0.0)
    return x0
