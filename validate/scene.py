"""What the views of a replay draw beside the raw time series: one home for the loggers and the video.

The geometry (cones, rim, arrow poses) lives in `models.geometry`; this module derives, from a plan and
its replay, the quantities every view shows the same way: the friction limit the planner used, the
length scale of the force arrows, the labels and colours of the mode and contact lanes, and an optional
feedback-force series.
"""

from __future__ import annotations

import numpy as np

from graspgait.models import palette
from graspgait.models.task import Task
from graspgait.planner.planfile import Plan
from graspgait.validate.types import Replay

FORCE_ARROW_MAX_LENGTH_PER_DISK_RADIUS = 0.45
"""The largest planned contact force of a run is drawn this long (in disk radii): long enough to read
its direction at the scale that shows the whole disk, short enough to stay inside the drawn cones."""

def friction_margin(plan: Plan) -> float | None:
    """The fraction of μ the planner allowed the contact forces, as the plan records it (None for the
    paper's constraint set, which has no friction limit)."""
    return plan.planner.friction_limit_fraction


def friction_limit_coefficient(plan: Plan) -> float | None:
    """The friction limit the plan was made under, as a coefficient: |F_t| ≤ this × F_n (None: no limit)."""
    margin = friction_margin(plan)
    return None if margin is None else margin * plan.task.friction_coefficient


def force_scale_m_per_N(plan: Plan, replay: Replay) -> float:
    """Drawn length of a force arrow per newton: the largest planned contact force gets
    FORCE_ARROW_MAX_LENGTH_PER_DISK_RADIUS disk radii."""
    f = np.asarray(replay.contact_force_plan, float).reshape(-1, 2, 2)
    fmax = float(np.max(np.linalg.norm(f, axis=-1), initial=0.0))
    if fmax <= 0:
        fmax = plan.task.min_normal_force_N
    return FORCE_ARROW_MAX_LENGTH_PER_DISK_RADIUS * plan.task.disk_radius_m / fmax


def mode_label(task: Task, phase: int) -> str:
    """'D1: finger 2 holds' — the planned mode of phase `phase` and the finger that holds the disk."""
    return f"{task.modes[phase]}: finger {task.contact_finger(phase)} holds"


def mode_states(task: Task) -> tuple[list[str], list[palette.RGBA]]:
    """Every planned-mode label with its colour (the holding finger's colour)."""
    labels, colours = [], []
    for j in range(task.n_switches + 1):
        lab = mode_label(task, j)
        if lab not in labels:
            labels.append(lab)
            colours.append(palette.mode_color(task.contact_finger(j)))
    return labels, colours


CONTACT_STATES = ("contact", "free")
"""The two states of a finger's contact lane."""


def contact_state_colour(finger: int, state: str) -> palette.RGBA:
    """A finger's lane is its own colour while it touches the disk and neutral grey while it is free."""
    return palette.FINGER[finger] if state == "contact" else palette.NEUTRAL


def feedback_force(replay) -> np.ndarray | None:
    """The replay's feedback-force series `u_feedback` (n, 4) N (u1x, u1y, u2x, u2y), if it has one that is
    not all zero; None otherwise (an open-loop replay)."""
    fb = getattr(replay, "u_feedback", None)
    if fb is None:
        return None
    fb = np.asarray(fb, float)
    if fb.shape != (np.asarray(replay.t).size, 4) or not np.any(fb != 0):
        return None
    return fb


# --- decimation: what the loggers keep of a series -----------------------------------------------------
def decimation_step(timestep_s: float, rate_hz: float) -> int:
    """Replay samples per logged interval: k = round(1 / (rate_hz · timestep_s)), at least 1."""
    return max(1, int(round(1.0 / (rate_hz * timestep_s))))


def logged_indices(replay: Replay, rate_hz: float, values: np.ndarray | None = None) -> np.ndarray:
    """Indices of the replay samples a logger keeps at `rate_hz`, in time order.

    Always every k-th sample from the first (k = `decimation_step`) and the last sample. With `values`,
    also the envelope: in each interval of k samples, the sample where each column is least and the
    one where it is greatest (the "M4" decimation: first, last, min, max per interval), so a line
    through the kept samples reaches every peak and trough of every column and no spike is lost.

    Args:
        replay: the replay (its `t` and `timestep_s` are used).
        rate_hz: the regular rate, Hz.
        values: (n, m) the series as logged, one row per replay sample; non-finite entries are ignored.

    Returns:
        (n_kept,) int64 sample indices, increasing, without repeats.
    """
    n = np.asarray(replay.t).size
    k = decimation_step(replay.timestep_s, rate_hz)
    grid = np.arange(0, n, k)
    if values is None:
        return np.union1d(grid, [n - 1]).astype(np.int64)
    v = np.asarray(values, float).reshape(n, -1)
    n_int = -(-n // k)
    pad = n_int * k - n
    keep = [grid, np.array([n - 1])]
    for fill, pick in ((np.inf, np.argmin), (-np.inf, np.argmax)):
        w = np.where(np.isfinite(v), v, fill)
        w = np.concatenate([w, np.full((pad, w.shape[1]), fill)]).reshape(n_int, k, -1)
        j = pick(w, axis=1)  # (n_int, m): position inside each interval (0 where a column is all fill)
        keep.append((j + (np.arange(n_int) * k)[:, None]).ravel())
    idx = np.unique(np.concatenate(keep))
    return idx[idx < n].astype(np.int64)
