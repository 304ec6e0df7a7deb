"""Resource limits of one graspgait command, checked from an estimate before anything is allocated.

Every limit is a memory budget divided by a measured cost per unit of work, so a request that would
exhaust the machine is refused up front with a message that says the limit and why, instead of growing
for minutes and dying. The costs are peak resident memory of the `graspgait` command, measured with
`/usr/bin/time -f %M` on the default task family (α = 15°, two switches) and fitted as base + slope:

- planning, per finite element (elements per phase × phases), IPOPT: Hermite–Simpson 0.50 MB
  (45..1 440 elements: 92, 113, 159, 251, 435, 796 MB), trapezoid 0.23 MB (45..2 880 elements: 78 .. 723
  MB); both on a base of about 70 MB (the imports and CasADi);
- replay, per simulator step (0.1 ms), whole `run` (replay, metrics, sim.mcap, session.rrd, figure):
  870 B (10 s .. 120 s: 287, 362, 499, 1 193 MB); `simulate` alone 670 B;
- reading plan.json: Python's JSON objects and the checked arrays, per byte of file (measured with
  tracemalloc on planner output).

The budget is MEMORY_BUDGET_BYTES (4 GiB: one command fits beside other work on a 16 GiB laptop, and four
side by side on a 24 GiB machine); set GRASPGAIT_MEMORY_BUDGET_GIB to change it.
"""

from __future__ import annotations

import math
import os

GIB = 1024**3
MEMORY_BUDGET_BYTES = 4 * GIB
BUDGET_ENV = "GRASPGAIT_MEMORY_BUDGET_GIB"

BASE_BYTES = 300e6
"""Memory of a command before its size-dependent work: imports (CasADi, MuJoCo, Rerun, matplotlib) and a
default plan; the largest base measured (a whole `run`) rounded up."""
PLAN_BYTES_PER_ELEMENT = {"hermite-simpson": 0.55e6, "trapezoid": 0.25e6}
"""Planner memory per finite element (all phases), measured slopes rounded up (see module docstring)."""
REPLAY_BYTES_PER_STEP = 900.0
"""Replay + metrics + recordings memory per simulator step, the whole-run slope (870 B) rounded up."""
PLAN_FILE_BYTES_PER_BYTE = 6.0
"""Memory to read and check plan.json, per byte of file (JSON objects, then numpy arrays), rounded up."""
MAX_JSON_DEPTH = 32
"""Deepest nesting a plan.json may have. The format itself is 3 deep (rows of a table, lists in
`solver`); the bound keeps every reader (and JSON libraries in other languages) clear of recursion
limits."""


class LimitError(ValueError):
    """A request beyond a resource limit; the message says the limit and why.

    Attributes:
        field: what is too large ("elements", "duration_s", "plan_file_bytes").
        value: the requested amount.
        limit: the largest amount allowed.
    """

    def __init__(self, message: str, field: str, value: float, limit: float):
        super().__init__(message)
        self.field, self.value, self.limit = field, value, limit


def memory_budget_bytes() -> float:
    """The memory budget of one command, bytes (GRASPGAIT_MEMORY_BUDGET_GIB overrides the default)."""
    raw = os.environ.get(BUDGET_ENV)
    if raw is None:
        return float(MEMORY_BUDGET_BYTES)
    try:
        gib = float(raw)
    except ValueError:
        gib = math.nan
    if not (math.isfinite(gib) and gib > 0):
        raise LimitError(f"{BUDGET_ENV}={raw!r} is not a positive number of GiB", "memory_budget", math.nan, math.nan)
    return gib * GIB


def _gib(n_bytes: float) -> str:
    return f"{n_bytes / GIB:.3g} GiB"


def _budget_text(budget: float) -> str:
    return f"the memory budget is {_gib(budget)} ({BUDGET_ENV} sets it)"


def planner_memory_bytes(elements_per_phase: int, n_phases: int, transcription: str) -> float:
    """Estimated peak memory of planning `n_phases` phases of `elements_per_phase` elements, bytes."""
    per = PLAN_BYTES_PER_ELEMENT.get(transcription, max(PLAN_BYTES_PER_ELEMENT.values()))
    return BASE_BYTES + per * float(elements_per_phase) * n_phases


def max_elements_per_phase(n_phases: int, transcription: str) -> int:
    """The most elements per phase the memory budget allows for `n_phases` phases."""
    per = PLAN_BYTES_PER_ELEMENT.get(transcription, max(PLAN_BYTES_PER_ELEMENT.values()))
    return max(0, int((memory_budget_bytes() - BASE_BYTES) / (per * n_phases)))


def check_planner_size(elements_per_phase: int, n_phases: int, transcription: str) -> None:
    """Raise LimitError if planning this grid would exceed the memory budget (checked before building)."""
    limit = max_elements_per_phase(n_phases, transcription)
    if elements_per_phase > limit:
        need = planner_memory_bytes(elements_per_phase, n_phases, transcription)
        raise LimitError(
            f"{elements_per_phase} elements per phase × {n_phases} phases would need about {_gib(need)} to plan "
            f"({PLAN_BYTES_PER_ELEMENT.get(transcription, 0) / 1e6:g} MB per {transcription} element, measured); "
            f"{_budget_text(memory_budget_bytes())}: at most {limit} elements per phase",
            "elements", elements_per_phase, limit)


def replay_memory_bytes(n_steps: int) -> float:
    """Estimated peak memory of replaying, scoring and logging `n_steps` simulator steps, bytes."""
    return BASE_BYTES + REPLAY_BYTES_PER_STEP * float(n_steps)


def max_replay_steps() -> int:
    """The most simulator steps the memory budget allows."""
    return max(0, int((memory_budget_bytes() - BASE_BYTES) / REPLAY_BYTES_PER_STEP))


def replay_steps(duration_s: float, timestep_s: float) -> int:
    """The number of simulator steps of a replay of `duration_s`, checked before any allocation.

    Raises:
        LimitError: the duration is not a whole number of steps, or the replay would exceed the budget.
    """
    n = duration_s / timestep_s
    limit = max_replay_steps()
    if not math.isfinite(n) or n > limit:
        raise LimitError(
            f"duration_s={duration_s!r} needs {n:.4g} simulator steps of {timestep_s:g} s, about "
            f"{_gib(replay_memory_bytes(n if math.isfinite(n) else 0))} to replay and log "
            f"({REPLAY_BYTES_PER_STEP:g} B per step, measured); {_budget_text(memory_budget_bytes())}: at most "
            f"{limit * timestep_s:.6g} s", "duration_s", duration_s, limit * timestep_s)
    steps = round(n)
    # a duration within round-off of whole steps (10 s = 100000 × 0.1 ms up to one part in 1e9) replays
    # exactly; anything else would end the replay off the plan's end
    if abs(n - steps) > 1e-9 * max(1.0, n):
        lower, upper = math.floor(n) * timestep_s, math.ceil(n) * timestep_s
        raise LimitError(
            f"duration_s={duration_s!r} is not a whole number of {timestep_s:g} s simulator steps; use e.g. "
            f"{lower:.10g} or {upper:.10g}", "duration_s", duration_s, upper)
    return steps


def max_plan_file_bytes() -> int:
    """The largest plan.json the memory budget lets a command read, bytes."""
    return max(0, int((memory_budget_bytes() - BASE_BYTES) / PLAN_FILE_BYTES_PER_BYTE))
