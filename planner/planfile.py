"""A grasp-gait plan as a frozen dataclass of numpy arrays, and its versioned file format, plan.json.

The format is documented in docs/formats.md (`graspgait.plan/1`).
"""

from __future__ import annotations

import codecs
import dataclasses
import errno
import json
import math
import os
import stat
from typing import Any

import numpy as np

from graspgait.models.files import atomic_write_text, json_kind, json_text
from graspgait.models.limits import BUDGET_ENV, MAX_JSON_DEPTH, PLAN_FILE_BYTES_PER_BYTE, max_plan_file_bytes
from graspgait.models.state import CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, STATE_NAMES
from graspgait.models.task import SIM_MAX_VALUE, Task, TaskError
from graspgait.planner.interp import sample_knots
from graspgait.planner.options import PlannerRecord
from graspgait.planner.plancheck import check_plan
from graspgait.planner.status import STATUSES, Status

PLAN_FORMAT = "graspgait.plan/1"


class PlanFileError(ValueError):
    """A plan.json that is not a valid graspgait plan (one line says what is wrong)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """A grasp-gait plan: knot times, states, inputs and contact forces, with how it was obtained.

    Attributes:
        status: how the solve ended; `message` says why when it is not SOLVED.
        message: one line from the solver.
        task: the physical task planned for.
        switch_times: (N,) s, times of the N mode switches.
        t: (K,) s, knot times, non-decreasing from 0 to duration; each switch time appears twice.
        phase: (K,) int, phase index of each knot.
        x: (K, 10) states in STATE_NAMES order (rad, rad/s, m, m/s).
        u: (K, 4) N, finger driving forces in the world frame (INPUT_NAMES).
        contact_force: (K, 4) N, force each finger exerts on the disk, world frame (CONTACT_FORCE_NAMES).
        cost: J = ½∫|u|² dt, N²·s.
        solver: solver statistics (name, status, iterations, solve_time_s, transcription, ...).
        u_interpolation: "linear" or "zoh", how u(t) is defined between knots of a phase.
        max_violation: largest constraint violation of the NLP at the returned point (SI units).
        sensitivity: {task field: dJ/d(field)} at the plan (from the NLP's multipliers; empty when the
            solve did not converge).
        planner: what the planner chose (`PlannerRecord`: transcription, grid, solver, margins, landing
            push, ...); readers take the plan's choices from here.
        defect: the plan's integration defect: how far its states are from its own inputs integrated
            through the task's dynamics, per phase and at each landing, against the tolerance execution
            needs (docs/formats.md, "The integration defect"; empty when not measured).
    """

    status: Status
    message: str
    task: Task
    switch_times: np.ndarray
    t: np.ndarray
    phase: np.ndarray
    x: np.ndarray
    u: np.ndarray
    contact_force: np.ndarray
    cost: float
    solver: dict
    u_interpolation: str = "linear"
    max_violation: float = float("nan")
    sensitivity: dict = dataclasses.field(default_factory=dict)
    planner: PlannerRecord = dataclasses.field(default_factory=PlannerRecord)
    defect: dict = dataclasses.field(default_factory=dict)

    state_names = STATE_NAMES
    input_names = INPUT_NAMES
    contact_force_names = CONTACT_FORCE_NAMES

    @property
    def ok(self) -> bool:
        return self.status is Status.SOLVED

    @property
    def modes(self) -> tuple[str, ...]:
        return self.task.modes

    @property
    def column_names(self) -> tuple[str, ...]:
        """Every name `column` takes: "t", "phase", the states, the inputs, the contact forces."""
        return ("t", "phase", *STATE_NAMES, *INPUT_NAMES, *CONTACT_FORCE_NAMES)

    def column(self, name: str) -> np.ndarray:
        """(K,) knot values of a column by name: "t" (s), "phase", a state, an input or a contact force
        (`plan.column("u1x")`, N)."""
        if name == "t":
            return self.t
        if name == "phase":
            return self.phase
        for names, arr in ((STATE_NAMES, self.x), (INPUT_NAMES, self.u), (CONTACT_FORCE_NAMES, self.contact_force)):
            if name in names:
                return arr[:, names.index(name)]
        raise KeyError(f"unknown column {name!r}; known: {', '.join(self.column_names)}")

    def to_pandas(self):
        """The knots as a pandas DataFrame, one column per name of `column_names` (needs pandas)."""
        pd = import_pandas("Plan.to_pandas")
        return pd.DataFrame({n: self.column(n) for n in self.column_names})

    def __repr__(self) -> str:
        sw = ", ".join(f"{v:.3f}" for v in self.switch_times) or "none"
        return (f"Plan({self.status.value}, modes {'-'.join(self.modes)}, switch times [{sw}] s, "
                f"cost {self.cost:.6g} N²s, {len(self.t)} knots)")

    def _repr_html_(self) -> str:
        sw = ", ".join(f"{v:.3f} s" for v in self.switch_times) or "none"
        rows = (("status", self.status.value + (f" ({self.message})" if not self.ok and self.message else "")),
                ("modes", "–".join(self.modes)), ("switch times", sw), ("cost", f"{self.cost:.6g} N²s"),
                ("max violation", f"{self.max_violation:.1e}"), ("knots", str(len(self.t))),
                ("solver", f"{self.solver.get('name', '?')}, {self.solver.get('iterations', '?')} iterations"))
        return html_table("Plan", rows)

    def sample(self, name: str, t: np.ndarray | float) -> np.ndarray:
        """Value of a named column at time(s) t, s: states and contact forces piecewise linear,
        inputs per `u_interpolation`; at a switch the new phase's row applies."""
        zoh = name in INPUT_NAMES and self.u_interpolation == "zoh"
        return sample_knots(self.t, self.column(name), t, zoh=zoh)

    def controls(self, timestep_s: float, settings: Any = None) -> Any:
        """The recipe that executes this plan open loop in a fixed-step simulator of step `timestep_s`:
        each step's inputs by actuator name (the plan's u averaged over the step; the lift-off steps), the
        initial state by joint name (with the initial penetration that carries the planned contact force)
        — exactly what graspgait's own replay applies (`planner.controls`; docs/formats.md, "Executing a
        plan in your own simulator").

        Args:
            timestep_s: the simulator's step, s; the duration must be a whole number of steps.
            settings: the `SimSettings` whose contact softness the initial penetration is found under
                (default `SimSettings()`; its timestep is replaced by `timestep_s`).

        Returns:
            a frozen `planner.controls.Controls`.

        Raises:
            LimitError: the duration is not a whole number of steps, or beyond the memory budget.
            ValueError: the task cannot be a MuJoCo model (tip radius 0).
        """
        from graspgait.planner.controls import plan_controls

        return plan_controls(self, timestep_s, settings)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Plan):
            return NotImplemented
        return to_json_dict(self) == to_json_dict(other)


def import_pandas(what: str):
    """pandas, or an ImportError that says in one line what needs it and how to get it."""
    try:
        import pandas
    except ImportError:
        raise ImportError(f"{what} needs pandas, which is not installed: pip install pandas") from None
    return pandas


def html_table(title: str, rows: tuple[tuple[str, str], ...]) -> str:
    """A notebook's view of a result: a small two-column table under its title (values escaped)."""
    import html

    body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>"
                   f"{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table><caption style='text-align:left'><b>{html.escape(title)}</b></caption>{body}</table>"


def to_json_dict(plan: Plan) -> dict[str, Any]:
    """The plan as the plain-JSON object of plan.json (docs/formats.md)."""
    def rows(a: np.ndarray) -> list:
        return np.asarray(a, float).tolist()

    return {
        "format": PLAN_FORMAT,
        "status": plan.status.value,
        "message": plan.message,
        "task": plan.task.to_dict(),
        "modes": list(plan.modes),
        "switch_times": np.asarray(plan.switch_times, float).tolist(),
        "t": np.asarray(plan.t, float).tolist(),
        "phase": np.asarray(plan.phase).astype(int).tolist(),
        "state_names": list(STATE_NAMES),
        "x": rows(plan.x),
        "input_names": list(INPUT_NAMES),
        "u": rows(plan.u),
        "u_interpolation": plan.u_interpolation,
        "contact_force_names": list(CONTACT_FORCE_NAMES),
        "contact_force": rows(plan.contact_force),
        "cost": float(plan.cost),
        # null when unknown (a Plan built without it): JSON has no NaN
        "max_constraint_violation": float(plan.max_violation) if math.isfinite(plan.max_violation) else None,
        "solver": plan.solver,
        "sensitivity": {k: float(v) for k, v in plan.sensitivity.items()},
        "planner": plan.planner.to_dict(),
        **({"defect": plan.defect} if plan.defect else {}),
    }


def save_plan(plan: Plan, path: str | os.PathLike) -> None:
    """Write `plan` to `path` as plan.json, atomically."""
    atomic_write_text(path, json_text(to_json_dict(plan)))


# --- reading plan.json: bytes -> text -> JSON -> schema -> consistency ---------------------------------------
# Every check runs before any arithmetic on the plan's numbers, and every refusal is one PlanFileError line
# that names the key and says what would be valid.

TIME_TOL_S = 1e-9
"""Knot times that must coincide (t[0] = 0, t[-1] = duration_s, a switch time and its duplicated knots)
may differ by this much: far below the simulator step (1e-4 s), far above double round-off of times up to
1e5 s (1.5e-11 s)."""
STATE_TOL = 1e-6
"""Tolerance of the state conventions (SI units): the accuracy every constraint of a converged plan
meets at every knot (docs/formats.md)."""

_EXPECT = {
    "format": f"{PLAN_FORMAT!r}",
    "status": "one of " + ", ".join(repr(s) for s in STATUSES),
    "message": "a string",
    "task": "an object with every field of graspgait.Task",
    "modes": "a list of mode names ('D1', 'D2', ...)",
    "switch_times": "a list of switch times (s)",
    "t": "a list of at least 2 knot times (s)",
    "phase": "a list of integers, the phase index of each knot",
    "state_names": "a list of column names (strings)",
    "input_names": "a list of column names (strings)",
    "contact_force_names": "a list of column names (strings)",
    "x": "a table of numbers, one row per knot, one column per name in 'state_names'",
    "u": "a table of numbers (N), one row per knot, one column per name in 'input_names'",
    "contact_force": "a table of numbers (N), one row per knot, one column per name in 'contact_force_names'",
    "u_interpolation": "'linear' or 'zoh'",
    "cost": "a finite number (N²·s)",
    "max_constraint_violation": "a finite number >= 0, or null",
    "solver": "an object (solver statistics)",
    "sensitivity": "an object of {task field: finite number}",
    "planner": "an object (the planner options)",
    "defect": "an object (the integration defect)",
}
_EXPECT_BY_TYPE = {"float_type": "a number", "finite_number": "a finite number", "int_type": "an integer",
                   "string_type": "a string", "list_type": "a list", "dict_type": "an object",
                   "greater_than_equal": "a number >= 0"}


def _path(loc: tuple) -> str:
    """('x', 5, 2) -> "x[5][2]"; ('task', 'duration_s') -> "task.duration_s"."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validate_schema(d: dict) -> Any:
    """plan.json's types and shapes (pydantic, imported here: writing a plan does not need it).

    Raises:
        PlanFileError: the first key whose type or shape is wrong, and what it must be.
    """
    from pydantic import ValidationError

    from graspgait.planner.planschema import PlanSchema

    try:
        return PlanSchema.model_validate(d)
    except ValidationError as e:
        raise _schema_error(e) from None


def _schema_error(e: Any) -> PlanFileError:
    errors = e.errors(include_url=False)
    missing = [str(err["loc"][0]) for err in errors if err["type"] == "missing" and len(err["loc"]) == 1]
    if missing:
        return PlanFileError(f"plan.json lacks required keys {missing}")
    err = errors[0]
    loc = tuple(err["loc"])
    if len(loc) == 1 or err["type"] in ("literal_error", "too_short"):
        want = _EXPECT.get(str(loc[0]), "a valid value")
    else:
        want = _EXPECT_BY_TYPE.get(err["type"], err["msg"])
    return PlanFileError(f"plan key {_path(loc)!r} must be {want}, got {json_kind(err.get('input'))}")


def _check_tree(d: Any) -> None:
    """Nesting depth and finiteness of every number anywhere in the document, before anything else.

    Iterative (a deep document cannot exhaust the stack). A NaN or Infinity (not JSON, but Python's json
    module reads them, and 1e400 overflows to Infinity) is refused wherever it is, naming its key.
    """
    stack = [(d, (), 0)]
    while stack:
        v, loc, depth = stack.pop()
        if isinstance(v, float):
            if not math.isfinite(v):
                raise PlanFileError(f"plan key {_path(loc)!r} is {json_kind(v)}: JSON has no NaN or Infinity, and a "
                                    f"plan's numbers must be finite")
            continue
        if isinstance(v, (dict, list)):
            if depth >= MAX_JSON_DEPTH:
                raise PlanFileError(f"plan.json is nested deeper than {MAX_JSON_DEPTH} levels (at "
                                    f"{_path(loc)!r}); a plan is 3 levels deep")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            if isinstance(v, list) and v and all(type(x) is float for x in v):
                bad = next((i for i, x in enumerate(v) if not math.isfinite(x)), None)  # a row of numbers: fast path
                if bad is not None:
                    stack.append((v[bad], loc + (bad,), depth + 1))
                continue
            for k, x in items:
                stack.append((x, loc + (k,), depth + 1))


def _column_table(m: Any, names_key: str, data_key: str, required: tuple[str, ...], n: int) -> np.ndarray:
    """(n, len(required)) float table of the required columns, read by name."""
    names = getattr(m, names_key)
    dup = next((c for i, c in enumerate(names) if c in names[:i]), None)
    if dup is not None:
        raise PlanFileError(f"plan key {names_key!r} names the column {dup!r} twice; column names must be unique")
    missing = [c for c in required if c not in names]
    if missing:
        raise PlanFileError(f"plan key {names_key!r} lacks required columns {missing} (it must name at least "
                            f"{list(required)})")
    rows = getattr(m, data_key)
    if len(rows) != n:
        raise PlanFileError(f"plan key {data_key!r} has {len(rows)} rows, expected {n} (one row per knot of 't')")
    bad = next((i for i, r in enumerate(rows) if len(r) != len(names)), None)
    if bad is not None:
        raise PlanFileError(f"plan key {data_key!r} row {bad} has {len(rows[bad])} values, expected "
                            f"{len(names)} (one per name in {names_key!r})")
    arr = np.array(rows, dtype=float).reshape(n, len(names))
    big = np.abs(arr) > SIM_MAX_VALUE
    if big.any():
        k, c = np.argwhere(big)[0]
        raise PlanFileError(f"plan key {data_key!r} row {k} column {names[c]!r} = {arr[k, c]:.6g} is beyond "
                            f"±{SIM_MAX_VALUE:g} (SI units; MuJoCo flags larger values as bad)")
    return arr[:, [names.index(c) for c in required]]


def from_json_dict(d: Any) -> Plan:
    """Validate and convert a plan.json object (docs/formats.md lists the rules).

    Raises:
        PlanFileError: one line naming the key at fault and what would be valid.
    """
    if not isinstance(d, dict):
        raise PlanFileError(f"plan.json must hold a JSON object, got {json_kind(d)}")
    _check_tree(d)
    if "format" not in d:
        raise PlanFileError(f"plan.json lacks the key 'format' (this graspgait reads {PLAN_FORMAT!r})")
    fmt = d["format"]
    if fmt != PLAN_FORMAT:
        raise PlanFileError(f"unknown plan format {fmt!r}; this graspgait reads {PLAN_FORMAT!r}")
    m = validate_schema(d)
    try:
        task = Task.from_dict(m.task)
    except TaskError as e:
        raise PlanFileError(f"plan.json {e}") from None
    n_sw, T = task.n_switches, task.duration_s
    if m.modes != list(task.modes):
        raise PlanFileError(f"plan key 'modes' is {m.modes!r}, but the task's n_switches = {n_sw} gives "
                            f"{list(task.modes)}")
    solver_status = m.solver.get("status", m.status)
    if solver_status != m.status:
        raise PlanFileError(f"plan key 'solver.status' is {json_kind(solver_status)} but 'status' is {m.status!r}; "
                            f"they must agree")

    # knot times
    t = np.array(m.t, dtype=float)
    n = t.size
    tl = m.t  # Python floats, for messages
    if abs(t[0]) > TIME_TOL_S or abs(t[-1] - T) > TIME_TOL_S * max(1.0, T):
        raise PlanFileError(f"plan key 't' runs {tl[0]!r} .. {tl[-1]!r} s; knot times run from 0 to the task's "
                            f"duration_s = {T!r} s")
    dec = np.flatnonzero(np.diff(t) < 0)
    if dec.size:
        i = int(dec[0]) + 1
        raise PlanFileError(f"plan key 't' decreases at knot {i} ({tl[i - 1]!r} s, then {tl[i]!r} s); knot times "
                            f"must be non-decreasing")
    # phases
    phase = np.array(m.phase, dtype=np.int64)
    if phase.size != n:
        raise PlanFileError(f"plan key 'phase' has {phase.size} entries, expected {n} (one per knot of 't')")
    steps = np.diff(phase)
    if phase[0] != 0 or phase[-1] != n_sw or np.any((steps != 0) & (steps != 1)):
        raise PlanFileError(f"plan key 'phase' must rise from 0 to n_switches = {n_sw} in steps of 1 (one entry "
                            f"per knot); it runs {int(phase[0])} .. {int(phase[-1])}"
                            + (f" and jumps by {int(steps[np.flatnonzero((steps != 0) & (steps != 1))[0]])}"
                               if np.any((steps != 0) & (steps != 1)) else ""))
    counts = np.bincount(phase, minlength=n_sw + 1)
    if np.any(counts < 2):
        j = int(np.flatnonzero(counts < 2)[0])
        raise PlanFileError(f"plan phase {j} has {int(counts[j])} knot; every phase has at least its first and "
                            f"last knot")
    # switch times: each is a knot, duplicated (the last of the old phase and the first of the new)
    sw = np.array(m.switch_times, dtype=float)
    if sw.size != n_sw:
        raise PlanFileError(f"plan key 'switch_times' has {sw.size} entries; the task's n_switches = {n_sw}")
    if np.any(np.diff(sw) <= 0) or (sw.size and (sw[0] <= 0 or sw[-1] >= T)):
        raise PlanFileError(f"plan key 'switch_times' must be {n_sw} increasing times inside (0, {T!r}) s, got "
                            f"{sw.tolist()}")
    starts = np.flatnonzero(steps) + 1  # first knot of phases 1..n_sw
    for j, (i, ts) in enumerate(zip(starts, sw), start=1):
        if t[i - 1] != t[i]:
            raise PlanFileError(f"plan switch {j}: the last knot of phase {j - 1} (t = {tl[i - 1]!r} s) and the first "
                                f"of phase {j} (t = {tl[i]!r} s) must carry exactly the same time")
        if abs(t[i] - ts) > TIME_TOL_S * max(1.0, T):
            raise PlanFileError(f"plan key 'switch_times' entry {j - 1} is {float(ts)!r} s, but the knots switch from "
                                f"phase {j - 1} to {j} at {tl[i]!r} s; switch_times must equal the duplicated knots")
    # tables, read by name
    x = _column_table(m, "state_names", "x", STATE_NAMES, n)
    u = _column_table(m, "input_names", "u", INPUT_NAMES, n)
    f = _column_table(m, "contact_force_names", "contact_force", CONTACT_FORCE_NAMES, n)
    # state conventions readers rely on: the grasp of paper §4 at t = 0, no finger inside the disk
    for i in FINGERS:
        want = CONE_AXIS_RAD[i]
        got = x[0, FINGER[i].theta]
        if abs(got - want) > STATE_TOL:
            raise PlanFileError(f"plan key 'x' at t = 0 has theta{i} = {got:.6g} rad; a plan starts with finger {i} "
                                f"on its cone axis, theta{i} = {want:.6g} rad")
        r = x[:, FINGER[i].r]
        inside = np.flatnonzero(r < task.contact_radius_m - STATE_TOL)
        if inside.size:
            k = int(inside[0])
            raise PlanFileError(f"plan key 'x' knot {k}: r{i} = {r[k]:.6g} m puts finger {i}'s tip inside the disk; "
                                f"r{i} >= disk_radius_m + tip_radius_m = {task.contact_radius_m:.6g} m")
    try:
        planner = PlannerRecord.from_dict(m.planner)
    except ValueError as e:
        raise PlanFileError(f"plan key {e}") from None
    mv = m.max_constraint_violation
    if m.status == Status.SOLVED.value:  # a failed solve keeps its last iterate, which need not be consistent
        _check_switch_knots(task, starts, x)
        if m.u_interpolation != "linear":
            raise PlanFileError(f"plan key 'u_interpolation' is {m.u_interpolation!r} in a solved plan; graspgait's "
                                f"transcriptions define u between knots as 'linear' (trapezoid) or by the exported "
                                f"sub-points of each element (Hermite–Simpson)")
        disagreement = check_plan(task, planner.transcription, planner.export_points_per_element, t, phase, x, u, f,
                                  float(m.cost), None if mv is None else float(mv))
        if disagreement:
            raise PlanFileError(f"plan.json contradicts itself: {disagreement}")
    return Plan(status=Status(m.status), message=m.message, task=task, switch_times=sw, t=t, phase=phase.astype(int),
                x=x, u=u, contact_force=f, cost=float(m.cost), solver=dict(m.solver),
                u_interpolation=m.u_interpolation, max_violation=float("nan") if mv is None else float(mv),
                sensitivity=dict(m.sensitivity), planner=planner, defect=dict(m.defect))


def _check_switch_knots(task: Task, starts: np.ndarray, x: np.ndarray) -> None:
    """Each switch is a duplicated knot whose two rows of x agree to STATE_TOL, except that with guarded
    landings (landing_speed_m_s > 0) the landing finger's radial speed jumps from −v_n to 0 (the plastic
    radial impact of the planner's reset map)."""
    vn = task.landing_speed_m_s
    for j, i in enumerate(starts, start=1):
        before, want = x[i - 1], x[i - 1].copy()
        if vn > 0:
            col = FINGER[task.contact_finger(j)].r_dot
            if abs(before[col] + vn) > STATE_TOL:
                raise PlanFileError(f"plan switch {j}: the landing finger's radial speed before the switch is "
                                    f"{before[col]:.6g} m/s; a guarded landing arrives at -landing_speed_m_s = "
                                    f"{-vn:.6g} m/s")
            want[col] = 0.0
        bad = np.flatnonzero(np.abs(x[i] - want) > STATE_TOL)
        if bad.size:
            k = int(bad[0])
            raise PlanFileError(f"plan switch {j}: state {STATE_NAMES[k]} jumps from {before[k]:.6g} to {x[i, k]:.6g} "
                                f"across the duplicated knot; the two knots of a switch carry the same state (only a "
                                f"guarded landing's radial speed jumps, to 0)")


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def file_kind(mode: int) -> str:
    """What a stat mode is, for messages: "a regular file", "a directory", "a FIFO (named pipe)", ..."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _read_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of a regular file, at most the size limit; every other case one PlanFileError line."""
    shown = str(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then tells what was opened
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        if e.errno == errno.ENOENT:
            try:
                target = os.readlink(path)
            except OSError:
                raise PlanFileError(f"plan file {shown!r} does not exist (make one with graspgait plan)") from None
            raise PlanFileError(f"plan file {shown!r} is a broken symlink (to {target!r}, which does not exist)") from None
        if e.errno == errno.ELOOP:
            raise PlanFileError(f"plan file {shown!r} is a symlink loop; point it at a plan.json") from None
        if e.errno in (errno.EACCES, errno.EPERM):
            raise PlanFileError(f"plan file {shown!r} cannot be read: permission denied") from None
        raise PlanFileError(f"plan file {shown!r} cannot be read: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise PlanFileError(f"plan file {shown!r} is {file_kind(st.st_mode)}, not a plan.json (a regular file)")
        limit = max_plan_file_bytes()
        if st.st_size > limit:
            raise PlanFileError(f"plan file {shown!r} is {st.st_size / 1e6:.4g} MB; plan files are limited to "
                                f"{limit / 1e6:.4g} MB (reading one takes about {PLAN_FILE_BYTES_PER_BYTE:g}× its "
                                f"size in memory; {BUDGET_ENV} sets the budget)")
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= limit:  # in pieces: read(limit) would allocate the whole limit up front
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        data = b"".join(chunks)
    except IsADirectoryError:
        raise PlanFileError(f"plan file {shown!r} is a directory, not a plan.json") from None
    except OSError as e:
        raise PlanFileError(f"plan file {shown!r} cannot be read: {e.strerror or e}") from None
    finally:
        os.close(fd)
    if len(data) > limit:  # it grew while being read
        raise PlanFileError(f"plan file {shown!r} is larger than the {limit / 1e6:.4g} MB limit of plan files")
    return data


def _decode(data: bytes, shown: str) -> str:
    """UTF-8 text of a plan file (a UTF-8 byte-order mark is allowed); anything else one clear line."""
    if not data.strip():
        raise PlanFileError(f"plan file {shown!r} is empty")
    for bom, name in ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"), (codecs.BOM_UTF16_LE, "UTF-16"),
                      (codecs.BOM_UTF16_BE, "UTF-16")):
        if data.startswith(bom):
            raise PlanFileError(f"plan file {shown!r} is {name} text; plan files are UTF-8 JSON (save it as UTF-8)")
    if len(data) >= 2 and (data[0] == 0 or data[1] == 0):  # JSON starts with an ASCII character (RFC 8259)
        raise PlanFileError(f"plan file {shown!r} looks like UTF-16 or UTF-32 text (NUL bytes); plan files are "
                            f"UTF-8 JSON (save it as UTF-8)")
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise PlanFileError(f"plan file {shown!r} is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); "
                            f"plan files are UTF-8 JSON") from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise PlanFileError(f"plan.json has the key {dup!r} twice in one object; keys must be unique")
    return d


def _parse(text: str, shown: str) -> Any:
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as e:
        raise PlanFileError(f"plan file {shown!r} is not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except RecursionError:
        raise PlanFileError(f"plan file {shown!r} is nested deeper than {MAX_JSON_DEPTH} levels; a plan is 3 levels "
                            f"deep") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise PlanFileError(f"plan file {shown!r} is not a plan: {str(e).splitlines()[0]}") from None


def load_plan(path: str | os.PathLike) -> Plan:
    """Read and validate plan.json (docs/formats.md, "What a reader refuses").

    Raises:
        PlanFileError: one line for any defect: what the file is (missing, a directory, a FIFO, a
            symlink loop, too large, not UTF-8, not JSON) or which key is wrong and what would be valid.
    """
    shown = str(path)
    return from_json_dict(_parse(_decode(_read_bytes(path), shown), shown))
