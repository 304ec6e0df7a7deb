"""The bench: the simulated world a replay runs in, and what a tracking controller may read of it.

World side (the controller never sees any of it; docs/bench.md):
- `build_model`: the perturbed task and settings (`validate.perturb`), the disk's geometry error (its
  geom's centre moved off the hinge axis in the disk's body frame, its radius scaled; the mass stays
  on the axis) and each force motor's first-order lag (MuJoCo `filterexact` dynamics, exact
  integration), all edited by name on the model's `MjSpec`;
- `place_on_rim`: the initial fingers put on the real rim;
- `Sensors`: the readings of one controller tick from MuJoCo's sensor rows, with the trial's noise
  (drawn up front from its noise seed, so a trial is deterministic and costs no per-step Python):

| channel | reading at tick j (time t_j) | noise |
|---|---|---|
| finger tip x, y (each finger) | slide `jointpos` at t_j | σ = `position_noise_m` per axis |
| finger tip ẋ, ẏ | slide `jointvel` at t_j | σ = `velocity_noise_m_s` per axis |
| disk encoder φ, φ̇ | hinge `jointpos` / `jointvel` at t_j | σ = `angle_noise_rad`, `rate_noise_rad_s` |
| fingertip load cell: the force the finger exerts on the disk, world x, y | the tick's average of the contact sensor's force (an anti-aliased sample), turned into the world frame with the tick's latest contact frame | σ = `force_sensor_noise_N` per axis |
| touch (each finger) | a comparator on the per-step normal force plus per-step noise σ = `force_sensor_noise_N`, threshold from the controller's design, **latched over the tick** (a landing's force spike lasts 0.2–0.4 ms, a fifth of a tick) | — |
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from graspgait.models import mjcf
from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import FINGER, FINGERS
from graspgait.models.task import Task
from graspgait.validate.perturb import Perturbation, perturbed_settings, perturbed_task


def build_model(task: Task, settings: SimSettings, p: Perturbation) -> mujoco.MjModel:
    """The simulated model of `task` under `settings` and the perturbation `p` (the nominal model's own
    `models.mjcf.compile_model` when `p` changes neither the disk's geometry nor the motors).

    Raises:
        ValueError: the task cannot be a MuJoCo model (e.g. tip radius 0).
    """
    spec = mjcf.build_spec(perturbed_task(task, p), perturbed_settings(settings, p))
    if p.geometry_changed:
        disk = spec.geom("disk")
        disk.size[0] = task.disk_radius_m * p.disk_radius_factor
        disk.pos[0] = p.disk_offset_m * math.cos(p.disk_offset_angle_rad)
        disk.pos[1] = p.disk_offset_m * math.sin(p.disk_offset_angle_rad)
    if p.actuator_lag_s > 0:
        for name in mjcf.ACTUATOR_INPUT:
            act = spec.actuator(name)
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            act.dynprm[0] = p.actuator_lag_s
    return spec.compile()


def place_on_rim(model: mujoco.MjModel, data: mujoco.MjData, x0: np.ndarray) -> np.ndarray:
    """x0 with each finger's r set where its tip just touches the compiled model's rim along its θ (with
    the disk at x0's angle: `data` must hold x0's configuration after `mj_forward`). The rim is read from
    the compiled geometry, which is what MuJoCo simulates."""
    x0 = x0.copy()
    cx, cy = (float(v) for v in data.geom("disk").xpos[:2])
    rc = float(model.geom("disk").size[0]) + float(model.geom("finger1_tip").size[0])
    for i in FINGERS:
        f = FINGER[i]
        ux, uy = math.cos(x0[f.theta]), math.sin(x0[f.theta])
        a = cx * ux + cy * uy
        x0[f.r] = a + math.sqrt(rc * rc - (cx * cx + cy * cy) + a * a)
    return x0


class Readings(NamedTuple):
    """What the controller receives at one tick (noisy; world frame; SI; plain floats).

    pos, vel: tip x, y of finger 1 then finger 2, and their rates (4 each).
    phi, phi_dot: the disk encoder's angle and rate.
    force: the force each finger exerts on the disk, F1x, F1y, F2x, F2y: the load cells' tick average.
    touch: each finger's touch comparator, latched over the tick.
    """

    pos: list
    vel: list
    phi: float
    phi_dot: float
    force: list
    touch: tuple


class Sensors:
    """The bench's sensors on MuJoCo's sensor rows (module docstring). Every noise sample is drawn up
    front from `rng` in a fixed order, so the same noise seed gives the same readings."""

    def __init__(self, model: mujoco.MjModel, p: Perturbation, n_ticks: int, n_steps: int,
                 rng: np.random.Generator, touch_threshold_N: float):
        def adr(name: str) -> int:
            return int(model.sensor(name).adr[0])

        lay = mjcf.contact_sensor_layout()
        width = sum(mjcf.CONTACT_SENSOR_FIELD_SIZE[f] for f in mjcf.CONTACT_SENSOR_DATA)
        c1, c2 = adr("finger1_contact"), adr("finger2_contact")
        if c2 != c1 + width:
            raise ValueError("the bench's sensors need finger2_contact right after finger1_contact (models/mjcf.py)")
        # per tick: the sum over the tick's rows of both contact blocks (one slice), the per-step normal
        # force of each finger (one strided slice), and the last row
        self.contacts = slice(c1, c1 + 2 * width)
        self.normals = slice(c1 + lay["force"].start, c1 + width + lay["force"].start + 1, width)
        self.force_at = [width * k + lay["force"].start for k in (0, 1)]       # in the contact sum
        self.pos_at = [adr(f"finger{i}_{a}_pos") for i in FINGERS for a in "xy"]
        self.vel_at = [adr(f"finger{i}_{a}_vel") for i in FINGERS for a in "xy"]
        self.phi_at, self.rate_at = adr("disk_angle"), adr("disk_rate")
        self.frame_at = [(c + lay["found"].start, c + lay["normal"].start, c + lay["tangent"].start) for c in (c1, c2)]
        # noise, in this order (docs/bench.md): positions, velocities, angle, rate, load cells, comparator
        self.n_pos = (rng.normal(0.0, 1.0, (n_ticks, 4)) * p.position_noise_m).tolist()
        self.n_vel = (rng.normal(0.0, 1.0, (n_ticks, 4)) * p.velocity_noise_m_s).tolist()
        self.n_phi = (rng.normal(0.0, 1.0, n_ticks) * p.angle_noise_rad).tolist()
        self.n_rate = (rng.normal(0.0, 1.0, n_ticks) * p.rate_noise_rad_s).tolist()
        self.n_force = (rng.normal(0.0, 1.0, (n_ticks, 4)) * p.force_sensor_noise_N).tolist()
        self.n_touch = rng.normal(0.0, 1.0, (n_steps, 2)) * p.force_sensor_noise_N
        self.threshold = float(touch_threshold_N)

    def read(self, j: int, rows: np.ndarray, first_row: int) -> Readings:
        """Tick j's readings from the sensor rows of its last tick (rows[-1] is the instant t_j; rows[0]
        is simulator step `first_row`, which indexes the comparator's per-step noise)."""
        n = len(rows)
        last = rows[-1].tolist()
        total = rows[:, self.contacts].sum(axis=0).tolist()     # Σ over the tick, both contact blocks
        fast = (rows[:, self.normals] + self.n_touch[first_row:first_row + n]).max(axis=0).tolist()
        thr = self.threshold
        force = [0.0, 0.0, 0.0, 0.0]
        for k in (0, 1):
            a = self.force_at[k]
            f0, f1, f2 = total[a] / n, total[a + 1] / n, total[a + 2] / n     # the tick average, contact frame
            if f0 == 0.0 and f1 == 0.0 and f2 == 0.0:
                continue                                        # no contact within the tick
            found, na, ta = self.frame_at[k]
            fr = last
            if not last[found] > 0:                             # the latest row of the tick in contact
                fr = rows[int(np.flatnonzero(rows[:, found] > 0)[-1])].tolist()
            n0, n1, n2 = fr[na], fr[na + 1], fr[na + 2]
            t0, t1, t2 = fr[ta], fr[ta + 1], fr[ta + 2]
            force[2 * k] = f0 * n0 + f1 * t0 + f2 * (n1 * t2 - n2 * t1)
            force[2 * k + 1] = f0 * n1 + f1 * t1 + f2 * (n2 * t0 - n0 * t2)
        npos, nvel, nfor = self.n_pos[j], self.n_vel[j], self.n_force[j]
        p, v = self.pos_at, self.vel_at
        return Readings([last[p[0]] + npos[0], last[p[1]] + npos[1], last[p[2]] + npos[2], last[p[3]] + npos[3]],
                        [last[v[0]] + nvel[0], last[v[1]] + nvel[1], last[v[2]] + nvel[2], last[v[3]] + nvel[3]],
                        last[self.phi_at] + self.n_phi[j], last[self.rate_at] + self.n_rate[j],
                        [force[0] + nfor[0], force[1] + nfor[1], force[2] + nfor[2], force[3] + nfor[3]],
                        (fast[0] > thr, fast[1] > thr))
