"""The two-finger grasp gait of paper §4 (eqs. 17–25) built on the general planner.

Phase j is mode D1 (finger 2 holds the disk, finger 1 is free) for even j and D2 for odd j. In every
phase the dynamics are eqs. 17–18 with the contact forces F as the phase's algebraic outputs: the
contact finger's force is the one that holds r̈ = 0 and (R + ρ)·θ̈ = R·φ̈ (sticking), the free finger's
is zero (eq. 25). r = R + ρ and (R + ρ)·θ̇ = R·φ̇ are imposed where the finger lands (phase start); both
transcriptions integrate the zero second derivatives exactly, so the contact never drifts and no
constraint is imposed twice.

Constraint sets:
    realistic (default, SPEC §3): normal force ≥ f_min, friction cone |F_t| ≤ μ F_n, the free finger at
        least clearance·(4τ(1−τ))² above the disk (zero, with zero slope, at the switches), workspace cones.
    paper: the paper's own set: bilateral contact without friction limit, the free finger outside the
        disk (r ≥ R + ρ), workspace cones.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import casadi as ca
import numpy as np

from models.task import Task
from planner.dynamics import finger_disk_rhs, normal_tangential, sticking_contact_force
from planner.ocp import OCPResult, Problem, Transcription
from planner.result import CONTACT_FORCE_NAMES, INPUT_NAMES, STATE_NAMES, GraspPlan

CONSTRAINT_SETS = ("realistic", "paper")
DEFAULT_ELEMENTS = 30  # per phase
MIN_PHASE_FRACTION = 0.02  # each phase lasts at least this fraction of the duration


class InfeasibleTaskError(ValueError):
    """The task cannot be done as asked (e.g. too few switches); the message says what would work."""


def check_reachable(task: Task) -> None:
    """Raise InfeasibleTaskError if the sticking gait with task.n_switches cannot reach the rotation."""
    reach = task.max_rotation_rad()
    if task.rotation_rad <= reach * (1 - 1e-9):
        return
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
    axis = {1: 0.0, 2: math.pi}
    # offsets from each finger's cone axis at the start and end of every phase
    track = {1: [None] * P, 2: [None] * P}
    for j in range(P):
        c = task.contact_finger(j)
        start = 0.0 if j == 0 else -k * dphi[j] / 2
        track[c][j] = (start, start + k * dphi[j], True)
    for i in (1, 2):
        prev_end = 0.0
        for j in range(P):
            if track[i][j] is None:  # free: fly from the lift-off angle to the next landing angle
                nxt = track[i][j + 1][0] if j + 1 < P else prev_end
                track[i][j] = (prev_end, nxt, False)
            prev_end = track[i][j][1]

    def phase_guess(j: int):
        def fn(tau: np.ndarray):
            x = np.zeros((tau.size, 10))
            smooth, rate = 3 * tau**2 - 2 * tau**3, (6 * tau - 6 * tau**2) / T  # rest-to-rest profile
            x[:, 0], x[:, 1] = phi_at[j] + dphi[j] * smooth, dphi[j] * rate
            for i in (1, 2):
                th0, th1, on = track[i][j]
                b = 2 + 4 * (i - 1)
                x[:, b + 1] = axis[i] + th0 + (th1 - th0) * smooth
                x[:, b + 3] = (th1 - th0) * rate
                x[:, b] = Rc + (0 if on else 2 * task.clearance_m + 0.02) * (4 * tau * (1 - tau)) ** 2
            # the contact finger pushes a little over the least normal force; its u carries that push
            c = task.contact_finger(j)
            th = x[:, 3 + 4 * (c - 1)]
            push = task.min_normal_force_N + 0.5
            z = np.zeros((tau.size, 4))
            z[:, 2 * (c - 1)], z[:, 2 * (c - 1) + 1] = -push * np.cos(th), -push * np.sin(th)
            return x, z.copy(), z
        return fn

    return [phase_guess(j) for j in range(P)], T * np.arange(1, P)


def _interior(tau: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """A bound only strictly inside the phase: at the switches the landing/lift-off conditions hold,
    and an active bound there as well would make the active constraints linearly dependent."""
    return np.where((tau > 0) & (tau < 1), bound, -np.inf)


def build_problem(task: Task, options: PlannerOptions = PlannerOptions()) -> Problem:
    """The grasp-gait variational problem for `task` (paper §4), on the general planner."""
    if options.constraints not in CONSTRAINT_SETS:
        raise ValueError(f"unknown constraint set {options.constraints!r}; use one of {CONSTRAINT_SETS}")
    realistic = options.constraints == "realistic"
    R, Rc, alpha = task.disk_radius_m, task.contact_radius_m, task.workspace_half_angle_rad
    mu, fmin, clear = task.friction_coefficient * options.friction_margin, task.min_normal_force_N, task.clearance_m

    def dynamics(x, u, z):  # eqs. 17–18 with the contact force z the sticking contact determines
        return finger_disk_rhs(task, x, u, z)

    def energy(x, u, z):  # eq. 21
        return 0.5 * ca.sumsqr(u)

    ocp = Problem(STATE_NAMES, INPUT_NAMES, CONTACT_FORCE_NAMES, t_initial=0.0, t_final=task.duration_s,
                  min_phase_duration=MIN_PHASE_FRACTION * task.duration_s)
    guesses, switch_guess = _guess(task)
    for j, mode in enumerate(task.modes):
        c = task.contact_finger(j)
        fr = 3 - c
        ph = ocp.add_phase(mode, dynamics, energy, elements=options.elements)
        # The contact force is the one that keeps the contact finger sticking, r̈ = 0 and (R+ρ)θ̈ = Rφ̈
        # (its position and velocity levels are imposed where it lands); the free finger exerts none
        # (eq. 25). Derived rather than free, the forces cost the NLP no variables or equality rows.
        ph.set_outputs(lambda x, u, c=c: sticking_contact_force(task, x, u, c))
        if j > 0:  # the landing finger arrives at the rim with matched velocity: no impact (paper §4.1)
            ph.subject_to_start("landing_radius", lambda p, c=c: p[f"r{c}"] - Rc)
            ph.subject_to_start("landing_radial_speed", lambda p, c=c: p[f"r{c}_dot"])
            ph.subject_to_start("landing_sticking", lambda p, c=c: Rc * p[f"theta{c}_dot"] - R * p["phi_dot"])
        for i, axis in ((1, 0.0), (2, math.pi)):  # workspace cones, eq. 20
            ph.bound(f"theta{i}", axis - alpha, axis + alpha)
        if realistic:
            lifts = j < task.n_switches  # the contact finger lifts off at this phase's end
            f_lift = min(options.liftoff_normal_force_N, fmin)
            w = options.unload_fraction

            def cone(p, c=c, lifts=lifts):
                fn_, ft = normal_tangential(p[f"theta{c}"], p[f"F{c}x"], p[f"F{c}y"])
                lower = fmin
                if lifts and f_lift < fmin:  # unload toward lift-off
                    lower = f_lift + (fmin - f_lift) * ca.fmin(1, (1 - p.tau) / w)
                hold = options.contact_hold_factor * task.finger_mass_kg[c - 1] * p[f"r{c}"] * p[f"theta{c}_dot"] ** 2
                return ca.vertcat(lower - fn_, ft - mu * fn_, -ft - mu * fn_, hold - fn_)
            ph.subject_to_path("contact_force_cone", cone, kind="<=")
            # clear of the disk mid-phase; the bound and its slope vanish at the switches, where the
            # finger leaves or lands with zero radial speed
            ph.bound(f"r{fr}", lambda tau: _interior(tau, Rc + clear * (4 * tau * (1 - tau)) ** 2))
        else:
            ph.bound(f"r{fr}", lambda tau: _interior(tau, np.full_like(tau, Rc)))
        ph.set_guess(guesses[j])
    ocp.link_phases()
    x0 = np.array([0, 0, Rc, 0, 0, 0, Rc, math.pi, 0, 0], float)
    ocp.subject_to_initial(lambda x: x - x0, name="initial_state")
    # At the end the last phase's contact finger already sits on the rim with matched velocity (its
    # landing conditions and the sticking accelerations imply it), so only φ, φ̇ and the free finger's
    # landing remain; constraining the rest again would make the equalities linearly dependent.
    c_last = task.contact_finger(task.n_switches)
    f_last = 3 - c_last
    b = 2 + 4 * (f_last - 1)
    final_idx = [0, 1, b, b + 2, b + 3]
    xf = np.array([task.rotation_rad, 0, Rc, 0, 0], float)
    ocp.subject_to_final(lambda x: x[final_idx] - xf, name="final_state")
    ocp.set_switch_guess(switch_guess)
    return ocp


def to_plan(task: Task, res: OCPResult, options: PlannerOptions) -> GraspPlan:
    """Convert a solved (or failed) OCP result into a GraspPlan (knots in time order per phase)."""
    solver = dict(res.stats)
    solver["constraints"] = options.constraints
    return GraspPlan(status=res.status, message=res.message, task=task, switch_times=res.switch_times,
                     t=res.t, phase=res.phase, x=res.x, u=res.u, contact_force=res.z, cost=res.cost,
                     solver=solver, u_interpolation="linear", max_violation=res.max_violation)


def planning_task(task: Task, options: PlannerOptions) -> Task:
    """The task as planned: the paper's constraint set uses the paper's point fingers (r = R, ρ = 0)."""
    return task.replace(tip_radius_m=0.0) if options.constraints == "paper" else task


def plan_grasp_gait(task: Task = Task(), options: PlannerOptions = PlannerOptions()) -> GraspPlan:
    """Plan the grasp gait for `task`.

    Raises:
        InfeasibleTaskError: the rotation is out of reach with task.n_switches switches.

    Returns:
        The plan; check `plan.ok` (the last iterate and the reason are kept on failure).
    """
    task = planning_task(task, options)
    check_reachable(task)
    nlp = build_problem(task, options).transcribe(options.transcription)
    res = nlp.solve(options.solver, dict(options.solver_options) or None)
    return to_plan(task, res, options)


def plan_fewest_switches(task: Task, options: PlannerOptions = PlannerOptions(),
                         progress: Callable[[str], None] | None = None) -> tuple[GraspPlan | None, list[str]]:
    """`--switches auto`: the plan with the fewest switches that makes the task feasible.

    Switch counts whose gait cannot geometrically reach the rotation are ruled out without solving;
    from the first reachable count on, each is solved until one succeeds.

    Returns:
        (plan or None, one line per switch count tried saying what happened).
    """
    from models.task import MAX_SWITCHES

    tried: list[str] = []
    say = progress or (lambda _m: None)
    planned = planning_task(task, options)
    for n in range(0, MAX_SWITCHES + 1):
        t = planned.replace(n_switches=n)
        reach = t.max_rotation_rad()
        if reach < t.rotation_rad * (1 - 1e-9):
            tried.append(f"{n} switches: out of reach (at most {math.degrees(reach):.1f}°)")
            say(tried[-1])
            continue
        plan = plan_grasp_gait(task.replace(n_switches=n), options)
        if plan.ok:
            tried.append(f"{n} switches: solved")
            say(tried[-1])
            return plan, tried
        tried.append(f"{n} switches: {plan.message}")
        say(tried[-1])
    return None, tried
