"""The physical grasp-gait task: one frozen, validated description shared by planner and simulator.

Defaults are the example of Žefran & Kumar §4: a disk of radius 1 m turned 60° counter-clockwise by two
1 kg point-mass fingers whose workspaces are cones of half-angle α = 15° about θ = 0 (finger 1) and
θ = π (finger 2). The paper gives no disk inertia; 1 kg·m² over 10 s lands its constraint set near the
reported switch times (3.22 s, 7.01 s).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

MAX_SWITCHES = 12  # the most switches `--switches auto` and the validator consider
REACH_RTOL = 1e-9
"""Relative round-off allowance of the reach test `Task.reaches` (the one place it is decided): a
rotation within this of a gait's geometric reach counts as reachable (the planner then says whether it
can be done)."""


MAX_LANDING_SPEED_M_S = 0.05
"""The fastest guarded landing a Task accepts, m/s: beyond it the soft contact rebounds even under a
0.5 N push (measured in MuJoCo at the finger mass of 1 kg; see README "landings")."""


class TaskError(ValueError):
    """A task field has a value the physics or the planner cannot accept."""


def _check(cond: bool, field: str, value: Any, allowed: str) -> None:
    if not cond:
        raise TaskError(f"task field {field}={value!r} is invalid: allowed {allowed}")


@dataclasses.dataclass(frozen=True)
class Task:
    """Two fingers rotating a disk about its fixed axis in a horizontal plane (paper Fig. 4).

    Attributes:
        disk_radius_m: R, radius of the disk.
        disk_inertia_kgm2: I, moment of inertia of the disk about its axis.
        finger_mass_kg: (m1, m2), effective point masses of the two finger tips.
        tip_radius_m: ρ, radius of each spherical finger tip; a finger in contact has r = R + ρ.
        workspace_half_angle_rad: α, half-angle of each finger's workspace cone (paper eq. 20).
        friction_coefficient: μ, Coulomb friction between tip and disk.
        min_normal_force_N: the least normal force a contact finger must push with.
        rotation_rad: the counter-clockwise rotation of the disk to achieve.
        duration_s: the total time of the manoeuvre.
        n_switches: number of contact-mode switches; modes alternate D1, D2, D1, ... from D1.
        clearance_m: the free finger's minimum clearance above the disk at mid-phase; the bound
            shrinks smoothly (as (4τ(1−τ))², τ the phase fraction) to zero at the switches.
        landing_speed_m_s: v_n, the radial speed at which a free finger lands on the disk (a guarded
            landing: a plastic radial impact at the switch). 0 plans the paper's no-impact landings
            (tangential arrival with matched velocity). See DEFAULT_LANDING_SPEED_M_S.
    """

    disk_radius_m: float = 1.0
    disk_inertia_kgm2: float = 1.0
    finger_mass_kg: tuple[float, float] = (1.0, 1.0)
    tip_radius_m: float = 0.01
    workspace_half_angle_rad: float = math.radians(15.0)
    friction_coefficient: float = 1.0
    min_normal_force_N: float = 0.5
    rotation_rad: float = math.radians(60.0)
    duration_s: float = 10.0
    n_switches: int = 2
    clearance_m: float = 0.01
    landing_speed_m_s: float = 0.003

    def __post_init__(self) -> None:
        masses = self.finger_mass_kg
        if not isinstance(masses, tuple):
            try:
                masses = tuple(float(m) for m in masses)
            except TypeError:
                raise TaskError(f"task field finger_mass_kg={masses!r} is invalid: allowed a list of two masses > 0 kg")
            object.__setattr__(self, "finger_mass_kg", masses)
        for name in ("disk_radius_m", "disk_inertia_kgm2", "tip_radius_m", "workspace_half_angle_rad",
                     "friction_coefficient", "min_normal_force_N", "rotation_rad", "duration_s", "clearance_m",
                     "landing_speed_m_s"):
            v = getattr(self, name)
            _check(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v), name, v,
                   "a finite number")
        _check(len(masses) == 2, "finger_mass_kg", list(masses), "a list of two masses > 0 kg")
        for m in masses:
            _check(isinstance(m, (int, float)) and math.isfinite(m) and m > 0, "finger_mass_kg", list(masses),
                   "two finite masses > 0 kg")
        _check(self.disk_radius_m > 0, "disk_radius_m", self.disk_radius_m, "> 0 m")
        _check(self.disk_inertia_kgm2 > 0, "disk_inertia_kgm2", self.disk_inertia_kgm2, "> 0 kg·m²")
        _check(0 <= self.tip_radius_m < self.disk_radius_m, "tip_radius_m", self.tip_radius_m,
               f"0 <= tip_radius_m < disk_radius_m ({self.disk_radius_m} m)")
        a = self.workspace_half_angle_rad
        _check(0 < a < math.pi / 2, "workspace_half_angle_rad", a, "0 < alpha < pi/2 rad (0° < α < 90°)")
        _check(self.friction_coefficient >= 0, "friction_coefficient", self.friction_coefficient, ">= 0")
        _check(self.min_normal_force_N >= 0, "min_normal_force_N", self.min_normal_force_N, ">= 0 N")
        _check(self.duration_s > 0, "duration_s", self.duration_s, "> 0 s")
        _check(0 <= self.landing_speed_m_s <= MAX_LANDING_SPEED_M_S, "landing_speed_m_s", self.landing_speed_m_s,
               f"0 <= landing_speed_m_s <= {MAX_LANDING_SPEED_M_S} m/s (0: no-impact landings)")
        _check(0 <= self.clearance_m < self.disk_radius_m, "clearance_m", self.clearance_m,
               f"0 <= clearance_m < disk_radius_m ({self.disk_radius_m} m)")
        _check(isinstance(self.n_switches, int) and not isinstance(self.n_switches, bool)
               and 0 <= self.n_switches <= MAX_SWITCHES, "n_switches", self.n_switches,
               f"an integer 0..{MAX_SWITCHES}")
        reach = self.max_rotation_rad(MAX_SWITCHES)
        _check(0 < self.rotation_rad and self.reaches(MAX_SWITCHES), "rotation_rad", self.rotation_rad,
               f"0 < rotation_rad <= {reach:.4g} rad (the most {MAX_SWITCHES} switches can turn the disk "
               f"with alpha = {math.degrees(a):.4g}°)")

    # --- derived quantities -------------------------------------------------------------------------
    @property
    def contact_radius_m(self) -> float:
        """r of a finger in contact: the tip centre sits at R + ρ from the disk axis."""
        return self.disk_radius_m + self.tip_radius_m

    @property
    def modes(self) -> tuple[str, ...]:
        """Mode sequence D1, D2, D1, ... (D1: finger 2 holds the disk, finger 1 is free)."""
        return tuple("D1" if j % 2 == 0 else "D2" for j in range(self.n_switches + 1))

    def contact_finger(self, phase: int) -> int:
        """Finger (1 or 2) on the disk during phase `phase` (0-based)."""
        return 2 if phase % 2 == 0 else 1

    def max_rotation_rad(self, n_switches: int | None = None) -> float:
        """Most rotation a sticking gait with `n_switches` switches can achieve, rad.

        A contact finger's angle stays in its cone of width 2α and sticking gives R·Δφ = (R+ρ)·Δθ.
        Finger 2 starts at its cone's axis, so the first phase turns the disk at most α; every later
        phase can start at the lower edge and turn it 2α.
        """
        n = self.n_switches if n_switches is None else n_switches
        return self.workspace_half_angle_rad * (1 + 2 * n) * self.contact_radius_m / self.disk_radius_m

    def reaches(self, n_switches: int | None = None) -> bool:
        """Whether a gait with `n_switches` (default: the task's) can turn the disk by `rotation_rad`.

        The only reach test in graspgait: validation, the planner's infeasibility message and
        `--switches auto` all ask it.
        """
        return self.rotation_rad <= self.max_rotation_rad(n_switches) * (1 + REACH_RTOL)

    def min_switches(self) -> int | None:
        """Fewest switches whose gait can reach `rotation_rad`, or None if none up to MAX_SWITCHES."""
        return next((n for n in range(MAX_SWITCHES + 1) if self.reaches(n)), None)

    def replace(self, **changes: Any) -> "Task":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # --- serialisation ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form used in plan.json's "task" (SI units in the key names)."""
        d = dataclasses.asdict(self)
        d["finger_mass_kg"] = list(self.finger_mass_kg)
        d["modes"] = list(self.modes)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Task":
        """Inverse of `to_dict`; unknown keys are ignored, `modes` is checked against `n_switches`.

        Raises:
            TaskError: a field is missing, of the wrong kind, or out of range.
        """
        if not isinstance(d, Mapping):
            raise TaskError(f"task must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: d[k] for k in names if k in d}
        if "landing_speed_m_s" not in kwargs:  # plan files from before guarded landings: no-impact plans
            kwargs["landing_speed_m_s"] = 0.0
        if "n_switches" not in kwargs and "modes" in d:
            kwargs["n_switches"] = len(d["modes"]) - 1
        task = cls(**kwargs)
        if "modes" in d and list(d["modes"]) != list(task.modes):
            raise TaskError(f"task field modes={list(d['modes'])!r} is invalid: allowed {list(task.modes)} "
                            f"(alternating from D1, n_switches + 1 long)")
        return task
