"""The two-finger / disk state layout and the coordinate changes every part of graspgait shares.

State (paper eq. 19), inputs and contact forces, in this column order everywhere (plan.json, the
planner, the replay, the loggers):

    x = [phi, phi_dot, r1, theta1, r1_dot, theta1_dot, r2, theta2, r2_dot, theta2_dot]   rad, m, /s
    u = [u1x, u1y, u2x, u2y]      N, finger driving forces, world frame
    F = [F1x, F1y, F2x, F2y]      N, force each finger exerts on the disk, world frame

Finger i (1 or 2) is a point mass at polar coordinates (r_i, theta_i) about the disk axis. Read columns
through `FINGER[i]` (``x[..., FINGER[1].theta]``), never through bare offsets.

The polar frame of finger i has e_r = (cos θ, sin θ) and e_θ = (−sin θ, cos θ). The functions below work
on numpy arrays and on CasADi symbols alike.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

STATE_NAMES = ("phi", "phi_dot", "r1", "theta1", "r1_dot", "theta1_dot", "r2", "theta2", "r2_dot", "theta2_dot")
INPUT_NAMES = ("u1x", "u1y", "u2x", "u2y")
CONTACT_FORCE_NAMES = ("F1x", "F1y", "F2x", "F2y")
NX, NU, NF = len(STATE_NAMES), len(INPUT_NAMES), len(CONTACT_FORCE_NAMES)

PHI, PHI_DOT = STATE_NAMES.index("phi"), STATE_NAMES.index("phi_dot")


class FingerColumns(NamedTuple):
    """Column indices of one finger: in x (r, theta, r_dot, theta_dot), in u (ux, uy), in F (fx, fy)."""

    r: int
    theta: int
    r_dot: int
    theta_dot: int
    ux: int
    uy: int
    fx: int
    fy: int

    @property
    def polar(self) -> list[int]:
        """[r, theta, r_dot, theta_dot] columns of x."""
        return [self.r, self.theta, self.r_dot, self.theta_dot]

    @property
    def u(self) -> slice:
        """The finger's (ux, uy) columns of u."""
        return slice(self.ux, self.uy + 1)

    @property
    def f(self) -> slice:
        """The finger's (fx, fy) columns of F."""
        return slice(self.fx, self.fy + 1)


def _finger(i: int) -> FingerColumns:
    s = STATE_NAMES.index
    return FingerColumns(s(f"r{i}"), s(f"theta{i}"), s(f"r{i}_dot"), s(f"theta{i}_dot"),
                         INPUT_NAMES.index(f"u{i}x"), INPUT_NAMES.index(f"u{i}y"),
                         CONTACT_FORCE_NAMES.index(f"F{i}x"), CONTACT_FORCE_NAMES.index(f"F{i}y"))


FINGERS = (1, 2)
FINGER = {i: _finger(i) for i in FINGERS}
"""Column indices of finger 1 and finger 2."""
R_COLS = [FINGER[i].r for i in FINGERS]
THETA_COLS = [FINGER[i].theta for i in FINGERS]
"""x[..., THETA_COLS] is (..., 2): both fingers' angles."""

CONE_AXIS_RAD = {1: 0.0, 2: math.pi}
"""Axis of each finger's workspace cone (paper eq. 20); at t = 0 finger i sits on it."""


def other(finger: int) -> int:
    """The other finger (2 for 1, 1 for 2)."""
    return 3 - finger


def _cos_sin(theta):
    if isinstance(theta, (int, float, np.ndarray, np.generic)):
        return np.cos(theta), np.sin(theta)
    import casadi as ca

    return ca.cos(theta), ca.sin(theta)


class PolarFrame:
    """The polar frame (e_r, e_θ) of a point at angle θ about the disk axis, numpy or CasADi.

    cos θ and sin θ are evaluated once per frame, so a symbolic expression that changes several vectors
    into the same frame shares them.
    """

    def __init__(self, theta):
        self.cos, self.sin = _cos_sin(theta)

    def to_polar(self, vx, vy):
        """A world-frame vector (vx, vy) as (radial, tangential) components along e_r, e_θ."""
        return vx * self.cos + vy * self.sin, -vx * self.sin + vy * self.cos

    def to_world(self, radial, tangential):
        """(radial, tangential) components along e_r, e_θ as a world-frame vector (vx, vy)."""
        return radial * self.cos - tangential * self.sin, radial * self.sin + tangential * self.cos

    def normal_tangential(self, fx, fy):
        """Split the force (fx, fy) a finger at this angle exerts on the disk into (normal push,
        tangential): the push is −F·e_r (positive toward the axis); F·e_θ turns the disk counter-clockwise."""
        radial, tangential = self.to_polar(fx, fy)
        return -radial, tangential


def world_to_polar(theta, vx, vy):
    """A world-frame vector (vx, vy) at angle θ as (radial, tangential) components along e_r, e_θ."""
    return PolarFrame(theta).to_polar(vx, vy)


def polar_to_world(theta, radial, tangential):
    """(radial, tangential) components along e_r, e_θ at angle θ as a world-frame vector (vx, vy)."""
    return PolarFrame(theta).to_world(radial, tangential)


def normal_tangential(theta, fx, fy):
    """(normal push, tangential) of the force (fx, fy) a finger at angle θ exerts on the disk
    (see `PolarFrame.normal_tangential`)."""
    return PolarFrame(theta).normal_tangential(fx, fy)


def contact_components(force: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal push and tangential part of both fingers' forces on the disk.

    Args:
        force: (n, 4) F1x, F1y, F2x, F2y, N, world frame.
        theta: (n, 2) angle of each finger about the disk axis, rad.

    Returns:
        (normal (n, 2), tangential (n, 2)), N: normal > 0 when pushing, tangential along e_θ.
    """
    force = np.asarray(force, float)
    return normal_tangential(np.asarray(theta, float), force[:, 0::2], force[:, 1::2])


def finger_magnitudes(pairs: np.ndarray) -> np.ndarray:
    """Each finger's vector length in a table of (x1, y1, x2, y2) rows (inputs u1x..u2y, forces F1x..F2y).

    Args:
        pairs: (n, 4) world-frame components, in any one unit.

    Returns:
        (n, 2) the length of finger 1's and finger 2's vector, same unit.
    """
    pairs = np.asarray(pairs, float)
    return np.hypot(pairs[:, 0::2], pairs[:, 1::2])


def polar_to_cartesian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finger tip positions and velocities in the world frame.

    Args:
        x: (..., 10) states.

    Returns:
        (pos, vel): (..., 2, 2) m and m/s, [finger index 0|1, (x, y)].
    """
    x = np.asarray(x, float)
    pos, vel = np.empty(x.shape[:-1] + (2, 2)), np.empty(x.shape[:-1] + (2, 2))
    for k, i in enumerate(FINGERS):
        f = FINGER[i]
        r, rd, thd = x[..., f.r], x[..., f.r_dot], x[..., f.theta_dot]
        frame = PolarFrame(x[..., f.theta])
        pos[..., k, 0], pos[..., k, 1] = frame.to_world(r, 0.0)
        vel[..., k, 0], vel[..., k, 1] = frame.to_world(rd, r * thd)
    return pos, vel


def cartesian_to_polar(phi: np.ndarray, phi_dot: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                       theta_ref: tuple[float, float]) -> np.ndarray:
    """Inverse of `polar_to_cartesian`, plus the disk: (n, 10) states.

    Args:
        phi, phi_dot: (n,) disk angle (rad) and rate (rad/s).
        pos, vel: (n, 2, 2) tip positions (m) and velocities (m/s), world frame.
        theta_ref: each finger's angle at the first sample, rad: θ is unwrapped and put on its branch.
    """
    n = pos.shape[0]
    x = np.empty((n, NX))
    x[:, PHI], x[:, PHI_DOT] = phi, phi_dot
    for k, i in enumerate(FINGERS):
        f = FINGER[i]
        px, py, vx, vy = pos[:, k, 0], pos[:, k, 1], vel[:, k, 0], vel[:, k, 1]
        r = np.hypot(px, py)
        th = np.unwrap(np.arctan2(py, px))
        th += 2 * np.pi * np.round((theta_ref[k] - th[0]) / (2 * np.pi))
        rd, vt = world_to_polar(th, vx, vy)
        x[:, f.r], x[:, f.theta], x[:, f.r_dot], x[:, f.theta_dot] = r, th, rd, vt / r
    return x


def slip_velocity(x: np.ndarray, finger: int, disk_radius_m: float) -> np.ndarray:
    """(n,) m/s, the tip's tangential velocity minus the disk surface's, r·θ̇ − R·φ̇ (0 when sticking)."""
    f = FINGER[finger]
    return x[..., f.r] * x[..., f.theta_dot] - disk_radius_m * x[..., PHI_DOT]
