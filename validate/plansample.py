"""The plan sampled the way the replay and the tracking controller read it: exact control averages over
a step or a tick, the lift-off step's correction, the planned state between knots (cubic Hermite on the
planner's dynamics), the grasp held after the plan's end, and the planned phase at a time."""

from __future__ import annotations

from typing import Callable

import numpy as np

from graspgait.models.dynamics import dynamics_function, landing_push_N
from graspgait.models.state import FINGER, FINGERS, polar_to_world
from graspgait.planner.interp import hermite_sample, knot_interval
from graspgait.planner.planfile import Plan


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
