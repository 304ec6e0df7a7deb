"""What a user chooses: the planner's options, the record of them a plan carries, and the one table of
options (command-line name, field, unit, converter, sweepable) that the command line and the sweeps
derive from.

Nothing here imports CasADi: reading a plan file reads its `PlannerRecord`, and the command line reads
the table before it plans anything.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Callable, Mapping

from graspgait.models.task import Task
from graspgait.planner.status import Transcription

CONSTRAINT_SETS = ("realistic", "paper")
SOLVERS = ("ipopt", "auglag")
TRANSCRIPTIONS = tuple(t.value for t in Transcription)
DEFAULT_ELEMENTS = 30  # per phase


@dataclasses.dataclass(frozen=True)
class PlannerOptions:
    """How to transcribe and solve, and the margins a soft-contact simulator needs (realistic set).

    Each margin is derived or measured in docs/physics.md ("The margins").

    Attributes:
        transcription: "hermite-simpson" (default) or "trapezoid" (the paper's finite elements).
        elements: main finite elements per phase.
        solver: "ipopt" or "auglag" (the paper's augmented Lagrangian with Newton steps).
        constraints: "realistic" (unilateral contact, friction, clearance, guarded landings) or "paper".
        solver_options: (key, value) pairs passed to the NLP solver, after the grasp gait's own.
        force_noise_fraction: σ of the actuator force noise the contact events must survive, as a fraction
            of the plan's largest input.
        noise_sigmas: a contact's normal force stays this many σ above zero near a lift-off (the floor).
        liftoff_normal_force_N: a fixed floor, N, instead of noise_sigmas·σ (None: from the noise).
        unload_fraction: the normal force is unloaded from f_min to the floor over this last fraction of
            a contact phase (a loaded contact would throw the finger off as it releases).
        contact_hold_factor: F_n ≥ this × m·r·θ̇² (MuJoCo's contact omits the curvature term).
        friction_margin: the fraction of μ a plan may use.
        approach_window_s, departure_window_s: the guarded approach before a landing and the departure
            after a lift-off, s.
        window_elements: short elements per window.
        landing_push_s_inv: a just-landed finger presses with ≥ this × m × v_n, 1/s (0 disables it).
        max_refinements: the most times the mesh is refined and the task solved again when the plan's
            integration defect exceeds its tolerance (0: never; docs/physics.md, "The integration defect").
    """

    transcription: str = Transcription.HERMITE_SIMPSON.value
    elements: int = DEFAULT_ELEMENTS
    solver: str = "ipopt"
    constraints: str = "realistic"
    solver_options: tuple = ()
    force_noise_fraction: float = 0.01
    noise_sigmas: float = 4.0
    liftoff_normal_force_N: float | None = None
    unload_fraction: float = 0.1
    contact_hold_factor: float = 8.0
    friction_margin: float = 0.6
    approach_window_s: float = 0.04
    departure_window_s: float = 0.02
    window_elements: int = 4
    landing_push_s_inv: float = 250.0
    max_refinements: int = 4


@dataclasses.dataclass(frozen=True)
class PlannerRecord(PlannerOptions):
    """What a plan's planner chose (plan.json's "planner" block): the options, and what they led to.

    Readers take the planner's choices from here — the margins, the landing push, the transcription and
    grid — never from the planner's current defaults.

    Attributes:
        solver_settings: the settings the solver ran with (the grasp gait's own, then `solver_options`).
        min_phase_fraction: each phase lasted at least this fraction of the duration.
        export_points_per_element: points exported per element (Hermite–Simpson: its sub-points).
        phase_elements: the final mesh's main (equal) elements of each phase: `elements` unless the
            mesh was refined (empty: `elements` in every phase, as files before refinement meant).
        grid: the final mesh, per phase its element boundaries in the phase fraction (0 .. 1).
        phase_window_elements: the final mesh's elements per guarded window of each phase
            (`window_elements` unless the mesh was refined; empty without guarded landings).
        refinements: how many times the mesh was refined (each a solve warm-started from the last).
        extra: keys of the block this version does not know (kept, and written back as they were).
    """

    solver_settings: dict = dataclasses.field(default_factory=dict)
    min_phase_fraction: float = 0.02
    export_points_per_element: int = 1
    phase_elements: tuple = ()
    phase_window_elements: tuple = ()
    grid: tuple = ()
    refinements: int = 0
    extra: dict = dataclasses.field(default_factory=dict, compare=False)

    @property
    def options(self) -> PlannerOptions:
        """The PlannerOptions these choices came from."""
        names = [f.name for f in dataclasses.fields(PlannerOptions)]
        return PlannerOptions(**{n: getattr(self, n) for n in names})

    @property
    def friction_limit_fraction(self) -> float | None:
        """The fraction of μ the contact forces were allowed (None: the paper's set has no friction limit)."""
        return None if self.constraints == "paper" else self.friction_margin

    def to_dict(self) -> dict[str, Any]:
        """plan.json's "planner" block (docs/formats.md)."""
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "extra":
                continue
            v = getattr(self, f.name)
            if f.name == "solver_options":
                v = {str(k): val for k, val in v}
            elif f.name in ("phase_elements", "phase_window_elements"):
                v = [int(n) for n in v]
            elif f.name == "grid":
                v = [[float(b) for b in g] for g in v]
            elif isinstance(v, dict):
                v = dict(v)
            d[f.name] = v
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlannerRecord":
        """The record of a "planner" block, strict; a key it lacks takes the default an older file meant.

        Raises:
            ValueError: "planner.<key> must be <kind>, got <value>" for the first key of the wrong kind.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"planner must be an object, got {type(d).__name__}")
        known = [f.name for f in dataclasses.fields(cls) if f.name != "extra"]
        kwargs: dict[str, Any] = {}
        for name in known:
            if name not in d:
                continue
            kwargs[name] = _field_value(name, _RECORD_KINDS.get(name), d[name])
        return cls(**kwargs, extra={k: v for k, v in d.items() if k not in known})

    @classmethod
    def from_options(cls, options: PlannerOptions, **derived: Any) -> "PlannerRecord":
        """The record of `options` and what the planner derived from them."""
        names = [f.name for f in dataclasses.fields(PlannerOptions)]
        return cls(**{n: getattr(options, n) for n in names}, **derived)


_RECORD_KINDS = {
    "transcription": "choice:" + ",".join(TRANSCRIPTIONS), "elements": "count", "solver": "choice:" + ",".join(SOLVERS),
    "constraints": "choice:" + ",".join(CONSTRAINT_SETS), "solver_options": "object", "force_noise_fraction": "number",
    "noise_sigmas": "number", "liftoff_normal_force_N": "number|null", "unload_fraction": "number",
    "contact_hold_factor": "number", "friction_margin": "number", "approach_window_s": "number",
    "departure_window_s": "number", "window_elements": "count", "landing_push_s_inv": "number",
    "max_refinements": "count0", "solver_settings": "object", "min_phase_fraction": "number",
    "export_points_per_element": "count", "phase_elements": "counts",
    "phase_window_elements": "counts", "grid": "grids", "refinements": "count0",
}


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _field_value(name: str, kind: str | None, v: Any) -> Any:
    """A record field's JSON value checked against its kind (ValueError names the key)."""
    if kind is None:
        return v
    if kind.startswith("choice:"):
        allowed = kind.split(":", 1)[1].split(",")
        if v not in allowed:
            raise ValueError(f"planner.{name} must be one of {', '.join(allowed)}, got {v!r}")
        return v
    if kind in ("count", "count0"):
        least = 1 if kind == "count" else 0
        if not (_is_number(v) and float(v).is_integer() and v >= least):
            raise ValueError(f"planner.{name} must be an integer >= {least}, got {v!r}")
        return int(v)
    if kind == "counts":
        if not (isinstance(v, list) and all(_is_number(n) and float(n).is_integer() and n >= 1 for n in v)):
            raise ValueError(f"planner.{name} must be a list of integers >= 1, got {v!r}")
        return tuple(int(n) for n in v)
    if kind == "grids":
        ok = isinstance(v, list) and all(isinstance(g, list) and len(g) >= 2 and all(_is_number(b) for b in g)
                                         for g in v)
        if not ok:
            raise ValueError(f"planner.{name} must be a list of lists of at least 2 numbers, got {v!r}")
        return tuple(tuple(float(b) for b in g) for g in v)
    if kind == "number|null":
        if v is None:
            return None
        kind = "number"
    if kind == "number":
        if not _is_number(v):
            raise ValueError(f"planner.{name} must be a finite number, got {v!r}")
        return float(v)
    if kind == "object":
        if not isinstance(v, Mapping):
            raise ValueError(f"planner.{name} must be an object, got {v!r}")
        return tuple(v.items()) if name == "solver_options" else dict(v)
    return v


# --- the table of options ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Option:
    """One user-facing option: its command-line / grid name, the field it sets, its unit and converters.

    Attributes:
        name: the name on the command line (`--name`) and in a sweep grid (`name=...`).
        target: "task" (a `Task` field) or "planner" (a `PlannerOptions` field).
        field: the field it sets.
        unit: the option's own unit as a user types it ("deg" for angles; "" for none).
        kind: "float", "int", "switches" (an integer or "auto") or "choice".
        to_field: option value → field value (degrees → radians, ...).
        from_field: field value → option value (for defaults and messages).
        choices: the allowed values of a "choice".
        sweepable: whether a sweep grid may vary it.
        help: the command line's help text (the default is appended).
    """

    name: str
    target: str
    field: str
    unit: str
    kind: str
    help: str
    to_field: Callable[[Any], Any] = float
    from_field: Callable[[Any], Any] = float
    choices: tuple[str, ...] = ()
    sweepable: bool = True

    @property
    def flag(self) -> str:
        return f"--{self.name}"

    @property
    def dest(self) -> str:
        """The attribute argparse stores it under."""
        return self.name.replace("-", "_")

    @property
    def unit_text(self) -> str:
        """The unit as messages write it after a value (" degrees", " s", "")."""
        return {"deg": " degrees", "": ""}.get(self.unit, f" {self.unit}")

    def default(self) -> Any:
        """The default in the option's unit: the field's own default."""
        if self.kind == "switches":
            return Task().n_switches
        obj = Task() if self.target == "task" else PlannerOptions()
        return self.from_field(getattr(obj, self.field))


def _identity(v):
    return v


OPTIONS: tuple[Option, ...] = (
    Option("alpha", "task", "workspace_half_angle_rad", "deg", "float",
           "workspace half-angle α of each finger's cone, degrees, 0 < α < 90", math.radians, math.degrees),
    Option("switches", "task", "n_switches", "", "switches",
           "number of contact switches (modes D1, D2, D1, ...), or 'auto' for the fewest that make the task "
           "feasible", _identity, _identity),
    Option("rotation", "task", "rotation_rad", "deg", "float", "counter-clockwise rotation of the disk, degrees",
           math.radians, math.degrees),
    Option("duration", "task", "duration_s", "s", "float",
           "duration, seconds; `run` and `simulate` need a whole number of simulator steps"),
    Option("inertia", "task", "disk_inertia_kgm2", "kg·m²", "float", "disk moment of inertia, kg·m²"),
    Option("friction", "task", "friction_coefficient", "", "float", "friction coefficient"),
    Option("min-normal-force", "task", "min_normal_force_N", "N", "float",
           "least normal force of the finger on the disk, N"),
    Option("landing-speed", "task", "landing_speed_m_s", "m/s", "float",
           "radial speed of a guarded landing, m/s (0 plans the paper's no-impact landings)"),
    Option("solver", "planner", "solver", "", "choice",
           "NLP solver: IPOPT or the paper's augmented Lagrangian with Newton steps", _identity, _identity,
           SOLVERS, sweepable=False),
    Option("transcription", "planner", "transcription", "", "choice",
           "hermite-simpson or trapezoid (the paper's piecewise-linear finite elements)", _identity, _identity,
           TRANSCRIPTIONS),
    Option("elements", "planner", "elements", "", "int",
           "finite elements per phase, >= 2 (the memory budget sets the most)", int, int),
    Option("constraints", "planner", "constraints", "", "choice",
           "realistic (unilateral contact, friction cone, clearance) or paper (the paper's bilateral contact "
           "without friction limit, point fingers r = R)", _identity, _identity, CONSTRAINT_SETS,
           sweepable=False),
)
"""Every option of a planning task, in the command line's order."""

OPTION = {o.name: o for o in OPTIONS}
OPTION_OF_FIELD = {o.field: o for o in OPTIONS}
"""The option that sets each Task / PlannerOptions field."""
SWEEPABLE = tuple(o.name for o in OPTIONS if o.sweepable)


def task_and_options(values: Mapping[str, Any], base: Task | None = None) -> tuple[Task, PlannerOptions, Any]:
    """(Task, PlannerOptions, switches) from option values by name, in the options' own units.

    Options not given keep their field's default; `switches` is the count or "auto" as given (None when
    not given). With "auto" the task keeps its default count (the planner chooses).

    Raises:
        TaskError: a task field out of range (its `field` names it; `OPTION_OF_FIELD` gives the option).
        KeyError: an unknown option name.
    """
    task_kw: dict[str, Any] = {}
    plan_kw: dict[str, Any] = {}
    switches = None
    for name, v in values.items():
        o = OPTION[name]
        if v is None:
            continue
        if o.kind == "switches":
            switches = v
            if v != "auto":
                task_kw[o.field] = int(v)
            continue
        (task_kw if o.target == "task" else plan_kw)[o.field] = o.to_field(v)
    return (base or Task()).replace(**task_kw), PlannerOptions(**plan_kw), switches
