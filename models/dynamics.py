"""The physics the planner and the replay share: the two-finger / disk dynamics (paper eqs. 17–19), the
sticking contact force, and the push of a finger that has just landed.

One home for the formulas, two kinds of operand: CasADi symbols (the planner differentiates the
expressions; the replay evaluates their Function at a plan's knots) and numpy arrays (the plan reader
checks a plan's x against its u, `graspgait.planner.plancheck`). The arithmetic is the same for both;
only the result is packed as the operands are (`_column`), and CasADi is imported only for symbols, so
reading a task or a plan does not load it.
The state, input and contact-force layouts are those of `graspgait.models.state`. Contact forces act
at the disk's rim, R·(cos θi, sin θi).
"""

from __future__ import annotations

import functools

from graspgait.models.state import FINGER, FINGERS, NF, NU, NX, PHI, PHI_DOT, PolarFrame
from graspgait.models.task import Task


def finger_disk_rhs(task: Task, x, u, F):
    """ẋ = f(x, u, F) for the fingers as point masses in polar coordinates and the disk on its axis.

    Eq. 17: I·φ̈ = Σ R·F_i·e_θ(θ_i). Eq. 18 solved for (r̈_i, θ̈_i): with the finger's acceleration
    a = (u_i − F_i)/m_i, r̈ = a·e_r + r·θ̇² and θ̈ = (a·e_θ − 2ṙθ̇)/r.

    Args:
        task: physical parameters (R, I, m1, m2).
        x: (10, ...) state, u: (4, ...) N, F: (4, ...) N; CasADi SX/MX, or numpy arrays (one column per
            point: rows are the components).

    Returns:
        (10, ...) ẋ: a CasADi expression for symbols, else a numpy array.
    """
    R = task.disk_radius_m
    out = [None] * NX
    out[PHI] = x[PHI_DOT]
    torque = 0
    for i in FINGERS:
        f = FINGER[i]
        r, th, rd, thd = x[f.r], x[f.theta], x[f.r_dot], x[f.theta_dot]
        m = task.finger_mass_kg[i - 1]
        frame = PolarFrame(th)
        a_r, a_t = frame.to_polar((u[f.ux] - F[f.fx]) / m, (u[f.uy] - F[f.fy]) / m)
        out[f.r], out[f.theta] = rd, thd
        out[f.r_dot], out[f.theta_dot] = a_r + r * thd**2, (a_t - 2 * rd * thd) / r
        torque = torque + R * frame.to_polar(F[f.fx], F[f.fy])[1]
    out[PHI_DOT] = torque / task.disk_inertia_kgm2
    return _column(out)


def _symbolic(v) -> bool:
    return type(v).__module__.split(".")[0] == "casadi"


def _column(parts: list):
    """The components as one column: CasADi's vertcat when any is a symbol (the planner's expressions,
    unchanged), else a numpy array with the components as rows (numbers broadcast)."""
    if any(_symbolic(p) for p in parts):
        import casadi as ca

        return ca.vertcat(*parts)
    import numpy as np

    return np.stack(np.broadcast_arrays(*[np.asarray(p, dtype=float) for p in parts]))


@functools.lru_cache(maxsize=64)
def dynamics_function(task: Task):
    """CasADi Function f(x[10], u[4], F[4]) -> xdot[10] (see `finger_disk_rhs`), one per task."""
    import casadi as ca

    x, u, F = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("F", NF)
    return ca.Function("finger_disk", [x, u, F], [finger_disk_rhs(task, x, u, F)], ["x", "u", "F"], ["xdot"])


def sticking_contact_force(task: Task, x, u, finger: int):
    """Contact forces (4,) [F1x, F1y, F2x, F2y] when `finger` sticks to the disk and the other is free.

    In the finger's polar frame, with u_r, u_t its drive and F_r, F_t the force it exerts on the disk,
    r̈ = 0 gives F_r = u_r + m·r·θ̇², and (R+ρ)·θ̈ = R·φ̈ with I·φ̈ = R·F_t gives
    F_t = (ρ_c·u_t/(m·r) − 2ρ_c·ṙ·θ̇/r) / (ρ_c/(m·r) + R²/I), ρ_c = R + ρ (eqs. 17–18 solved for F).

    Args:
        x: (10, ...) state, u: (4, ...) N (CasADi SX, or numpy arrays with the components as rows);
            finger: 1 or 2.
    """
    f = FINGER[finger]
    R, Rc, inertia = task.disk_radius_m, task.contact_radius_m, task.disk_inertia_kgm2
    m = task.finger_mass_kg[finger - 1]
    r, th, rd, thd = x[f.r], x[f.theta], x[f.r_dot], x[f.theta_dot]
    frame = PolarFrame(th)
    u_r, u_t = frame.to_polar(u[f.ux], u[f.uy])
    F_r = u_r + m * r * thd**2
    F_t = (Rc * u_t / (m * r) - 2 * Rc * rd * thd / r) / (Rc / (m * r) + R**2 / inertia)
    Fx, Fy = frame.to_world(F_r, F_t)
    out = [0] * NF
    out[f.fx], out[f.fy] = Fx, Fy
    return _column(out)


def landing_push_N(push_s_inv, finger_mass_kg, landing_speed_m_s):
    """The least normal force of a finger just after a guarded landing, N: push_s_inv × m × v_n.

    A finger that lands at v_n with a plastic radial impact must be pressed on hard enough that the soft
    contact cannot throw it back off; `push_s_inv` (1/s) is the planner's `landing_push_s_inv`, and a plan
    records the value it used. Numbers or CasADi expressions.
    """
    return push_s_inv * finger_mass_kg * landing_speed_m_s
