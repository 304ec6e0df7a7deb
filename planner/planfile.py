"""A grasp-gait plan as a frozen dataclass of numpy arrays, and its versioned file format, plan.json.

The format is documented in docs/formats.md (`graspgait.plan/1`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from graspgait.models.files import atomic_write_text
from graspgait.models.state import CONTACT_FORCE_NAMES, INPUT_NAMES, STATE_NAMES
from graspgait.models.task import Task, TaskError
from graspgait.planner.interp import sample_knots
from graspgait.planner.ocp import Status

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

    state_names = STATE_NAMES
    input_names = INPUT_NAMES
    contact_force_names = CONTACT_FORCE_NAMES

    @property
    def ok(self) -> bool:
        return self.status is Status.SOLVED

    @property
    def modes(self) -> tuple[str, ...]:
        return self.task.modes

    def column(self, name: str) -> np.ndarray:
        """(K,) knot values of a state, input or contact-force column, by name."""
        for names, arr in ((STATE_NAMES, self.x), (INPUT_NAMES, self.u), (CONTACT_FORCE_NAMES, self.contact_force)):
            if name in names:
                return arr[:, names.index(name)]
        raise KeyError(f"unknown column {name!r}; known: {STATE_NAMES + INPUT_NAMES + CONTACT_FORCE_NAMES}")

    def sample(self, name: str, t: np.ndarray | float) -> np.ndarray:
        """Value of a named column at time(s) t, s: states and contact forces piecewise linear,
        inputs per `u_interpolation`; at a switch the new phase's row applies."""
        zoh = name in INPUT_NAMES and self.u_interpolation == "zoh"
        return sample_knots(self.t, self.column(name), t, zoh=zoh)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Plan):
            return NotImplemented
        return to_json_dict(self) == to_json_dict(other)


def to_json_dict(plan: Plan) -> dict[str, Any]:
    """The plan as the plain-JSON object of plan.json (docs/formats.md)."""
    def rows(a: np.ndarray) -> list:
        return [[float(v) for v in row] for row in a]

    return {
        "format": PLAN_FORMAT,
        "status": plan.status.value,
        "message": plan.message,
        "task": plan.task.to_dict(),
        "modes": list(plan.modes),
        "switch_times": [float(v) for v in plan.switch_times],
        "t": [float(v) for v in plan.t],
        "phase": [int(p) for p in plan.phase],
        "state_names": list(STATE_NAMES),
        "x": rows(plan.x),
        "input_names": list(INPUT_NAMES),
        "u": rows(plan.u),
        "u_interpolation": plan.u_interpolation,
        "contact_force_names": list(CONTACT_FORCE_NAMES),
        "contact_force": rows(plan.contact_force),
        "cost": float(plan.cost),
        "max_constraint_violation": float(plan.max_violation),
        "solver": plan.solver,
    }


def save_plan(plan: Plan, path: str | os.PathLike) -> None:
    """Write `plan` to `path` as plan.json, atomically."""
    atomic_write_text(path, json.dumps(to_json_dict(plan), indent=1, allow_nan=False) + "\n")


def _table(d: Mapping, names_key: str, data_key: str, required: tuple[str, ...], n: int) -> np.ndarray:
    names = d.get(names_key)
    if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
        raise PlanFileError(f"plan key {names_key!r} must be a list of column names")
    missing = [s for s in required if s not in names]
    if missing:
        raise PlanFileError(f"plan key {names_key!r} lacks required columns {missing}")
    try:
        arr = np.asarray(d[data_key], dtype=float)
    except (TypeError, ValueError):
        raise PlanFileError(f"plan key {data_key!r} must be a table of numbers, one row per knot")
    if arr.shape != (n, len(names)):
        raise PlanFileError(f"plan key {data_key!r} has shape {arr.shape}, expected ({n}, {len(names)}) "
                            f"(one row per knot, one column per name in {names_key!r})")
    if not np.all(np.isfinite(arr)):
        raise PlanFileError(f"plan key {data_key!r} contains NaN or infinite values")
    return arr[:, [names.index(s) for s in required]]


SWITCH_KNOT_TOL = 1e-6
"""A solved plan meets its constraints at every knot to this (SI units): the duplicated switch knots agree
to it (docs/formats.md)."""


def _check_switch_knots(task: Task, t: np.ndarray, phase: np.ndarray, x: np.ndarray) -> None:
    """Each switch is a duplicated knot whose two rows of x agree, except that with guarded landings
    (landing_speed_m_s > 0) the landing finger's radial speed jumps from −v_n to 0 (plastic impact)."""
    from graspgait.models.state import FINGER

    ends = np.flatnonzero(np.diff(phase) == 1)
    for j, k in enumerate(ends, start=1):
        if abs(t[k + 1] - t[k]) > 1e-9:
            raise PlanFileError(f"plan switch {j}: the last knot of phase {j - 1} ({t[k]!r} s) and the first of "
                                f"phase {j} ({t[k + 1]!r} s) must have the same time")
        want = x[k].copy()
        if task.landing_speed_m_s > 0:
            col = FINGER[task.contact_finger(j)].r_dot
            if abs(x[k, col] + task.landing_speed_m_s) > SWITCH_KNOT_TOL:
                raise PlanFileError(f"plan switch {j}: the landing finger's radial speed before the switch is "
                                    f"{x[k, col]:g} m/s, expected -landing_speed_m_s = {-task.landing_speed_m_s:g}")
            want[col] = 0.0
        bad = np.flatnonzero(np.abs(x[k + 1] - want) > SWITCH_KNOT_TOL)
        if bad.size:
            name = STATE_NAMES[bad[0]]
            raise PlanFileError(f"plan switch {j}: state {name} jumps from {x[k, bad[0]]:g} to {x[k + 1, bad[0]]:g} "
                                f"across the duplicated knot (only a guarded landing's radial speed may jump, to 0)")


def from_json_dict(d: Any) -> Plan:
    """Validate and convert a plan.json object. Raises PlanFileError with one line on any defect."""
    if not isinstance(d, dict):
        raise PlanFileError("plan.json must hold a JSON object")
    fmt = d.get("format")
    if fmt != PLAN_FORMAT:
        raise PlanFileError(f"unknown plan format {fmt!r}; this graspgait reads {PLAN_FORMAT!r}")
    required = ("task", "modes", "switch_times", "t", "phase", "state_names", "x", "input_names", "u",
                "u_interpolation", "contact_force_names", "contact_force", "cost", "solver")
    missing = [k for k in required if k not in d]
    if missing:
        raise PlanFileError(f"plan.json lacks required keys {missing}")
    try:
        task = Task.from_dict(d["task"])
    except TaskError as e:
        raise PlanFileError(f"plan.json task: {e}") from None
    except TypeError as e:
        raise PlanFileError(f"plan.json task: {e}") from None
    if list(d["modes"]) != list(task.modes):
        raise PlanFileError(f"plan modes {d['modes']!r} do not match the task's {list(task.modes)}")
    try:
        t = np.asarray(d["t"], dtype=float)
        sw = np.asarray(d["switch_times"], dtype=float)
        phase = np.asarray(d["phase"])
    except (TypeError, ValueError):
        raise PlanFileError("plan keys 't', 'switch_times', 'phase' must be lists of numbers")
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise PlanFileError("plan key 't' must be a finite, non-decreasing list of at least 2 knot times")
    if abs(t[0]) > 1e-9 or abs(t[-1] - task.duration_s) > 1e-6:
        raise PlanFileError(f"plan knot times run {t[0]:g}..{t[-1]:g} s, expected 0..{task.duration_s:g} s")
    if sw.shape != (task.n_switches,) or not np.all(np.isfinite(sw)) or np.any(np.diff(sw) <= 0) \
            or (sw.size and (sw[0] <= 0 or sw[-1] >= task.duration_s)):
        raise PlanFileError(f"plan key 'switch_times' must hold {task.n_switches} increasing times inside "
                            f"(0, {task.duration_s:g}) s")
    if phase.shape != t.shape or not np.issubdtype(phase.dtype, np.integer) or np.any(np.diff(phase) < 0) \
            or phase[0] != 0 or phase[-1] != task.n_switches:
        raise PlanFileError(f"plan key 'phase' must be {t.size} non-decreasing integers 0..{task.n_switches}")
    n = t.size
    x = _table(d, "state_names", "x", STATE_NAMES, n)
    u = _table(d, "input_names", "u", INPUT_NAMES, n)
    f = _table(d, "contact_force_names", "contact_force", CONTACT_FORCE_NAMES, n)
    if d["u_interpolation"] not in ("linear", "zoh"):
        raise PlanFileError(f"plan u_interpolation {d['u_interpolation']!r} is unknown; use 'linear' or 'zoh'")
    cost = d["cost"]
    if not isinstance(cost, (int, float)) or not math.isfinite(cost):
        raise PlanFileError("plan key 'cost' must be a finite number")
    solver = d["solver"] if isinstance(d["solver"], dict) else {}
    try:
        status = Status(d.get("status", solver.get("status", "solved")))
    except ValueError:
        status = Status.FAILED
    if status is Status.SOLVED:  # a failed solve keeps its last iterate, which need not be consistent
        _check_switch_knots(task, t, phase, x)
    return Plan(status=status, message=str(d.get("message", "")), task=task, switch_times=sw, t=t,
                     phase=phase.astype(int), x=x, u=u, contact_force=f, cost=float(cost), solver=solver,
                     u_interpolation=d["u_interpolation"],
                     max_violation=float(d.get("max_constraint_violation", float("nan"))))


def load_plan(path: str | os.PathLike) -> Plan:
    """Read and validate plan.json. Raises PlanFileError (one line) for any defect."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise PlanFileError(f"cannot read plan file {str(path)!r}: {e.strerror}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanFileError(f"plan file {str(path)!r} is not JSON: {e.msg} at line {e.lineno}") from None
    return from_json_dict(d)
