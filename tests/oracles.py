"""Test oracles that do not trust the planner's transcription: a rigid-contact re-integration of a
plan's inputs, and the sticking contact force solved numerically."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from graspgait.models.state import FINGER, PHI_DOT
from graspgait.models.task import Task
from graspgait.models.dynamics import dynamics_function, finger_disk_rhs, sticking_contact_force
from graspgait.planner.interp import sample_knots
from graspgait.planner.planfile import Plan

REINTEGRATION_STEP_S = 1e-3  # s, RK4 step; its own error (~dt⁴) is far below the plan's accuracy


def _rigid_rhs(task, contact_finger: int) -> ca.Function:
    """ẋ = f(x, u) with finger `contact_finger` stuck to the disk and the other free (F = 0)."""
    x, u = ca.SX.sym("x", 10), ca.SX.sym("u", 4)
    F = sticking_contact_force(task, x, u, contact_finger)
    return ca.Function("rigid", [x, u], [finger_disk_rhs(task, x, u, F)])


def _rk4_step(f: ca.Function) -> ca.Function:
    x, u0, um, u1, h = ca.SX.sym("x", 10), ca.SX.sym("u0", 4), ca.SX.sym("um", 4), ca.SX.sym("u1", 4), ca.SX.sym("h")
    k1 = f(x, u0)
    k2 = f(x + h / 2 * k1, um)
    k3 = f(x + h / 2 * k2, um)
    k4 = f(x + h * k3, u1)
    return ca.Function("rk4", [x, u0, um, u1, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def plastic_landing(task, x: np.ndarray, finger: int) -> np.ndarray:
    """State just after `finger` lands on the disk as a rigid, sticking (plastic) contact.

    The landing impulse stops the finger's radial motion and makes its rim speed equal the disk's,
    conserving the angular momentum of finger and disk about the axis: with θ̇⁺ = (R/(R+ρ))·φ̇⁺,
    m·r·θ̇⁺·r + I·φ̇⁺ = m·r²·θ̇ + I·φ̇ (the tangential impulse acts at the rim on the disk and at the tip
    on the finger, both perpendicular to the same radius). A plan that lands with matched velocities
    passes through unchanged up to its discretisation error.
    """
    x = x.copy()
    f = FINGER[finger]
    m, I = task.finger_mass_kg[finger - 1], task.disk_inertia_kgm2
    r, thd, phid = x[f.r], x[f.theta_dot], x[PHI_DOT]
    k = task.disk_radius_m / task.contact_radius_m
    phid_new = (m * r * r * thd + I * phid) / (m * r * r * k + I)
    x[PHI_DOT], x[f.theta_dot], x[f.r_dot] = phid_new, k * phid_new, 0.0
    return x


def reintegrate(plan: Plan, step_s: float = REINTEGRATION_STEP_S) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the plan's own u(t) (per its u_interpolation) through the rigid-contact model with RK4.

    Each phase is integrated from its switch to the next in equal steps of at most `step_s`; at each
    switch the landing finger sticks through a plastic impact (`plastic_landing`).

    Returns:
        (t (n,), x (n, 10)): times, s, and states along the re-integration.
    """
    task = plan.task
    x = plan.x[0].copy()
    ts, xs = [0.0], [x.copy()]
    bounds = np.concatenate([[0.0], plan.switch_times, [task.duration_s]])
    zoh = plan.u_interpolation == "zoh"
    for j in range(task.n_switches + 1):
        if j > 0:
            x = plastic_landing(task, x, task.contact_finger(j))
        m = plan.phase == j
        tk, uk = plan.t[m], plan.u[m]
        step = _rk4_step(_rigid_rhs(task, task.contact_finger(j)))
        n = max(1, math.ceil((bounds[j + 1] - bounds[j]) / step_s - 1e-9))
        h = (bounds[j + 1] - bounds[j]) / n
        tgrid = bounds[j] + h * np.arange(n + 1)
        u_at = sample_knots(tk, uk, np.concatenate([tgrid, tgrid[:-1] + h / 2]), zoh=zoh)
        # zero-order hold must not reach past a knot inside a step: sample the held value at step start
        u_nodes, u_mid = u_at[: n + 1], u_at[n + 1:]
        if zoh:
            u_mid = u_nodes[:-1]
            u_end = u_nodes[:-1]
        else:
            u_end = u_nodes[1:]
        stepper = step.mapaccum(n)
        xs_phase = np.asarray(stepper(x, u_nodes[:-1].T, u_mid.T, u_end.T, h)).T
        x = xs_phase[-1].copy()
        ts.extend(tgrid[1:])
        xs.extend(xs_phase)
    return np.asarray(ts), np.asarray(xs)


def rigid_contact_force(task: Task, x: np.ndarray, u: np.ndarray, finger: int) -> np.ndarray:
    """Contact force (N, world frame) a sticking finger exerts on the disk, solved numerically.

    The two conditions a sticking tip must keep, r̈ = 0 and (R+ρ)·θ̈ = R·φ̈, are affine in the finger's
    contact force: evaluate them at F = 0 and at the two unit forces and solve the 2×2 system.

    Returns:
        (4,) contact forces [F1x, F1y, F2x, F2y], N; the other finger exerts none.
    """
    f = dynamics_function(task)
    fc = FINGER[finger]

    def conditions(F):
        xd = np.asarray(f(x, u, F)).ravel()
        return np.array([xd[fc.r_dot], task.contact_radius_m * xd[fc.theta_dot] - task.disk_radius_m * xd[PHI_DOT]])

    g0 = conditions(np.zeros(4))
    cols = []
    for k in (fc.fx, fc.fy):
        F = np.zeros(4)
        F[k] = 1.0
        cols.append(conditions(F) - g0)
    F = np.zeros(4)
    F[[fc.fx, fc.fy]] = np.linalg.solve(np.column_stack(cols), -g0)
    return F
