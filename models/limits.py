"""Resource limits of one graspgait command, checked from an estimate before anything is allocated.

Every limit is a memory budget divided by a measured cost per unit of work, so a request that would
exhaust the machine is refused up front with a message that says the limit and why, instead of growing
for minutes and dying. The costs are the peak resident memory of `graspgait` commands on the default
task at several sizes, fitted as a base plus a slope per unit of work (a finite element of the plan, a
simulator step, a byte of plan file), and rounded up (the measurements: docs/performance.md, "Memory
per unit of work").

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
PLAN_BYTES_PER_ELEMENT = {("ipopt", "hermite-simpson"): 0.55e6, ("ipopt", "trapezoid"): 0.25e6,
                          ("auglag", "hermite-simpson"): 1.8e6, ("auglag", "trapezoid"): 0.75e6}
"""Planner memory per finite element (all phases) by (solver, transcription): measured slopes rounded up
(see module docstring). A pair not listed costs the most of any."""
REPLAY_BYTES_PER_STEP = 1000.0
"""Replay + metrics + recordings memory per simulator step: the larger measured slope rounded up."""
PLAN_FILE_BYTES_PER_BYTE = 6.0
"""Memory to read and check plan.json, per byte of file (JSON objects, then numpy arrays): the largest
measured ratio rounded up."""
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

    def __init__(self, field: str, value: float, limit: float, reason: str):
        super().__init__(f"{field}={value!r} {reason}")
        self.field, self.value, self.limit, self.reason = field, value, limit, reason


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
        raise LimitError(BUDGET_ENV, raw, math.nan, "is not a positive number of GiB")
    return gib * GIB


def _gib(n_bytes: float) -> str:
    return f"{n_bytes / GIB:.3g} GiB"


def _budget_text(budget: float) -> str:
    return f"the memory budget is {_gib(budget)} ({BUDGET_ENV} sets it)"


def _per_element(solver: str, transcription: str) -> float:
    return PLAN_BYTES_PER_ELEMENT.get((solver, transcription), max(PLAN_BYTES_PER_ELEMENT.values()))


def planner_memory_bytes(elements_per_phase: int, n_phases: int, transcription: str, solver: str = "ipopt") -> float:
    """Estimated peak memory of planning `n_phases` phases of `elements_per_phase` elements, bytes."""
    return BASE_BYTES + _per_element(solver, transcription) * float(elements_per_phase) * n_phases


def max_elements_per_phase(n_phases: int, transcription: str, solver: str = "ipopt") -> int:
    """The most elements per phase the memory budget allows for `n_phases` phases."""
    return max(0, int((memory_budget_bytes() - BASE_BYTES) / (_per_element(solver, transcription) * n_phases)))


def check_planner_size(elements_per_phase: int, n_phases: int, transcription: str, solver: str = "ipopt") -> None:
    """Raise LimitError if planning this grid would exceed the memory budget (checked before building)."""
    limit = max_elements_per_phase(n_phases, transcription, solver)
    if elements_per_phase > limit:
        need = planner_memory_bytes(elements_per_phase, n_phases, transcription, solver)
        per = _per_element(solver, transcription)
        raise LimitError(
            "elements", elements_per_phase, limit,
            f"per phase × {n_phases} phases would need about {_gib(need)} to plan ({per / 1e6:g} MB per element "
            f"with {solver} and {transcription}, measured); {_budget_text(memory_budget_bytes())}: at most "
            f"{limit} elements per phase")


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
            "duration_s", duration_s, limit * timestep_s,
            f"needs {n:.4g} simulator steps of {timestep_s:g} s, about "
            f"{_gib(replay_memory_bytes(n if math.isfinite(n) else 0))} to replay and log "
            f"({REPLAY_BYTES_PER_STEP:g} B per step, measured); {_budget_text(memory_budget_bytes())}: at most "
            f"{limit * timestep_s:.6g} s")
    steps = round(n)
    # a duration within round-off of whole steps (10 s = 100000 × 0.1 ms up to one part in 1e9) replays
    # exactly; anything else would end the replay off the plan's end
    if abs(n - steps) > 1e-9 * max(1.0, n):
        near = [k * timestep_s for k in (math.floor(n), math.ceil(n)) if k > 0]
        raise LimitError(
            "duration_s", duration_s, near[-1],
            f"is not a whole number of {timestep_s:g} s simulator steps; use e.g. "
            + " or ".join(f"{v:.10g}" for v in near))
    return steps


SOLVER_CONSTRAINT_TOL = 1e-10
"""The absolute constraint tolerance every solve must meet (IPOPT's constr_viol_tol,
`graspgait.planner.solvers.IPOPT_DEFAULTS`), in the rows' own SI units."""
FORCE_ROW_OPERATIONS = 40
"""Floating-point operations between a contact force and the constraint rows it enters, counted in the
grasp gait's rows: the sticking contact force from x and u (`models.dynamics.sticking_contact_force`:
the polar frame 6, the tangential force 14, the radial force 7, back to the world frame 6), then its
normal and tangential parts and the cone's bound (7)."""
MAX_FORCE_N = SOLVER_CONSTRAINT_TOL / (FORCE_ROW_OPERATIONS * 2.220446049250313e-16)
"""The largest contact force a solve can resolve, N (1.1e4): a row of force F carries round-off of about
FORCE_ROW_OPERATIONS · eps · F, and IPOPT cannot bring it below SOLVER_CONSTRAINT_TOL once that is larger
(measured on the default task: f_min = 1e4 N solves in 400 iterations, 3e4 N exhausts the 500; 1e5 N ends
with a finger 1e-5 m inside the disk between the points the solver checked)."""


def least_peak_force_N(duration_s: float, inertia_kgm2: float, rotation_rad: float, radius_m: float,
                       friction_limit: float | None) -> tuple[float, float]:
    """(tangential, normal) force, N, that turning the disk at all needs at some moment: a rest-to-rest
    rotation by `rotation_rad` in `duration_s` reaches |φ̈| >= 4·rotation/duration² (half the time
    speeding up, half slowing down, is the least peak), so some finger pushes tangentially with
    F_t >= inertia·4·rotation/(duration²·radius), and inside the friction cone F_n >= F_t/friction_limit
    (None: no friction limit, the paper's set)."""
    ft = 4.0 * inertia_kgm2 * abs(rotation_rad) / (duration_s**2 * radius_m)
    return ft, (ft / friction_limit if friction_limit else ft)


def check_force_scale(min_normal_force_N: float, duration_s: float, inertia_kgm2: float, rotation_rad: float,
                      radius_m: float, friction_limit: float | None) -> None:
    """Raise LimitError if a plan would need contact forces beyond MAX_FORCE_N (before any solve): the
    normal-force floor itself, or the force that turning the disk needs (`least_peak_force_N`)."""
    if min_normal_force_N > MAX_FORCE_N:
        raise LimitError("min_normal_force_N", min_normal_force_N, MAX_FORCE_N,
                         f"is beyond the {MAX_FORCE_N:.3g} N of contact force the solver can resolve (its constraint "
                         f"tolerance {SOLVER_CONSTRAINT_TOL:g} over {FORCE_ROW_OPERATIONS} operations' round-off, "
                         f"{FORCE_ROW_OPERATIONS}·eps·F): at most {MAX_FORCE_N:.3g} N")
    ft, fn = least_peak_force_N(duration_s, inertia_kgm2, rotation_rad, radius_m, friction_limit)
    need = max(ft, fn)
    if need > MAX_FORCE_N:
        shortest = math.sqrt(duration_s**2 * need / MAX_FORCE_N)
        raise LimitError("duration_s", duration_s, shortest,
                         f"is too short: turning the disk ({inertia_kgm2:.3g} kg·m²) by {math.degrees(rotation_rad):.4g}° "
                         f"in it needs a tangential force of at least {ft:.3g} N"
                         + (f" and, inside the friction cone, a normal force of {fn:.3g} N" if fn > ft else "")
                         + f", beyond the {MAX_FORCE_N:.3g} N the solver can resolve: at least {shortest:.4g} s "
                           f"(or a smaller inertia or rotation{', or more friction' if fn > ft else ''})")


def max_plan_file_bytes() -> int:
    """The largest plan.json the memory budget lets a command read, bytes."""
    return max(0, int((memory_budget_bytes() - BASE_BYTES) / PLAN_FILE_BYTES_PER_BYTE))


THREAD_CAPS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Thread-pool sizes of every graspgait process, the command's own and each worker's (a value the
caller's environment sets wins). A graspgait process runs one sequential solve or rollout at a time, and
the batch executors put one worker on each core: a BLAS or OpenMP pool would only compete for the cores (numpy's
OpenBLAS starts one thread per core in every process that imports it, CasADi's MUMPS calls its own
OpenBLAS on fronts too small to split; an MKL- or OpenMP-built MUMPS would do the same). The libraries
read these variables once, when they load: the console sets them before importing anything, the
executors in a worker's environment before it starts."""


def thread_caps() -> dict[str, str]:
    """`THREAD_CAPS`, except those this process's environment sets (the caller's values win)."""
    return {k: os.environ.get(k, v) for k, v in THREAD_CAPS.items()}
