"""How a replay executes a plan: open loop (feedforward) or with feedback around it (tracking).

- feedforward: the plan's forces only — what validates a plan (`graspgait simulate`'s default).
- tracking: the plan's forces plus a PD servo on each finger slide around the planned trajectory,
  u = u_plan + Kp·(p_plan − p) + Kd·(v_plan − v), per world axis. The servos are MuJoCo's own position and
  velocity actuators (models/mjcf.py), so the feedback runs inside `mujoco.rollout`.

The gains are the same for every task, in units of the finger's mass: Kp = m·ω², Kd = 2·ζ·m·ω, a
critically damped (ζ = 1) second-order loop of bandwidth ω = TRACKING_BANDWIDTH_RAD_S, derived from:

- a floor: under the robustness study's model errors (finger mass ±5 %) a free finger's position error
  is about 0.05·a/ω² for planned accelerations a ≈ 0.5 m/s²; a guarded landing at v_n = 5 mm/s touches
  δr/v_n late or early, and keeping that under 1 ms (δr ≤ 5 µm) needs ω ≥ 71 rad/s;
- a ceiling: were the study's 1 ms command delay inside the loop, a ζ = 1 loop (crossover ≈ 2.06·ω)
  would lose 2.06·ω·1 ms of phase margin: ω ≤ 127 rad/s keeps that under 15°; and the servo must be far
  softer than the soft contact it works against (k_c ≈ 5.6e7 N/m, measured: 0.5 N at 8.9 nm
  penetration), so a finger that sits its penetration depth inside the planned rim feels
  Kp·d ≈ 2e-4 of its planned normal force — no reference offset is needed in contact;
- ζ = 1: the fastest settling without overshoot, so a reference that steps at a landing (the reset
  ṙ: −v_n → 0) never drives the finger back off the rim.

ω = 100 rad/s lies between the two bounds. With m = 1 kg: Kp = 1e4 N/m, Kd = 200 N·s/m.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from graspgait.models.task import Task

CONTROL_MODES = ("feedforward", "tracking")
TRACKING_BANDWIDTH_RAD_S = 100.0
TRACKING_DAMPING_RATIO = 1.0


class ControlError(ValueError):
    """An unknown control mode or an invalid gain."""


@dataclasses.dataclass(frozen=True)
class Control:
    """The execution mode of a replay and, for tracking, its servo gains per finger.

    Attributes:
        mode: "feedforward" or "tracking".
        bandwidth_rad_s, damping_ratio: ω and ζ of the tracking loop (None for feedforward).
        kp_N_per_m, kd_N_s_per_m: (finger 1, finger 2) gains, m_i·ω² and 2·ζ·m_i·ω (None for feedforward).
    """

    mode: str = "feedforward"
    bandwidth_rad_s: float | None = None
    damping_ratio: float | None = None
    kp_N_per_m: tuple[float, float] | None = None
    kd_N_s_per_m: tuple[float, float] | None = None

    @property
    def tracking(self) -> bool:
        return self.mode == "tracking"

    @classmethod
    def feedforward(cls) -> "Control":
        return cls()

    @classmethod
    def for_task(cls, task: Task, bandwidth_rad_s: float = TRACKING_BANDWIDTH_RAD_S,
                 damping_ratio: float = TRACKING_DAMPING_RATIO) -> "Control":
        """Tracking gains for the fingers of `task` (the planned masses: the controller knows the plan,
        not the simulated model)."""
        if not (bandwidth_rad_s > 0 and damping_ratio > 0):
            raise ControlError(f"tracking needs bandwidth > 0 and damping ratio > 0, got {bandwidth_rad_s}, "
                               f"{damping_ratio}")
        w, z = float(bandwidth_rad_s), float(damping_ratio)
        m = task.finger_mass_kg
        return cls("tracking", w, z, tuple(mi * w * w for mi in m), tuple(2 * z * mi * w for mi in m))

    def to_dict(self) -> dict[str, Any]:
        """report.json's "control" block."""
        if not self.tracking:
            return {"mode": self.mode}
        return {"mode": self.mode, "bandwidth_rad_s": self.bandwidth_rad_s, "damping_ratio": self.damping_ratio,
                "kp_N_per_m": list(self.kp_N_per_m), "kd_N_s_per_m": list(self.kd_N_s_per_m)}


def resolve_control(control: Control | str | None, task: Task) -> Control:
    """A Control from a mode name ("feedforward", "tracking": the derived gains for `task`), None
    (feedforward) or a Control (returned as is)."""
    if control is None or control == "feedforward":
        return Control.feedforward()
    if control == "tracking":
        return Control.for_task(task)
    if isinstance(control, Control):
        if control.mode not in CONTROL_MODES:
            raise ControlError(f"unknown control mode {control.mode!r}; use one of {CONTROL_MODES}")
        return control
    raise ControlError(f"unknown control mode {control!r}; use one of {CONTROL_MODES}")
