"""The replay recipe of a plan: what a fixed-step simulator must apply, step by step, to execute it open
loop — the one home of the per-step inputs graspgait's own replay (`validate.replay`) applies and of
`Plan.controls`, the recipe handed to anyone's simulator (docs/formats.md, "Executing a plan in your own
simulator").

A step k of a fixed-step simulator spans [t_k, t_k + dt], t_k = k·dt, and holds one input. The recipe:
- every step's input is the exact average of the plan's u(t) over the step (`control_averages`), which
  gives the step the plan's impulse: sampling u at t_k instead leaves a first-order error in every
  finger's momentum that a free finger integrates over its flight (and lands late or early);
- the step that holds a lift-off (`liftoff_steps`) gives the lifting finger its planned net force instead
  (`liftoff_step_correction`): a contact cannot release part-way through a step;
- after the plan's end each finger holds the final grasp (`hold_controls`) for `SETTLE_S`, so the last
  landing, due at the very end, is seen;
- the initial state is the plan's at t = 0 with each pushing finger pressed to the depth that carries its
  planned force in the simulator's soft contact (`models.mjstate.seed_penetration`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from graspgait.models import mjcf, mjstate
from graspgait.models.dynamics import landing_push_N
from graspgait.models.files import atomic_write_bytes, atomic_write_text, npz_bytes
from graspgait.models.limits import replay_steps
from graspgait.models.state import FINGER, FINGERS, INPUT_NAMES, polar_to_world

if TYPE_CHECKING:  # `Plan` (planner.planfile) is never imported: its `Plan.controls` imports this module
    from graspgait.models.sim_settings import SimSettings

SETTLE_S = 0.1  # s simulated past the plan's end, holding the final grasp, so its last landing is seen
CONTROLS_FORMAT = "graspgait.controls/1"
CONTROLS_SUFFIXES = (".csv", ".npz")
ACTUATOR_NAMES = tuple(next(a for a, u in mjcf.ACTUATOR_INPUT.items() if u == name) for name in INPUT_NAMES)
"""The force motor driven by each plan input, in `INPUT_NAMES` order (u1x, u1y, u2x, u2y)."""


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


def liftoff_steps(plan: Plan, t0: np.ndarray, dt: float) -> list[tuple[int, int, float]]:
    """The steps that hold a lift-off strictly inside them: (step index k into t0, lifting finger, switch
    time s), in switch order. A lift-off on a step boundary (t = 0, whole-step switch times) holds none."""
    task = plan.task
    out = []
    for j, ts in enumerate(np.asarray(plan.switch_times, float), start=1):
        i = 3 - task.contact_finger(j)  # free after switch j: it held the disk until ts
        k = int(np.searchsorted(t0, ts, side="right")) - 1
        if k >= 0 and t0[k] < ts < t0[k] + dt:
            out.append((k, i, float(ts)))
    return out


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
    falls on a step boundary (`liftoff_steps`).
    """
    F = _knot_integral(np.asarray(plan.t, float), np.asarray(plan.contact_force, float), False)
    out = np.zeros((len(t0), len(plan.input_names)))
    for k, i, ts in liftoff_steps(plan, t0, dt):
        impulse = F(np.array([ts]))[0] - F(np.array([t0[k]]))[0]  # ∫ F from t_k to t_s (pre-switch rows)
        f = FINGER[i]
        out[k, [f.ux, f.uy]] -= impulse[[f.fx, f.fy]] / dt
    return out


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


def step_inputs(plan: Plan, dt: float, n_steps: int, n_settle: int) -> tuple[np.ndarray, np.ndarray]:
    """The recipe's inputs for steps 0 .. n_steps + n_settle (the plan's n_steps + 1 samples, then the
    settling window).

    Returns:
        (u, liftoff_finger): u (n_steps + 1 + n_settle, 4) N in INPUT_NAMES order; liftoff_finger (same
        length,) int, the finger whose lift-off the step holds (0: none).
    """
    t = np.arange(n_steps + 1) * dt  # samples t_0 .. t_N; N+1 steps give N+1 sensor rows
    u = control_averages(plan, t, dt) + liftoff_step_correction(plan, t, dt)
    u_run = np.vstack([u, np.repeat(hold_controls(plan)[None, :], n_settle, axis=0)])
    lift = np.zeros(len(u_run), int)
    for k, i, _ in liftoff_steps(plan, t, dt):
        lift[k] = i
    return u_run, lift


def sphere_tip_plan(plan: Plan, settings: SimSettings | None) -> Plan:
    """The plan a simulator with sphere tips executes: `plan` itself, or, for a point-finger plan (tip
    radius 0, the paper's set) with `settings.point_tip_radius_m` = ρ, the same plan on tips of radius ρ:
    every finger's r moved out by ρ (a touching finger's centre at R + ρ, a free finger's surface gap
    kept), everything else as planned (the O(ρ/R) change in the fingers' lever arms is not re-planned)."""
    rho = None if settings is None else settings.point_tip_radius_m
    if rho is None or plan.task.tip_radius_m > 0:
        return plan
    x = np.array(plan.x, float)
    for i in FINGERS:
        x[:, FINGER[i].r] += rho
    return dataclasses.replace(plan, task=plan.task.replace(tip_radius_m=float(rho)), x=x)


def settle_steps(dt: float) -> int:
    """Steps of the settling window after the plan's end (`SETTLE_S`)."""
    return int(round(SETTLE_S / dt))


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Controls:
    """A plan's replay recipe for a fixed-step simulator (module docstring; docs/formats.md).

    Attributes:
        timestep_s: dt, s: the recipe holds for this step only.
        duration_s: the plan's duration, s; rows beyond it hold the final grasp (`SETTLE_S`).
        time_s: (n,) s, t_k = k·dt, the start of each step.
        inputs: (n, 4) N, the force each motor applies over step k, columns `actuator_names` (world frame,
            along each slide's +axis).
        liftoff_finger: (n,) int, the finger whose lift-off step k holds (0: none).
        actuator_names: the actuators, in the columns' order.
        joint_names: the joints of the initial state.
        initial_qpos: (5,) the initial positions by joint (rad for the hinge, m: the tip centre's world
            coordinate for a slide).
        initial_qvel: (5,) rad/s, m/s.
        initial_penetration_m: (2,) m, how far each finger starts inside the disk (0: on the rim or free).
        settings: the simulator settings the penetration was found under (its contact softness).
    """

    timestep_s: float
    duration_s: float
    time_s: np.ndarray
    inputs: np.ndarray
    liftoff_finger: np.ndarray
    initial_qpos: np.ndarray
    initial_qvel: np.ndarray
    initial_penetration_m: np.ndarray
    settings: SimSettings
    actuator_names: tuple[str, ...] = ACTUATOR_NAMES
    joint_names: tuple[str, ...] = mjcf.JOINT_NAMES

    def series(self, name: str) -> np.ndarray:
        """(n,) one column by name: "time_s", "liftoff_finger" or an actuator's name."""
        if name == "time_s":
            return self.time_s
        if name == "liftoff_finger":
            return self.liftoff_finger
        if name in self.actuator_names:
            return self.inputs[:, self.actuator_names.index(name)]
        raise KeyError(f"unknown series {name!r}; known: time_s, liftoff_finger, {', '.join(self.actuator_names)}")

    def initial(self, joint: str) -> tuple[float, float]:
        """(qpos, qvel) of one joint at t = 0, by name."""
        if joint not in self.joint_names:
            raise KeyError(f"unknown joint {joint!r}; known: {', '.join(self.joint_names)}")
        k = self.joint_names.index(joint)
        return float(self.initial_qpos[k]), float(self.initial_qvel[k])

    def __repr__(self) -> str:
        lifts = ", ".join(f"finger {int(i)} at step {int(k)}" for k, i in
                          zip(np.flatnonzero(self.liftoff_finger), self.liftoff_finger[self.liftoff_finger > 0]))
        return (f"Controls({len(self.time_s)} steps of {self.timestep_s:g} s to {self.time_s[-1]:g} s "
                f"(plan {self.duration_s:g} s); lift-off steps: {lifts or 'none'}; "
                f"initial penetration {', '.join(f'{d:.3g}' for d in self.initial_penetration_m)} m)")


def plan_controls(plan: Plan, timestep_s: float, settings: SimSettings | None = None) -> Controls:
    """The replay recipe of `plan` for a simulator stepping `timestep_s` (see `Plan.controls`)."""
    import mujoco

    from graspgait.models.sim_settings import SimSettings

    st = (settings or SimSettings()).replace(timestep_s=float(timestep_s))
    plan = sphere_tip_plan(plan, st)
    n_steps = replay_steps(plan.task.duration_s, st.timestep_s)
    u_run, lift = step_inputs(plan, st.timestep_s, n_steps, settle_steps(st.timestep_s))
    model = mjcf.compile_model(plan.task, st)
    data = mujoco.MjData(model)
    x0 = np.asarray(plan.x[0], float)
    seeded = mjstate.seed_penetration(model, data, x0, plan.contact_force[0], mjcf.control_matrix(model, u_run[:1])[0])
    qpos, qvel = mjstate.joint_state(seeded)
    return Controls(timestep_s=st.timestep_s, duration_s=plan.task.duration_s,
                    time_s=np.arange(len(u_run)) * st.timestep_s, inputs=u_run, liftoff_finger=lift,
                    initial_qpos=qpos, initial_qvel=qvel,
                    initial_penetration_m=np.array([x0[FINGER[i].r] - seeded[FINGER[i].r] for i in FINGERS]),
                    settings=st)


def _num(v: float) -> str:
    """The shortest text that reads back to the same double."""
    return repr(float(v))


def controls_csv(c: Controls) -> str:
    """The recipe as CSV text: `#` lines of metadata (`# keyword name=value ...`), one header row, one row
    per step."""
    st = c.settings
    head = [
        f"# recipe format={CONTROLS_FORMAT} timestep_s={_num(c.timestep_s)} duration_s={_num(c.duration_s)} "
        f"steps={len(c.time_s)}",
        "# initial_qpos " + " ".join(f"{n}={_num(v)}" for n, v in zip(c.joint_names, c.initial_qpos)),
        "# initial_qvel " + " ".join(f"{n}={_num(v)}" for n, v in zip(c.joint_names, c.initial_qvel)),
        "# initial_penetration_m " + " ".join(f"finger{i}={_num(v)}" for i, v in zip(FINGERS, c.initial_penetration_m)),
        f"# penetration_found_with contact_timeconst_s={_num(st.effective_contact_timeconst_s)} "
        f"contact_dampratio={_num(st.contact_dampratio)} "
        f"contact_solimp={','.join(_num(v) for v in st.contact_solimp)}",
    ]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("time_s",) + c.actuator_names + ("liftoff_finger",))
    for t, row, lift in zip(c.time_s, c.inputs, c.liftoff_finger):
        w.writerow([_num(t)] + [_num(v) for v in row] + [str(int(lift))])
    return "\n".join(head) + "\n" + buf.getvalue()


def controls_npz(c: Controls) -> bytes:
    """The recipe as the bytes of an .npz archive (no pickle; same recipe, same bytes)."""
    st = c.settings
    return npz_bytes({
        "format": np.array(CONTROLS_FORMAT), "timestep_s": np.array(c.timestep_s), "duration_s": np.array(c.duration_s),
        "time_s": c.time_s, "inputs": c.inputs, "actuator_names": np.array(c.actuator_names),
        "liftoff_finger": c.liftoff_finger.astype(np.int64), "joint_names": np.array(c.joint_names),
        "initial_qpos": c.initial_qpos, "initial_qvel": c.initial_qvel,
        "initial_penetration_m": c.initial_penetration_m,
        "contact_timeconst_s": np.array(st.effective_contact_timeconst_s),
        "contact_dampratio": np.array(st.contact_dampratio), "contact_solimp": np.array(st.contact_solimp)})


def write_controls(c: Controls, path: str | os.PathLike) -> None:
    """Write the recipe to `path` (atomically), CSV or NPZ by its suffix.

    Raises:
        ValueError: the suffix is neither .csv nor .npz.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        atomic_write_text(path, controls_csv(c))
    elif suffix == ".npz":
        atomic_write_bytes(path, controls_npz(c))
    else:
        raise ValueError(f"{os.fspath(path)!r}: a controls file ends in .csv or .npz")
