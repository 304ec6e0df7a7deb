"""Data passed from the MuJoCo replay to the metrics and the loggers (a contract inside validate/)."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class ContactEvent:
    """A contact between a finger tip and the disk began ("make") or ended ("break")."""

    time_s: float
    finger: int  # 1 or 2
    kind: str  # "make" | "break"


@dataclasses.dataclass(frozen=True, eq=False)
class Replay:
    """Time series recorded by one replay of a plan (open loop or tracking), n samples at the simulator
    step; every sample is the simulator's true state (what the controller read is noisier).

    All arrays are plain numpy; the state columns follow planner.result.STATE_NAMES.

    Attributes:
        t: (n,) s, simulated time of each sample (0 .. duration).
        x_sim: (n, 10) simulated state in the plan's convention (phi, phi_dot, r1, theta1, ...).
        x_plan: (n, 10) planned state sampled at t.
        finger_pos_sim: (n, 2, 2) m, world xy of each finger tip centre (finger index 0, 1).
        finger_pos_plan: (n, 2, 2) m, planned world xy of each finger tip centre.
        u: (n, 4) N, the feedforward forces commanded (u1x, u1y, u2x, u2y): open loop the plan's (delayed)
            forces; tracking the feedforward share of each command (the plan's input at the time the
            command acts).
        contact_force_sim: (n, 4) N, force each finger exerts on the disk, world frame (F1x, F1y, F2x, F2y).
        contact_force_plan: (n, 4) N, planned contact force sampled at t.
        in_contact: (n, 2) bool, finger i touches the disk (a MuJoCo contact with negative distance).
        penetration_m: (n, 2) m, penetration depth of each finger (0 when not in contact).
        mode: (n,) int, planned phase index at each sample.
        contact_events: every observed make/break, in time order.
        timestep_s: the simulator step.
        wall_time_s: wall-clock seconds the stepping loop took.
        u_feedback: (n, 4) N, the tracking controller's feedback share of each command (command − `u`,
            u1x, u1y, u2x, u2y order); None for an open-loop (feedforward) replay. The motors' force noise
            and lag act on top of u + u_feedback.
    """

    t: np.ndarray
    x_sim: np.ndarray
    x_plan: np.ndarray
    finger_pos_sim: np.ndarray
    finger_pos_plan: np.ndarray
    u: np.ndarray
    contact_force_sim: np.ndarray
    contact_force_plan: np.ndarray
    in_contact: np.ndarray
    penetration_m: np.ndarray
    mode: np.ndarray
    contact_events: tuple[ContactEvent, ...]
    timestep_s: float
    wall_time_s: float
    u_feedback: np.ndarray | None = None
