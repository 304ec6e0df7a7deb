"""The physical grasp-gait task: one frozen, validated description shared by planner and simulator.

Defaults are the example of Žefran & Kumar §4: a disk of radius 1 m turned 60° counter-clockwise by two
1 kg point-mass fingers whose workspaces are cones of half-angle α = 15° about θ = 0 (finger 1) and
θ = π (finger 2). The paper gives no disk inertia; 1 kg·m² over 10 s lands its constraint set near the
reported switch times (3.22 s, 7.01 s).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing
from typing import Any, Mapping

from graspgait.models.files import json_kind

MAX_SWITCHES = 12  # the most switches `--switches auto` and the validator consider
REACH_RTOL = 1e-9
"""Relative round-off allowance of the reach test `Task.reaches` (the one place it is decided): a
rotation within this of a gait's geometric reach counts as reachable (the planner then says whether it
can be done)."""


SIM_MIN_VALUE = 1e-15
"""Smallest positive size, mass or time graspgait accepts: MuJoCo's mjMINVAL, below which the simulator
treats a mass or inertia as zero (a task must be one MuJoCo can simulate)."""
SIM_MAX_VALUE = 1e10
"""Largest magnitude of any task number: MuJoCo's mjMAXVAL, beyond which the simulator flags a value as
bad. Within [SIM_MIN_VALUE, SIM_MAX_VALUE] every product the planner and the replay form stays finite."""
MAX_LANDING_SPEED_M_S = 0.05
"""The fastest guarded landing a Task accepts, m/s: beyond it the soft contact rebounds even under a
0.5 N push (measured in MuJoCo at the finger mass of 1 kg; docs/physics.md, "The margins")."""


class TaskError(ValueError):
    """A task field has a value the physics or the planner cannot accept.

    Attributes:
        field: the Task field at fault (e.g. "workspace_half_angle_rad"), or None.
        value: the value given.
        low, high: the allowed interval in the field's SI unit (None: unbounded on that side).
        low_open, high_open: whether that bound itself is excluded.
        why: a short reason for the bounds, or "".
    """

    def __init__(self, message: str, field: str | None = None, value: Any = None, *, low: float | None = None,
                 high: float | None = None, low_open: bool = False, high_open: bool = False, why: str = ""):
        super().__init__(message)
        self.field, self.value = field, value
        self.low, self.high, self.low_open, self.high_open, self.why = low, high, low_open, high_open, why


def _check(cond: bool, field: str, value: Any, allowed: str) -> None:
    if not cond:
        raise TaskError(f"task field {field}={value!r} is invalid: allowed {allowed}", field, value)


def _interval_text(name: str, low, high, low_open: bool, high_open: bool, unit: str) -> str:
    parts = []
    if low is not None:
        parts.append(f"{low:.4g} {'<' if low_open else '<='} ")
    parts.append(name)
    if high is not None:
        parts.append(f" {'<' if high_open else '<='} {high:.4g}")
    return "".join(parts) + (f" {unit}" if unit else "")


def _check_range(field: str, value: float, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False, unit: str = "", why: str = "") -> None:
    """Raise TaskError unless low (<|<=) value (<|<=) high; the message and the error carry the bounds."""
    ok = ((low is None or (value > low if low_open else value >= low))
          and (high is None or (value < high if high_open else value <= high)))
    if not ok:
        raise _range_error(field, value, low=low, high=high, low_open=low_open, high_open=high_open, unit=unit,
                           why=why)


def _range_error(field: str, value: float, *, low=None, high=None, low_open=False, high_open=False, unit="",
                 why="") -> TaskError:
    allowed = _interval_text(field, low, high, low_open, high_open, unit) + (f" ({why})" if why else "")
    return TaskError(f"task field {field}={value!r} is invalid: allowed {allowed}", field, value, low=low,
                     high=high, low_open=low_open, high_open=high_open, why=why)


def _is_real(v: Any) -> bool:
    """A real number that is not a bool (numpy scalars included; strings, containers and None are not)."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


_UNIT_SUFFIXES = (("_kgm2", "kg·m²"), ("_m_s", "m/s"), ("_kg", "kg"), ("_rad", "rad"), ("_m", "m"), ("_s", "s"),
                  ("_N", "N"))


def unit_of(name: str) -> str:
    """The SI unit a field name ends in ("duration_s" -> "s"), or "" for a unitless field."""
    return next((u for suffix, u in _UNIT_SUFFIXES if name.endswith(suffix)), "")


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
            (tangential arrival with matched velocity).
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
        # Types first, before any arithmetic: a string, bool, container or None is never a number, and
        # "12" is not the masses (1, 2). Numbers are stored as Python floats / ints.
        masses = self.finger_mass_kg
        if isinstance(masses, (str, bytes, Mapping)) or not isinstance(masses, typing.Iterable):
            raise TaskError(f"task field finger_mass_kg={masses!r} is invalid: allowed a list of two masses > 0 kg",
                            "finger_mass_kg", masses)
        masses = tuple(masses)
        _check(len(masses) == 2 and all(_is_real(m) for m in masses), "finger_mass_kg", list(masses),
               "a list of two masses > 0 kg")
        object.__setattr__(self, "finger_mass_kg", tuple(float(m) for m in masses))
        for name in _float_fields():
            v = getattr(self, name)
            _check(_is_real(v) and math.isfinite(v), name, v, "a finite number")
            object.__setattr__(self, name, float(v))
        n = self.n_switches
        _check(isinstance(n, numbers.Integral) and not isinstance(n, bool), "n_switches", n,
               f"an integer 0..{MAX_SWITCHES}")
        object.__setattr__(self, "n_switches", int(n))
        # Ranges. Every size, mass and time lies within what MuJoCo represents (SIM_MIN_VALUE..SIM_MAX_VALUE).
        lo, hi = SIM_MIN_VALUE, SIM_MAX_VALUE
        sim = "the range MuJoCo simulates"
        for m in self.finger_mass_kg:
            _check(math.isfinite(m) and lo <= m <= hi, "finger_mass_kg", list(self.finger_mass_kg),
                   f"two masses {lo:g} <= m <= {hi:g} kg ({sim})")
        _check_range("disk_radius_m", self.disk_radius_m, low=lo, high=hi, unit="m", why=sim)
        _check_range("disk_inertia_kgm2", self.disk_inertia_kgm2, low=lo, high=hi, unit="kg·m²", why=sim)
        R = self.disk_radius_m
        _check_range("tip_radius_m", self.tip_radius_m, low=0.0, high=R, high_open=True, unit="m",
                     why="smaller than disk_radius_m")
        _check_range("workspace_half_angle_rad", self.workspace_half_angle_rad, low=0.0, high=math.pi / 2,
                     low_open=True, high_open=True, unit="rad")
        _check_range("friction_coefficient", self.friction_coefficient, low=0.0, high=hi)
        _check_range("min_normal_force_N", self.min_normal_force_N, low=0.0, high=hi, unit="N")
        _check_range("duration_s", self.duration_s, low=lo, high=hi, unit="s", why=sim)
        _check_range("clearance_m", self.clearance_m, low=0.0, high=R, high_open=True, unit="m",
                     why="smaller than disk_radius_m")
        _check_range("landing_speed_m_s", self.landing_speed_m_s, low=0.0, high=MAX_LANDING_SPEED_M_S, unit="m/s",
                     why="0 plans no-impact landings; faster landings rebound")
        _check_range("n_switches", self.n_switches, low=0, high=MAX_SWITCHES)
        a = self.workspace_half_angle_rad
        if not (self.rotation_rad > 0 and self.reaches(MAX_SWITCHES)):
            raise _range_error("rotation_rad", self.rotation_rad, low=0.0, low_open=True,
                               high=self.max_rotation_rad(MAX_SWITCHES), unit="rad",
                               why=f"the most {MAX_SWITCHES} switches can turn the disk with alpha = "
                                   f"{math.degrees(a):.4g}°")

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
        """Inverse of `to_dict`, strict: every field of Task must be present, of its JSON kind.

        The required fields and their kinds come from the dataclass itself (a field added to Task is
        required at once, unless LEGACY_DEFAULTS gives the value older files meant). A float field takes a JSON number (not a bool, not a string); an int field a
        JSON number with an integral value; `finger_mass_kg` a list of two numbers. Unknown keys are
        ignored; `modes`, if present, must equal the modes `n_switches` gives.

        Raises:
            TaskError: a field is missing, of the wrong kind, or out of range (`field` names it).
        """
        if not isinstance(d, Mapping):
            raise TaskError(f"task must be a JSON object with the fields {field_names()}, got "
                            f"{json_kind(d)}")
        d = {**{k: v for k, v in LEGACY_DEFAULTS.items() if k not in d}, **d}
        missing = [n for n in field_names() if n not in d]
        if missing:
            raise TaskError(f"task lacks required fields {missing} (every field of graspgait.Task is required)",
                            missing[0], None)
        kwargs = {name: _from_json(name, kind, d[name]) for name, kind in field_kinds().items()}
        task = cls(**kwargs)
        if "modes" in d:
            modes = d["modes"]
            if not isinstance(modes, list) or modes != list(task.modes):
                raise TaskError(f"task field modes={modes!r} is invalid: allowed {list(task.modes)} "
                                f"(alternating from D1, n_switches + 1 long)", "modes", modes)
        return task


LEGACY_DEFAULTS = {"landing_speed_m_s": 0.0}
"""Fields added after plan files were first written, with the value an older file meant: a plan from
before guarded landings has no landing_speed_m_s and lands without impact (0)."""


def field_names() -> list[str]:
    """The fields of Task, in order (all required in a task object of plan.json)."""
    return [f.name for f in dataclasses.fields(Task)]


@functools.cache
def _float_fields() -> tuple[str, ...]:
    return tuple(n for n, k in field_kinds().items() if k is float)


def field_kinds() -> dict[str, Any]:
    """Each Task field's annotated type (float, int, tuple[float, float], ...), from the dataclass."""
    hints = typing.get_type_hints(Task)
    return {name: hints[name] for name in field_names()}


def _from_json(name: str, kind: Any, v: Any) -> Any:
    """A task field's JSON value as its Python type, or TaskError naming the field and the kind wanted."""
    if kind is float:
        if not _is_real(v):
            raise TaskError(f"task field {name} must be a number ({unit_of(name) or 'unitless'}), "
                            f"got {json_kind(v)}", name, v)
        return v
    if kind is int:
        if not (_is_real(v) and math.isfinite(v) and float(v).is_integer()):
            raise TaskError(f"task field {name} must be an integer, got {json_kind(v)}", name, v)
        return int(v)
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin is tuple and args and all(a is float for a in args):
        if not (isinstance(v, list) and len(v) == len(args) and all(_is_real(m) for m in v)):
            raise TaskError(f"task field {name} must be a list of {len(args)} numbers ({unit_of(name)}), "
                            f"got {json_kind(v)}", name, v)
        return tuple(v)
    if kind is bool:
        if not isinstance(v, bool):
            raise TaskError(f"task field {name} must be true or false, got {json_kind(v)}", name, v)
        return v
    if kind is str:
        if not isinstance(v, str):
            raise TaskError(f"task field {name} must be a string, got {json_kind(v)}", name, v)
        return v
    return v  # any other kind: the dataclass validates it
