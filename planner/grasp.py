"""The two-finger grasp gait of paper §4 (eqs. 17–25) built on the general planner.

Phase j is mode D1 (finger 2 holds the disk, finger 1 is free) for even j and D2 for odd j. In every
phase the dynamics are eqs. 17–18 with the contact forces F as the phase's algebraic outputs: the
contact finger's force is the one that holds r̈ = 0 and (R + ρ)·θ̈ = R·φ̈ (sticking), the free finger's
is zero (eq. 25). r = R + ρ and (R + ρ)·θ̇ = R·φ̇ are imposed where the finger lands (phase start); both
transcriptions integrate the zero second derivatives exactly, so the contact never drifts and no
constraint is imposed twice.

Constraint sets:
    realistic (default): normal force ≥ f_min, friction cone |F_t| ≤ μ F_n, the free finger at
        least clearance·(4τ(1−τ))² above the disk (zero, with zero slope, at the switches), workspace cones.
    paper: the paper's own set: bilateral contact without friction limit, the free finger outside the
        disk (r ≥ R + ρ), workspace cones.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import threading
from typing import Callable

import casadi as ca
import numpy as np

from graspgait.models.limits import check_planner_size
from graspgait.models.state import (CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, NX, PHI,
                                    PHI_DOT, STATE_NAMES, normal_tangential, other, polar_to_world)
from graspgait.models.task import MAX_SWITCHES, Task
from graspgait.planner.dynamics import finger_disk_rhs, sticking_contact_force
from graspgait.planner.ocp import HS_EXPORT_REFINE, OCPResult, Problem, Status, Transcription
from graspgait.planner.planfile import Plan

CONSTRAINT_SETS = ("realistic", "paper")
DEFAULT_ELEMENTS = 30  # per phase
AUTO_EXTRA_COUNTS = 2  # switches="auto": after the first reachable count fails, try at most this many more
AUGLAG_OPTIONS = {"rho0": 1e3, "max_newton": 200, "max_newton_total": 3000}
"""The grasp gait's first penalty and Newton budget for the augmented Lagrangian. A firm first penalty
keeps the first sub-problems from trading feasibility for cost (measured on the default task: rho0 = 1e3
converges in 10 outer / 475 Newton steps, ~10 s; ALGENCAN's default rule, 50, reaches the same plan in
1 700 Newton steps, ~36 s; without slack variables, 830)."""
MIN_PHASE_FRACTION = 0.02  # each phase lasts at least this fraction of the duration

TASK_PARAMETERS = ("disk_radius_m", "disk_inertia_kgm2", "finger1_mass_kg", "finger2_mass_kg", "tip_radius_m",
                   "workspace_half_angle_rad", "friction_coefficient", "min_normal_force_N", "rotation_rad",
                   "duration_s", "clearance_m")
"""Task constants the NLP takes as parameters (finger_mass_kg as one parameter per finger)."""
MARGIN_PARAMETERS = ("liftoff_normal_force_N", "unload_fraction", "contact_hold_factor", "friction_margin")
"""PlannerOptions margins the NLP takes as parameters: changing them needs no new transcription."""
SENSITIVITY_FIELDS = ("duration_s", "rotation_rad", "disk_inertia_kgm2", "friction_coefficient",
                      "min_normal_force_N", "workspace_half_angle_rad")
"""Task fields whose cost sensitivity dJ/d(field) a plan records."""
SOLVER_CACHE_SIZE = 16
"""Transcribed NLPs (with their built solvers) kept per process, most recently used first."""


class InfeasibleTaskError(ValueError):
    """The task cannot be done as asked (e.g. too few switches); the message says what would work."""


def check_reachable(task: Task) -> None:
    """Raise InfeasibleTaskError if the sticking gait with task.n_switches cannot reach the rotation."""
    if task.reaches():
        return
    reach = task.max_rotation_rad()
    need = task.min_switches()
    a = math.degrees(task.workspace_half_angle_rad)
    n = task.n_switches
    what = f"try --switches {need}" if need is not None else "no switch count up to the limit can; widen alpha"
    raise InfeasibleTaskError(
        f"with alpha = {a:g}° and {n} switch{'es' if n != 1 else ''} the disk can turn at most "
        f"{math.degrees(reach):.1f}° (finger 2 turns it at most alpha, each later phase at most 2·alpha), "
        f"not {math.degrees(task.rotation_rad):g}°: {what}")


@dataclasses.dataclass(frozen=True)
class PlannerOptions:
    """How to transcribe and solve. `elements` is per phase."""

    transcription: str = Transcription.HERMITE_SIMPSON.value
    elements: int = DEFAULT_ELEMENTS
    solver: str = "ipopt"
    constraints: str = "realistic"
    solver_options: tuple = ()  # (key, value) pairs passed to the NLP solver
    # Realistic set only: the margins a soft-contact simulator needs (measured in MuJoCo, see README).
    # A loaded contact stores strain that kicks a lifting finger off, and an open-loop free flight turns
    # the kick into a late landing: the normal force is unloaded over the last `unload_fraction` of a
    # contact phase to `liftoff_normal_force_N` (default task: latest landing 15.5 ms late at 0.5 N,
    # 9.2 ms at 0.05 N).
    liftoff_normal_force_N: float = 0.05
    unload_fraction: float = 0.1
    # MuJoCo's contact keeps a tip that turns with the disk only while F_n exceeds about 5·m·r·θ̇² (its
    # contact acceleration omits the curvature term): the plan keeps F_n ≥ this factor × m·r·θ̇².
    contact_hold_factor: float = 8.0
    # Fraction of μ the plan may use: at the edge of its cone a soft friction contact creeps, and the tip
    # slides off the rim (seen as chatter in fast tasks).
    friction_margin: float = 0.8


def _rotation_split(task: Task) -> np.ndarray:
    """Guess of how much each phase turns the disk: proportional to what its contact finger can do."""
    cap = np.array([1.0] + [2.0] * task.n_switches)
    return task.rotation_rad * cap / cap.sum()


def _guess(task: Task):
    """A kinematically consistent initial guess: per-phase functions of tau, and the switch times.

    The disk turns rest-to-rest in each phase by its share (`_rotation_split`); the contact finger's
    angle follows it (sticking), centred in its cone after the first phase; the free finger moves, with
    a clearance bump, from where it lifted off to where it will land.
    """
    P = task.n_switches + 1
    Rc, k = task.contact_radius_m, task.disk_radius_m / task.contact_radius_m
    dphi = _rotation_split(task)
    phi_at = np.concatenate([[0.0], np.cumsum(dphi)])
    T = task.duration_s / P  # s, each phase's guessed length
    # offsets from each finger's cone axis at the start and end of every phase
    track = {1: [None] * P, 2: [None] * P}
    for j in range(P):
        c = task.contact_finger(j)
        start = 0.0 if j == 0 else -k * dphi[j] / 2
        track[c][j] = (start, start + k * dphi[j], True)
    for i in FINGERS:
        prev_end = 0.0
        for j in range(P):
            if track[i][j] is None:  # free: fly from the lift-off angle to the next landing angle
                nxt = track[i][j + 1][0] if j + 1 < P else prev_end
                track[i][j] = (prev_end, nxt, False)
            prev_end = track[i][j][1]

    def phase_guess(j: int):
        def fn(tau: np.ndarray):
            x = np.zeros((tau.size, NX))
            smooth, rate = 3 * tau**2 - 2 * tau**3, (6 * tau - 6 * tau**2) / T  # rest-to-rest profile
            x[:, PHI], x[:, PHI_DOT] = phi_at[j] + dphi[j] * smooth, dphi[j] * rate
            for i in FINGERS:
                th0, th1, on = track[i][j]
                f = FINGER[i]
                x[:, f.theta] = CONE_AXIS_RAD[i] + th0 + (th1 - th0) * smooth
                x[:, f.theta_dot] = (th1 - th0) * rate
                x[:, f.r] = Rc + (0 if on else 2 * task.clearance_m + 0.02) * (4 * tau * (1 - tau)) ** 2
            # the contact finger pushes a little over the least normal force; its u carries that push
            f = FINGER[task.contact_finger(j)]
            push = task.min_normal_force_N + 0.5
            z = np.zeros((tau.size, len(CONTACT_FORCE_NAMES)))
            z[:, f.fx], z[:, f.fy] = polar_to_world(x[:, f.theta], -push, 0.0)
            return x, z.copy(), z
        return fn

    return [phase_guess(j) for j in range(P)], T * np.arange(1, P)


def initial_state(task: Task) -> np.ndarray:
    """(10,) the grasp of paper §4 at rest: both tips touching the disk on their cone axes."""
    x0 = np.zeros(NX)
    for i in FINGERS:
        x0[FINGER[i].r], x0[FINGER[i].theta] = task.contact_radius_m, CONE_AXIS_RAD[i]
    return x0


class _SymbolicTask:
    """The task's constants as NLP parameters, with `Task`'s attribute names (what the dynamics read)."""

    def __init__(self, p: dict):
        self.disk_radius_m, self.disk_inertia_kgm2 = p["disk_radius_m"], p["disk_inertia_kgm2"]
        self.finger_mass_kg = (p["finger1_mass_kg"], p["finger2_mass_kg"])
        self.tip_radius_m = p["tip_radius_m"]
        self.workspace_half_angle_rad = p["workspace_half_angle_rad"]
        self.friction_coefficient, self.min_normal_force_N = p["friction_coefficient"], p["min_normal_force_N"]
        self.rotation_rad, self.duration_s, self.clearance_m = p["rotation_rad"], p["duration_s"], p["clearance_m"]

    @property
    def contact_radius_m(self):
        return self.disk_radius_m + self.tip_radius_m


def parameter_values(task: Task, options: PlannerOptions) -> dict[str, float]:
    """The NLP parameters' values for a task and planner options (TASK_PARAMETERS, MARGIN_PARAMETERS)."""
    v = {name: getattr(task, name) for name in TASK_PARAMETERS if hasattr(task, name)}
    v["finger1_mass_kg"], v["finger2_mass_kg"] = task.finger_mass_kg
    v.update({name: getattr(options, name) for name in MARGIN_PARAMETERS})
    return {name: float(v[name]) for name in TASK_PARAMETERS + MARGIN_PARAMETERS}


def build_problem(task: Task, options: PlannerOptions = PlannerOptions()) -> Problem:
    """The grasp-gait variational problem for `task` (paper §4), on the general planner.

    Every task constant and margin is a parameter of the problem (set to `task`'s and `options`'
    values), so its transcription serves every task with the same switch count, grid, transcription
    and constraint set.
    """
    if options.constraints not in CONSTRAINT_SETS:
        raise ValueError(f"unknown constraint set {options.constraints!r}; use one of {CONSTRAINT_SETS}")
    realistic = options.constraints == "realistic"
    values = parameter_values(task, options)
    ocp = Problem(STATE_NAMES, INPUT_NAMES, CONTACT_FORCE_NAMES, t_initial=0.0)
    prm = {name: ocp.parameter(name, v) for name, v in values.items()}
    st = _SymbolicTask(prm)
    ocp.t_final = st.duration_s
    ocp.min_phase_duration = MIN_PHASE_FRACTION * st.duration_s
    R, Rc, alpha = st.disk_radius_m, st.contact_radius_m, st.workspace_half_angle_rad
    mu, fmin, clear = st.friction_coefficient * prm["friction_margin"], st.min_normal_force_N, st.clearance_m

    def dynamics(x, u, z):  # eqs. 17–18 with the contact force z the sticking contact determines
        return finger_disk_rhs(st, x, u, z)

    def energy(x, u, z):  # eq. 21
        return 0.5 * ca.sumsqr(u)

    guesses, switch_guess = _guess(task)
    for j, mode in enumerate(task.modes):
        c = task.contact_finger(j)
        fr = other(c)
        ph = ocp.add_phase(mode, dynamics, energy, elements=options.elements)
        # The contact force is the one that keeps the contact finger sticking, r̈ = 0 and (R+ρ)θ̈ = Rφ̈
        # (its position and velocity levels are imposed where it lands); the free finger exerts none
        # (eq. 25). Derived rather than free, the forces cost the NLP no variables or equality rows.
        ph.set_outputs(lambda x, u, c=c: sticking_contact_force(st, x, u, c))
        if j > 0:  # the landing finger arrives at the rim with matched velocity: no impact (paper §4.1)
            ph.subject_to_start("landing_radius", lambda p, c=c: p[f"r{c}"] - Rc)
            ph.subject_to_start("landing_radial_speed", lambda p, c=c: p[f"r{c}_dot"])
            ph.subject_to_start("landing_sticking", lambda p, c=c: Rc * p[f"theta{c}_dot"] - R * p["phi_dot"])
        for i in FINGERS:  # workspace cones, eq. 20
            ph.bound(f"theta{i}", CONE_AXIS_RAD[i] - alpha, CONE_AXIS_RAD[i] + alpha)
        if realistic:
            lifts = j < task.n_switches  # the contact finger lifts off at this phase's end
            # unloaded toward lift-off over the last unload_fraction of the phase (to f_lift <= f_min;
            # where f_lift = f_min the ramp has zero height)
            f_lift = ca.fmin(prm["liftoff_normal_force_N"], fmin)
            w = prm["unload_fraction"]

            def cone(p, c=c, lifts=lifts):
                fn_, ft = normal_tangential(p[f"theta{c}"], p[f"F{c}x"], p[f"F{c}y"])
                lower = f_lift + (fmin - f_lift) * ca.fmin(1, (1 - p.tau) / w) if lifts else fmin
                hold = prm["contact_hold_factor"] * st.finger_mass_kg[c - 1] * p[f"r{c}"] * p[f"theta{c}_dot"] ** 2
                return ca.vertcat(lower - fn_, ft - mu * fn_, -ft - mu * fn_, hold - fn_)
            ph.subject_to_path("contact_force_cone", cone, kind="<=")
            # clear of the disk mid-phase; the bound and its slope vanish at the switches, where the
            # finger leaves or lands with zero radial speed (so it is left out there)
            ph.bound(f"r{fr}", lambda tau: Rc + clear * ca.DM((4 * tau * (1 - tau)) ** 2), interior=True)
        else:
            ph.bound(f"r{fr}", Rc, interior=True)
        ph.set_guess(guesses[j])
    ocp.link_phases()
    x0 = ca.SX(ca.DM(initial_state(task)))
    for i in FINGERS:
        x0[FINGER[i].r] = Rc
    ocp.subject_to_initial(lambda x: x - x0, name="initial_state")
    # At the end the last phase's contact finger already sits on the rim with matched velocity (its
    # landing conditions and the sticking accelerations imply it), so only φ, φ̇ and the free finger's
    # landing remain; constraining the rest again would make the equalities linearly dependent.
    f_last = FINGER[other(task.contact_finger(task.n_switches))]
    final_idx = [PHI, PHI_DOT, f_last.r, f_last.r_dot, f_last.theta_dot]
    xf = ca.vertcat(st.rotation_rad, 0, Rc, 0, 0)
    ocp.subject_to_final(lambda x: x[final_idx] - xf, name="final_state")
    ocp.set_switch_guess(switch_guess)
    return ocp


_NLPS: "collections.OrderedDict[tuple, object]" = collections.OrderedDict()
_NLPS_LOCK = threading.Lock()


def structure_key(task: Task, options: PlannerOptions) -> tuple:
    """What decides the NLP's structure (the rest are parameter values): switch count, grid,
    transcription, constraint set."""
    return (task.n_switches, options.elements, Transcription(options.transcription).value, options.constraints)


def _assembly() -> str:
    """GRASPGAIT_ASSEMBLY=flat selects the reference flat-graph assembly (no kernels, no compiled
    code: the planner as it was before its kernels), for `graspgait bench`; default "kernels"."""
    v = os.environ.get("GRASPGAIT_ASSEMBLY", "kernels").strip().lower()
    if v not in ("kernels", "flat"):
        raise ValueError(f"GRASPGAIT_ASSEMBLY={v!r} is unknown; use 'kernels' or 'flat'")
    return v


def transcribed(task: Task, options: PlannerOptions, progress: Callable[[str], None] | None = None):
    """(NLP for task's structure, whether it was reused): built once per structure and process."""
    key = structure_key(task, options) + (_assembly(),)
    with _NLPS_LOCK:
        nlp = _NLPS.get(key)
        if nlp is not None:
            _NLPS.move_to_end(key)
            return nlp, True
    nlp = build_problem(task, options).transcribe(options.transcription, assembly=_assembly(), progress=progress)
    with _NLPS_LOCK:
        _NLPS[key] = nlp
        while len(_NLPS) > SOLVER_CACHE_SIZE:
            _NLPS.popitem(last=False)
    return nlp, False


def clear_solver_cache() -> None:
    """Forget the transcribed NLPs and solvers of this process (the disk cache is kept)."""
    with _NLPS_LOCK:
        _NLPS.clear()


# solver statistics that say how this process got its solver, not how the plan was made: left out of
# plan.json so the same task gives the same file whether the kernels were compiled, loaded or neither
_PROCESS_STATS = ("assembly", "compiled", "kernel_cache", "nlp_reused")


def planner_record(options: PlannerOptions) -> dict:
    """Every planner option that shaped a plan, for plan.json's "planner" block."""
    d = dataclasses.asdict(options)
    d["solver_options"] = {str(k): v for k, v in options.solver_options}
    d["transcription"] = Transcription(options.transcription).value
    d["min_phase_fraction"] = MIN_PHASE_FRACTION
    d["export_points_per_element"] = HS_EXPORT_REFINE if d["transcription"] == "hermite-simpson" else 1
    return d


def to_plan(task: Task, res: OCPResult, options: PlannerOptions) -> Plan:
    """Convert a solved (or failed) OCP result into a Plan (knots in time order per phase)."""
    solver = {k: v for k, v in res.stats.items() if k not in _PROCESS_STATS}
    solver["constraints"] = options.constraints
    if res.worst and res.status is not Status.SOLVED:
        solver["worst_violation"] = dict(res.worst)
    sens = {f: res.sensitivity[f] for f in SENSITIVITY_FIELDS if f in res.sensitivity}
    return Plan(status=res.status, message=res.message, task=task, switch_times=res.switch_times,
                t=res.t, phase=res.phase, x=res.x, u=res.u, contact_force=res.z, cost=res.cost,
                solver=solver, u_interpolation="linear", max_violation=res.max_violation,
                sensitivity=sens, planner=planner_record(options))


def planning_task(task: Task, options: PlannerOptions) -> Task:
    """The task as planned: the paper's constraint set uses the paper's point fingers (r = R, ρ = 0)."""
    return task.replace(tip_radius_m=0.0) if options.constraints == "paper" else task


def _solver_options(options: PlannerOptions) -> dict:
    base = dict(AUGLAG_OPTIONS) if options.solver == "auglag" else {}
    base.update(dict(options.solver_options))
    return base


def plan_grasp_gait(task: Task = Task(), options: PlannerOptions = PlannerOptions(), *,
                    progress: Callable[[str], None] | None = None) -> Plan:
    """Plan the grasp gait for `task` with exactly task.n_switches switches.

    The NLP of the task's structure (`structure_key`) is transcribed once per process and its solver
    reused; its compiled kernels come from the disk cache (`graspgait.planner.cache`), compiled on
    first use (`progress` is told).

    Raises:
        InfeasibleTaskError: the rotation is out of reach with task.n_switches switches.
        LimitError: the grid would need more memory than the budget (models/limits.py).

    Returns:
        The plan; check `plan.ok` (the last iterate and the reason are kept on failure).
    """
    task = planning_task(task, options)
    check_reachable(task)
    check_planner_size(options.elements, task.n_switches + 1, options.transcription, options.solver)  # before building
    nlp, reused = transcribed(task, options, progress)
    pv = np.array(list(parameter_values(task, options).values()))
    guesses, switch_guess = _guess(task)
    w0 = nlp.initial_guess(guesses, switch_guess, p=pv)
    res = nlp.solve(options.solver, _solver_options(options) or None, w0=w0, p=pv)
    res.stats["build_time_s"] = 0.0 if reused else nlp.build_time_s
    res.stats["nlp_reused"] = reused
    return to_plan(task, res, options)


def plan(task: Task = Task(), options: PlannerOptions | None = None, *, switches: int | str | None = None,
         progress: Callable[[str], None] | None = None) -> Plan:
    """Plan a grasp gait for `task`: the library's planning entry point.

    Args:
        task: the physical task.
        options: transcription, grid, solver and margins (default `PlannerOptions()`).
        switches: None for task.n_switches; an integer count; or "auto" for the fewest switches that
            give a plan. "auto" rules out counts whose gait cannot reach the rotation without solving,
            then solves from the first reachable count on, at most AUTO_EXTRA_COUNTS more after it.
        progress: called with one line per switch count tried ("auto"), and when the planner's kernels
            are compiled for a new structure (seconds, once) — library code does not print.

    Raises:
        InfeasibleTaskError: the rotation is out of reach (with the given count, or with any count).

    Returns:
        The plan; check `plan.ok`. On failure it keeps the last iterate and `plan.message` says why.
        With "auto", `plan.solver["switches_tried"]` lists what each count gave.
    """
    options = options or PlannerOptions()
    if switches is None:
        return plan_grasp_gait(task, options, progress=progress)
    if switches != "auto":
        if isinstance(switches, bool) or not isinstance(switches, int):
            raise ValueError(f"switches must be an integer >= 0, 'auto' or None, got {switches!r}")
        return plan_grasp_gait(task.replace(n_switches=switches), options, progress=progress)
    say = progress or (lambda _m: None)
    tried: list[str] = []
    planned = planning_task(task, options)
    first = planned.min_switches()
    if first is None:
        raise InfeasibleTaskError(
            f"no switch count up to {MAX_SWITCHES} can turn the disk {math.degrees(task.rotation_rad):g}° with "
            f"alpha = {math.degrees(task.workspace_half_angle_rad):g}°; widen alpha or turn less")
    for n in range(first):
        tried.append(f"{n} switches: out of reach (at most {math.degrees(planned.max_rotation_rad(n)):.1f}°)")
        say(tried[-1])
    result = None
    for n in range(first, min(first + AUTO_EXTRA_COUNTS, MAX_SWITCHES) + 1):
        result = plan_grasp_gait(task.replace(n_switches=n), options, progress=progress)
        tried.append(f"{n} switches: {'solved' if result.ok else result.message}")
        say(tried[-1])
        if result.ok:
            break
    solver = dict(result.solver, switches_tried=tried)
    message = result.message if result.ok else "no switch count gave a plan: " + "; ".join(tried)
    return dataclasses.replace(result, solver=solver, message=message)
