"""The finger-disk dynamics the planner and the oracles share (graspgait.models.dynamics): the paper's
eqs. 17-18 by finite differences in Cartesian form, and the closed-form sticking contact force against
the one solved numerically from the sticking conditions."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from graspgait.models.dynamics import finger_disk_rhs, sticking_contact_force
from graspgait.models.state import CONE_AXIS_RAD, FINGER, FINGERS, PHI, PHI_DOT, STATE_NAMES
from graspgait.models.task import Task
from oracles import rigid_contact_force


def _fd_cartesian_check(task, x, u, F, h=1e-4):
    """Finger accelerations and disk acceleration by central differences of Cartesian positions."""
    xs = ca.SX.sym("x", 10)
    f = ca.Function("f", [xs], [finger_disk_rhs(task, xs, ca.DM(u), ca.DM(F))])

    def rk4(x0, dt):
        k1 = np.asarray(f(x0)).ravel()
        k2 = np.asarray(f(x0 + dt / 2 * k1)).ravel()
        k3 = np.asarray(f(x0 + dt / 2 * k2)).ravel()
        k4 = np.asarray(f(x0 + dt * k3)).ravel()
        return x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    xp, xm = rk4(x, h), rk4(x, -h)

    def cart(xx, i):
        r, th = xx[FINGER[i].r], xx[FINGER[i].theta]
        return np.array([r * math.cos(th), r * math.sin(th)])

    acc = {i: (cart(xp, i) - 2 * cart(x, i) + cart(xm, i)) / h**2 for i in FINGERS}
    phi_dd = (xp[PHI] - 2 * x[PHI] + xm[PHI]) / h**2
    return acc, phi_dd


def test_dynamics_match_eqs_17_18_by_finite_differences():
    """m·p̈ = u − F for each finger (eq. 18) and I·φ̈ = Σ (R e_r) × F (eq. 17), in Cartesian form."""
    task = Task(disk_inertia_kgm2=0.7, finger_mass_kg=(1.3, 0.8))
    rng = np.random.default_rng(0)
    fd_tol = 1e-5  # central differences at h = 1e-4 s: O(h²) truncation and O(eps/h²) round-off
    for _ in range(5):
        x = np.zeros(len(STATE_NAMES))
        x[PHI], x[PHI_DOT] = rng.uniform(-1, 1, 2)
        for i in FINGERS:
            f = FINGER[i]
            x[f.r], x[f.theta] = rng.uniform(1.0, 1.3), CONE_AXIS_RAD[i] + rng.uniform(-0.3, 0.3)
            x[f.r_dot], x[f.theta_dot] = rng.uniform(-1, 1, 2)
        u, F = rng.normal(size=4), rng.normal(size=4)
        acc, phi_dd = _fd_cartesian_check(task, x, u, F)
        for i in FINGERS:
            np.testing.assert_allclose(task.finger_mass_kg[i - 1] * acc[i], u[FINGER[i].u] - F[FINGER[i].f],
                                       atol=fd_tol * 10)
        R = task.disk_radius_m
        torque = sum(R * (math.cos(x[FINGER[i].theta]) * F[FINGER[i].fy] - math.sin(x[FINGER[i].theta]) * F[FINGER[i].fx])
                     for i in FINGERS)
        assert abs(task.disk_inertia_kgm2 * phi_dd - torque) < fd_tol * 10


def test_closed_form_sticking_force_solves_the_contact_conditions():
    """The closed-form sticking force equals the one solved numerically from r̈ = 0, (R+ρ)θ̈ = Rφ̈."""
    task = Task(disk_inertia_kgm2=0.7, finger_mass_kg=(1.3, 0.8))
    rng = np.random.default_rng(1)
    for finger in (1, 2):
        for _ in range(5):
            x = rng.normal(size=10)
            x[2], x[6] = 1.01 + abs(x[2]), 1.01 + abs(x[6])
            u = rng.normal(size=4)
            closed = np.asarray(ca.DM(sticking_contact_force(task, ca.DM(x), ca.DM(u), finger))).ravel()
            # round-off of a 2×2 solve on O(1) numbers
            np.testing.assert_allclose(closed, rigid_contact_force(task, x, u, finger), atol=1e-12)
