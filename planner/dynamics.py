"""Symbolic dynamics of the two-finger / disk system (paper eqs. 17–19), in CasADi.

The state is x = [φ, φ̇, r1, θ1, ṙ1, θ̇1, r2, θ2, ṙ2, θ̇2] (eq. 19); u = [u1x, u1y, u2x, u2y] are the
finger driving forces and F = [F1x, F1y, F2x, F2y] the forces each finger exerts on the disk, all in the
world frame. Contact forces act at the disk's rim, R·(cos θi, sin θi).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from models.task import Task


def finger_disk_rhs(task: Task, x, u, F):
    """ẋ = f(x, u, F) for the fingers as point masses in polar coordinates and the disk on its axis.

    Eq. 17: I·φ̈ = Σ R·(−Fix sin θi + Fiy cos θi). Eq. 18 solved for (r̈i, θ̈i): with the finger's
    acceleration a = (u_i − F_i)/m_i, r̈ = a·e_r + r·θ̇² and θ̈ = (a·e_θ − 2ṙθ̇)/r.

    Args:
        task: physical parameters (R, I, m1, m2).
        x: (10,) state, u: (4,) N, F: (4,) N; CasADi SX/MX or numpy.

    Returns:
        (10,) ẋ as a CasADi expression (or DM for numeric input).
    """
    R, inertia = task.disk_radius_m, task.disk_inertia_kgm2
    phi_dot = x[1]
    torque = 0
    out = [phi_dot, None]
    for i in range(2):
        r, th, rd, thd = x[2 + 4 * i], x[3 + 4 * i], x[4 + 4 * i], x[5 + 4 * i]
        Fx, Fy = F[2 * i], F[2 * i + 1]
        ux, uy = u[2 * i], u[2 * i + 1]
        m = task.finger_mass_kg[i]
        c, s = ca.cos(th), ca.sin(th)
        ax, ay = (ux - Fx) / m, (uy - Fy) / m
        a_r = ax * c + ay * s
        a_t = -ax * s + ay * c
        out += [rd, thd, a_r + r * thd**2, (a_t - 2 * rd * thd) / r]
        torque = torque + R * (-Fx * s + Fy * c)
    out[1] = torque / inertia
    return ca.vertcat(*out)


def dynamics_function(task: Task) -> ca.Function:
    """CasADi Function f(x[10], u[4], F[4]) -> xdot[10] (see `finger_disk_rhs`)."""
    x, u, F = ca.SX.sym("x", 10), ca.SX.sym("u", 4), ca.SX.sym("F", 4)
    return ca.Function("finger_disk", [x, u, F], [finger_disk_rhs(task, x, u, F)], ["x", "u", "F"], ["xdot"])


def normal_tangential(theta, Fx, Fy):
    """Split the force a finger exerts on the disk at angle θ into (normal push ≥ 0, tangential).

    The normal push is −F·e_r (a finger pushing on the disk points inward); the tangential component
    F·e_θ is the one that turns the disk counter-clockwise.
    """
    c, s = ca.cos(theta), ca.sin(theta)
    return -(Fx * c + Fy * s), -Fx * s + Fy * c


def sticking_contact_force(task: Task, x, u, finger: int):
    """Contact forces (4,) [F1x, F1y, F2x, F2y] when `finger` sticks to the disk and the other is free.

    In the finger's polar frame, with u_r, u_t its drive and F_r, F_t the force it exerts on the disk,
    r̈ = 0 gives F_r = u_r + m·r·θ̇², and (R+ρ)·θ̈ = R·φ̈ with I·φ̈ = R·F_t gives
    F_t = (ρ_c·u_t/(m·r) − 2ρ_c·ṙ·θ̇/r) / (ρ_c/(m·r) + R²/I), ρ_c = R + ρ (eqs. 17–18 solved for F).

    Args:
        x: (10,) state, u: (4,) N (CasADi SX or numbers); finger: 1 or 2.
    """
    i = finger - 1
    R, Rc, inertia, m = task.disk_radius_m, task.contact_radius_m, task.disk_inertia_kgm2, task.finger_mass_kg[i]
    r, th, rd, thd = x[2 + 4 * i], x[3 + 4 * i], x[4 + 4 * i], x[5 + 4 * i]
    c, s = ca.cos(th), ca.sin(th)
    ux, uy = u[2 * i], u[2 * i + 1]
    u_r, u_t = ux * c + uy * s, -ux * s + uy * c
    F_r = u_r + m * r * thd**2
    F_t = (Rc * u_t / (m * r) - 2 * Rc * rd * thd / r) / (Rc / (m * r) + R**2 / inertia)
    Fx, Fy = F_r * c - F_t * s, F_r * s + F_t * c
    return ca.vertcat(*[(Fx if k == 2 * i else Fy) if 2 * i <= k < 2 * i + 2 else 0 for k in range(4)])


def rigid_contact_force(task: Task, x: np.ndarray, u: np.ndarray, finger: int) -> np.ndarray:
    """Contact force (N, world frame) a sticking finger exerts on the disk, from the rigid-contact model.

    Solves the two conditions a sticking tip must keep, r̈ = 0 and (R+ρ)·θ̈ = R·φ̈, which are linear in
    the finger's contact force; the other finger exerts none.

    Args:
        x: (10,) state, u: (4,) N, finger: 1 or 2 (the finger in contact).

    Returns:
        (4,) contact forces [F1x, F1y, F2x, F2y], N.
    """
    f = _numeric_rhs(task)
    i = finger - 1
    cols = []
    for k in range(3):
        F = np.zeros(4)
        if k < 2:
            F[2 * i + k] = 1.0
        xd = np.asarray(f(x, u, F)).ravel()
        g = np.array([xd[4 + 4 * i], task.contact_radius_m * xd[5 + 4 * i] - task.disk_radius_m * xd[1]])
        cols.append(g)
    g0 = cols[2]
    A = np.column_stack([cols[0] - g0, cols[1] - g0])  # the conditions are affine in F
    sol = np.linalg.solve(A, -g0)
    F = np.zeros(4)
    F[2 * i: 2 * i + 2] = sol
    return F


_RHS_CACHE: dict = {}


def _numeric_rhs(task: Task) -> ca.Function:
    key = task
    if key not in _RHS_CACHE:
        _RHS_CACHE[key] = dynamics_function(task)
    return _RHS_CACHE[key]
