"""Drawing geometry of the task: the one home of what every view draws where.

The MuJoCo scene (models/mjcf.py), the MCAP and Rerun loggers and the video all draw the same disk,
workspace cones, rim contact points and force arrows from these functions, so the views agree. All
lengths are metres in the world frame (disk axis at the origin, the plane of motion z = 0), angles
radians, quaternions (x, y, z, w).
"""

from __future__ import annotations

import math

import numpy as np

from graspgait.models.state import CONE_AXIS_RAD
from graspgait.models.task import Task

CONE_DRAW_MARGIN_PER_DISK_RADIUS = 0.3
"""The workspace cones are drawn out to this far beyond the farthest a finger goes (the rim plus tip
radius plus the lift-off clearance), so each tip always sits well inside its cone's picture."""

TIP_DRAW_DIAMETER_PER_DISK_RADIUS = 0.08
"""Finger tips are drawn at least this big (in disk radii) in the scene views: the real tip (2 cm on a
1 m disk by default) is a speck at the scale that shows the whole disk. The disk and the cones are to
scale; the tips are enlarged (the views say so)."""

RIM_SEGMENTS = 96
"""Segments of a drawn rim circle (a 1 m disk's polygon then deviates < 0.6 mm from the circle)."""

CONE_ARC_SEGMENTS = 24
"""Segments of the outer arc of a drawn workspace cone."""


def cone_draw_radius_m(task: Task) -> float:
    """How far from the axis the workspace cones are drawn, m."""
    return task.disk_radius_m + task.tip_radius_m + task.clearance_m + CONE_DRAW_MARGIN_PER_DISK_RADIUS * task.disk_radius_m


def tip_draw_radius_m(task: Task) -> float:
    """Radius at which a finger tip is drawn (at least the real tip radius), m."""
    return max(task.tip_radius_m, 0.5 * TIP_DRAW_DIAMETER_PER_DISK_RADIUS * task.disk_radius_m)


def cone_outline_xy(task: Task, finger: int, n_arc: int = CONE_ARC_SEGMENTS) -> np.ndarray:
    """Closed outline of finger `finger`'s workspace cone: apex, outer arc, apex. (n_arc + 3, 2) m."""
    c, a = CONE_AXIS_RAD[finger], task.workspace_half_angle_rad
    r = cone_draw_radius_m(task)
    arc = np.linspace(c - a, c + a, n_arc + 1)
    pts = np.column_stack([r * np.cos(arc), r * np.sin(arc)])
    return np.vstack([[0.0, 0.0], pts, [0.0, 0.0]])


def cone_fan_triangles_xy(task: Task, finger: int, n_arc: int = CONE_ARC_SEGMENTS) -> np.ndarray:
    """The filled cone as a fan of triangles (apex, arc point k, arc point k+1). (n_arc, 3, 2) m."""
    arc = cone_outline_xy(task, finger, n_arc)[1:-1]
    apex = np.zeros((n_arc, 1, 2))
    return np.concatenate([apex, arc[:-1, None, :], arc[1:, None, :]], axis=1)


def cone_edges_xy(task: Task, finger: int) -> np.ndarray:
    """The two straight edges of a cone, apex to outer end: (2, 2, 2) m (edge, end, xy)."""
    c, a = CONE_AXIS_RAD[finger], task.workspace_half_angle_rad
    r = cone_draw_radius_m(task)
    return np.array([[[0.0, 0.0], [r * math.cos(e), r * math.sin(e)]] for e in (c - a, c + a)])


def cone_label_xy(task: Task, finger: int) -> tuple[float, float]:
    """Where a cone's label goes: under the outer end of the cone's lower edge, clear of the cone (a
    finger never leaves its cone), so a label never covers a tip."""
    r, c, a = cone_draw_radius_m(task), CONE_AXIS_RAD[finger], task.workspace_half_angle_rad
    x = r * math.cos(c) * math.cos(a)
    y = -r * math.sin(a) - 0.14 * task.disk_radius_m
    return x, y


def rim_xy(radius_m: float, n: int = RIM_SEGMENTS) -> np.ndarray:
    """n points evenly round a circle of `radius_m` (not closed). (n, 2) m."""
    ang = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([radius_m * np.cos(ang), radius_m * np.sin(ang)])


def ring_xy(centres: np.ndarray, radius_m: float, n: int = 32) -> np.ndarray:
    """Closed circles of `radius_m` about each centre: centres (..., 2) → (..., n + 1, 2) m."""
    ang = np.linspace(0.0, 2 * math.pi, n + 1)
    circle = radius_m * np.column_stack([np.cos(ang), np.sin(ang)])
    return np.asarray(centres, float)[..., None, :] + circle


def contact_points_xy(radius_m: float, theta: np.ndarray) -> np.ndarray:
    """The rim point under each finger at polar angle θ: (...,) rad → (..., 2) m."""
    theta = np.asarray(theta, float)
    return radius_m * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotations by `yaw` about +z: (...,) rad → (..., 4)."""
    yaw = np.asarray(yaw, float)
    q = np.zeros(yaw.shape + (4,))
    q[..., 2], q[..., 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    return q


def arrow_poses(head_xy: np.ndarray, vector_xy: np.ndarray) -> dict[str, np.ndarray]:
    """Arrows that end at `head_xy` and point along `vector_xy` (both (..., 2) m).

    Returns:
        {"tail": (..., 2) m, "length": (...,) m, "quaternion": (..., 4) unit (x, y, z, w) turning +x onto
        the arrow}. A zero vector gets length 0 and the identity quaternion (never an all-zero one).
    """
    head = np.asarray(head_xy, float)
    vec = np.asarray(vector_xy, float)
    length = np.linalg.norm(vec, axis=-1)
    yaw = np.where(length > 0, np.arctan2(vec[..., 1], vec[..., 0]), 0.0)
    return {"tail": head - vec, "length": length, "quaternion": yaw_quaternion(yaw)}
