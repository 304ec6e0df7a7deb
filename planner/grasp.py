"""The two-finger grasp gait of paper §4 (eqs. 17–25) built on the general planner.

Phase j is mode D1 (finger 2 holds the disk, finger 1 is free) for even j and D2 for odd j. In every
phase the dynamics are eqs. 17–18 with the contact forces F as the phase's algebraic outputs: the
contact finger's force is the one that holds r̈ = 0 and (R + ρ)·θ̈ = R·φ̈ (sticking), the free finger's
is zero (eq. 25). r = R + ρ and (R + ρ)·θ̇ = R·φ̇ are imposed where the finger lands (phase start); both
transcriptions integrate the zero second derivatives exactly, so the contact never drifts and no
constraint is imposed twice.

Landings: with task.landing_speed_m_s = 0 the paper's no-impact landing (the free finger arrives with
matched velocity, ṙ = 0). With v_n > 0 a *guarded landing*: the finger arrives with ṙ = −v_n and a
plastic radial impact (a reset map of the planner, `impact_reset`) zeroes ṙ at the switch; the impulse
is radial, through the disk's axis, so the disk gets no torque and the tangential velocities match.
Approach and departure windows around each event are resolved by short elements (`phase_grid`).

Constraint sets:
    realistic (default): normal force ≥ f_min (unloaded to a noise floor before a lift-off, pressed after
        a guarded landing), friction cone |F_t| ≤ margin·μ F_n, the free finger at least
        clearance·(4s(1−s))² above the disk between its windows (zero, with zero slope, at their
        edges), guarded approach and departure windows, workspace cones.
    paper: the paper's own set: bilateral contact without friction limit, the free finger outside the
        disk (r ≥ R + ρ), workspace cones.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from typing import Callable

import casadi as ca
import numpy as np

from graspgait.models.dynamics import finger_disk_rhs, landing_push_N, sticking_contact_force
from graspgait.models.limits import check_planner_size, max_elements_per_phase
from graspgait.models.literals import plural
from graspgait.models.limits import check_force_scale as _check_force_scale
from graspgait.models.sim_settings import CONTACT_DAMPRATIO, CONTACT_TIMECONST_S
from graspgait.models.state import (CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, NX, PHI,
                                    PHI_DOT, STATE_NAMES, normal_tangential, other, polar_to_cartesian, polar_to_world)
from graspgait.models.task import MAX_SWITCHES, Task
from graspgait.planner import reuse
from graspgait.planner.options import CONSTRAINT_SETS, PlannerOptions, PlannerRecord
from graspgait.planner.integrate import integrate_converged, integrate_inputs
from graspgait.planner.planfile import Plan
from graspgait.planner.problem import OCPResult, ParametricGrid, Problem
from graspgait.planner.status import InfeasibleTaskError, Status, Transcription
from graspgait.planner.transcription import HS_EXPORT_REFINE

log = logging.getLogger(__name__)

AUTO_EXTRA_COUNTS = 2  # switches="auto": after the first reachable count fails, try at most this many more
AUGLAG_OPTIONS = {"rho0": 1e3, "max_newton": 200, "max_newton_total": 3000}
"""The grasp gait's first penalty and Newton budget for the augmented Lagrangian. A firm first penalty
keeps the first sub-problems from trading feasibility for cost, so the solve reaches IPOPT's plan in far
fewer Newton steps than ALGENCAN's default rule (docs/performance.md, "The augmented Lagrangian")."""
IPOPT_OPTIONS = {"ipopt.corrector_type": "affine"}
"""The grasp gait's IPOPT settings beyond the general planner's (`solvers.IPOPT_DEFAULTS`), chosen by
measurement (docs/performance.md, "The affine corrector"): the affine (Mehrotra) corrector, one more
back-solve per iteration for fewer iterations, the same plans. It is not the general planner's default:
on the analytic two-phase problem of the tests, whose phases may shrink to nothing, it converges to the
worse optimum with an empty second phase; the grasp gait's phases last at least MIN_PHASE_FRACTION of
the duration."""
LINEAR_SOLVER_OPTIONS = {"ipopt.mumps_pivot_order": 6, "ipopt.mumps_mem_percent": 100}
"""MUMPS inside IPOPT for the grasp gait, chosen by measurement (docs/performance.md): the QAMD ordering
(ICNTL(7) = 6), faster than IPOPT's automatic choice on this NLP; a working space 100 % above MUMPS's own
estimate (IPOPT's default is 1000 %), which changes no arithmetic, only the fresh memory each
factorisation touches (IPOPT doubles it and factorises again should it not suffice)."""
MIN_PHASE_FRACTION = 0.02  # each phase lasts at least this fraction of the duration

TASK_PARAMETERS = ("disk_radius_m", "disk_inertia_kgm2", "finger1_mass_kg", "finger2_mass_kg", "tip_radius_m",
                   "workspace_half_angle_rad", "friction_coefficient", "min_normal_force_N", "rotation_rad",
                   "duration_s", "clearance_m", "landing_speed_m_s")
"""Task constants the NLP takes as parameters (finger_mass_kg as one parameter per finger). With guarded
landings the grid moves with duration_s (`phase_grid_parametric`); how many elements grade from the
windows to the equal ones is structure, so durations share an NLP in bands of about 2× (`structure_key`)."""
MARGIN_PARAMETERS = ("unload_fraction", "contact_hold_factor", "friction_margin", "landing_push_s_inv")
"""PlannerOptions margins the NLP takes as parameters: changing them needs no new transcription."""
DERIVED_PARAMETERS = ("contact_floor_N",)
"""Parameters computed from the task, the options and the plan's peak input (`contact_floor_N`)."""
SENSITIVITY_FIELDS = ("duration_s", "rotation_rad", "disk_inertia_kgm2", "friction_coefficient",
                      "min_normal_force_N", "workspace_half_angle_rad")
"""Task fields whose cost sensitivity dJ/d(field) a plan records."""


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


def check_force_scale(task: Task, options: PlannerOptions) -> None:
    """Raise LimitError if the plan would need contact forces beyond what the solver resolves
    (`models.limits.check_force_scale`: the normal-force floor, or what turning the disk needs inside the
    friction cone the plan may use)."""
    limit = options.friction_margin * task.friction_coefficient if options.constraints == "realistic" else None
    _check_force_scale(task.min_normal_force_N, task.duration_s, task.disk_inertia_kgm2, task.rotation_rad,
                       task.disk_radius_m, limit)


def check_friction(task: Task, constraints: str) -> None:
    """Raise InfeasibleTaskError if the contact cannot turn the disk: the normal force acts through the
    disk's centre, so its torque is the tangential force's alone, which the realistic set bounds by
    μ·F_n (any μ > 0 suffices, with a large enough F_n)."""
    if constraints == "realistic" and task.friction_coefficient == 0.0 and task.rotation_rad != 0.0:
        raise InfeasibleTaskError("with friction coefficient 0 the fingers cannot turn the disk (their normal force "
                                  "acts through its centre, and the friction cone allows no tangential force): "
                                  "use --friction > 0, or --constraints paper (no friction limit)")


PEAK_FORCE_RESOLVE_RTOL = 0.1
"""The noise floor is sized from the plan's largest input, known only after solving: the planner solves
with an estimate (f_min) and solves once more when the plan's peak input exceeds it by more than this
fraction (the floor then sits within 10 % of noise_sigmas·σ, i.e. at ≥ 3.6σ)."""
GRID_GROWTH = 2.0
"""Between a window's short elements and the phase's equal elements each element is at most this many
times its neighbour: the inputs bend where a window's constraints begin, and an element that is long
beside that bend carries its curvature into the exported (piecewise-linear) inputs."""


def guarded(task: Task, options: PlannerOptions) -> bool:
    """Whether the plan lands its fingers with guarded landings (v_n > 0, realistic constraint set)."""
    return task.landing_speed_m_s > 0 and options.constraints == "realistic"


def contact_floor_N(task: Task, options: PlannerOptions, peak_input_N: float) -> float:
    """The least normal force of a loaded contact near a lift-off and of a landing finger's push, N:
    `options.liftoff_normal_force_N` if given, else noise_sigmas × force_noise_fraction × peak input."""
    if options.liftoff_normal_force_N is not None:
        return float(options.liftoff_normal_force_N)
    return float(options.noise_sigmas * options.force_noise_fraction * peak_input_N)


APPROACH_PUSH_FRACTION = 0.8
"""The approach window's push as a fraction of the most a descending finger allows, m·v_n/(0.75·window)
(`approach_push_N`). At that most the finger would have to be at rest at the window's start (the
planner then brings it down onto the rim before the window and bounces it off: a planned touch); at
0.8 it enters the window still descending at v_n/5. The push holds an early touch: 0.8 of the 40 ms
window's most is 26.7 s⁻¹·m·v_n, above what drop tests need at the default and at the common MuJoCo
settings (docs/physics.md, "Guarded landings"), and an early touch arrives slower than v_n (by the
push's own acceleration)."""


def approach_push_N(finger_mass_kg, landing_speed_m_s, approach_window_s):
    """The push of a free finger toward the axis over its approach window, N:
    APPROACH_PUSH_FRACTION × m·v_n/(0.75·window) (`_approach_window`); numbers or CasADi expressions."""
    return APPROACH_PUSH_FRACTION * finger_mass_kg * landing_speed_m_s / (0.75 * approach_window_s)


def peak_input_estimate_N(task: Task, options: PlannerOptions) -> float:
    """A lower bound of a plan's peak input, N, known before solving: f_min (a contact finger presses
    with at least it) and, with guarded landings, the landing push of each finger that lands at a switch
    (one that has just landed presses with at least it). The first solve sizes the contact floor from
    it (`plan_grasp_gait`)."""
    peak = task.min_normal_force_N
    if guarded(task, options):
        for j in range(1, task.n_switches + 1):
            m = task.finger_mass_kg[task.contact_finger(j) - 1]
            peak = max(peak, landing_push_N(options.landing_push_s_inv, m, task.landing_speed_m_s))
    return float(peak)


def peak_input_N(u: np.ndarray) -> float:
    """The largest input magnitude of a plan, max |u| over every knot and input column, N (the force
    noise of the robustness study is a fraction of it)."""
    return float(np.max(np.abs(u))) if np.size(u) else 0.0


def _graded(h0: float, h: float, growth: float) -> list[float]:
    """Element lengths growing geometrically from h0 toward h (exclusive), e.g. 2, 4 for (1, 6, 2)."""
    out = []
    while h0 * growth < h:
        h0 *= growth
        out.append(h0)
    return out


def _guess_duration(task: Task) -> float:
    """Each phase's guessed length, s: the windows are sized in the phase fraction from it."""
    return task.duration_s / (task.n_switches + 1)


def window_widths(task: Task, options: PlannerOptions, j: int) -> tuple[float, float]:
    """(departure, approach) window widths of phase j in its phase fraction (no departure in phase 0;
    (0, 0) without guarded landings)."""
    if not guarded(task, options):
        return 0.0, 0.0
    dur = _guess_duration(task)
    return (options.departure_window_s / dur if j > 0 else 0.0), options.approach_window_s / dur


def _window_elements(task: Task, options: PlannerOptions, j: int, n: int,
                     m: int | None = None) -> tuple[list[float], list[float], float]:
    """Phase j's element lengths, s, over its departure window and the grading after it (head), over its
    approach window and the grading before it (tail, from the landing backwards), and the time left
    for its n main elements, s; m elements per window (default `options.window_elements`)."""
    dur, m = _guess_duration(task), (options.window_elements if m is None else int(m))
    h_main = dur / n
    tail = [options.approach_window_s / m] * m
    tail = tail + _graded(tail[-1], h_main, GRID_GROWTH)
    head: list[float] = []
    if j > 0:
        head = [options.departure_window_s / m] * m
        head = head + _graded(head[-1], h_main, GRID_GROWTH)
    return head, tail, dur - sum(head) - sum(tail)


def phase_grid(task: Task, options: PlannerOptions, j: int, elements: int | None = None,
               windows: int | None = None) -> np.ndarray | None:
    """Element boundaries (in the phase fraction) of phase j: with guarded landings, `windows` (default
    `options.window_elements`) short elements over the departure window at its start (after a
    lift-off, j > 0) and over the approach window at its end, elements growing by at most GRID_GROWTH
    from them, and `elements` (default `options.elements`) equal elements in between, sized from the
    guessed phase duration. None (equal elements) otherwise.

    Raises:
        InfeasibleTaskError: the phases are too short for the windows.
    """
    if not guarded(task, options):
        return None
    dur = _guess_duration(task)
    n = options.elements if elements is None else int(elements)
    head, tail, rest = _window_elements(task, options, j, n, windows)
    if rest < 0.5 * dur:
        windows = options.approach_window_s + (options.departure_window_s if j > 0 else 0.0)
        most = max_elements_per_phase(task.n_switches + 1, options.transcription, options.solver)
        fits = lambda k: all(_window_elements(task, options, i, k)[2] >= 0.5 * dur for i in range(task.n_switches + 1))
        enough = next((k for k in range(n + 1, most + 1) if fits(k)), None) if windows < 0.5 * dur else None
        if enough is not None and elements is not None:  # a refined phase: the others keep their count
            enough = next((k for k in range(n + 1, most + 1)
                           if _window_elements(task, options, j, k, windows)[2] >= 0.5 * dur), None)
        if enough is not None:  # long enough phases, too few elements: the grading between them fills them
            raise InfeasibleTaskError(
                f"with {n} elements per phase the elements that grade from the guarded landings' windows to the "
                f"{dur / n:g} s main elements fill more than half of each {dur:g} s phase: use --elements {enough} "
                f"(or more), or plan no-impact landings (--landing-speed 0)")
        raise InfeasibleTaskError(f"phases of about {dur:g} s are too short for the {options.approach_window_s:g} s "
                                  f"approach and {options.departure_window_s:g} s departure windows of guarded "
                                  f"landings; lengthen the duration, use fewer switches, or plan no-impact landings "
                                  f"(--landing-speed 0)")
    lengths = np.array(head + [rest / n] * n + tail[::-1])
    grid = np.concatenate([[0.0], np.cumsum(lengths) / dur])
    grid[-1] = 1.0
    return grid


def phase_grid_parametric(task: Task, options: PlannerOptions, j: int, g, elements: int | None = None,
                          windows: int | None = None) -> ParametricGrid:
    """`phase_grid` as boundaries that move with the duration: a + b·g, with g = (N+1)/duration_s (the
    guessed phase length's inverse, a parameter expression). The windows' and the grading's elements
    are fixed in seconds (b·g), the equal elements share what is left (1/n − S/n·g, S the others' sum),
    so at any duration with the same grading counts the grid is that duration's `phase_grid`: one NLP
    serves every such duration (`structure_key`)."""
    n = options.elements if elements is None else int(elements)
    head, tail, _rest = _window_elements(task, options, j, n, windows)
    short = sum(head) + sum(tail)
    a = np.concatenate([[0.0], np.cumsum([0.0] * len(head) + [1.0 / n] * n + [0.0] * len(tail))])
    b = np.concatenate([[0.0], np.cumsum(head + [-short / n] * n + tail[::-1])])
    a[-1], b[-1] = 1.0, 0.0
    return ParametricGrid(a, b, g)


def _grid_counts(task: Task, options: PlannerOptions, j: int, elements: int, windows: int) -> tuple[int, int]:
    """(elements over phase j's departure window and its grading, over its approach window and its
    grading): with its equal elements' count, what decides the structure of its grid."""
    head, tail, _rest = _window_elements(task, options, j, elements, windows)
    return len(head), len(tail)


def _smoothstep(x):
    """0 for x <= 0, 1 for x >= 1, 3x² − 2x³ between (zero slope at both ends); numpy or CasADi."""
    if isinstance(x, (int, float, np.ndarray, np.generic)):
        x = np.clip(x, 0.0, 1.0)
    else:
        x = ca.fmin(ca.fmax(x, 0), 1)
    return x * x * (3 - 2 * x)


def _window_mask(lo: float, hi: float, closed_lo: bool, closed_hi: bool) -> Callable[[np.ndarray], np.ndarray]:
    """The points of a window [lo, hi] in the phase fraction (each end open or closed), as `when=`."""
    eps = 1e-12
    return lambda tau: ((tau >= lo - eps) if closed_lo else (tau > lo + eps)) & \
        ((tau <= hi + eps) if closed_hi else (tau < hi - eps))


def _rotation_split(task: Task) -> np.ndarray:
    """Guess of how much each phase turns the disk: proportional to what its contact finger can do."""
    cap = np.array([1.0] + [2.0] * task.n_switches)
    return task.rotation_rad * cap / cap.sum()


def initial_guess(task: Task):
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
        self.landing_speed_m_s = p["landing_speed_m_s"]

    @property
    def contact_radius_m(self):
        return self.disk_radius_m + self.tip_radius_m


def parameter_values(task: Task, options: PlannerOptions, peak_input: float | None = None) -> dict[str, float]:
    """The NLP parameters' values for a task and planner options (TASK_PARAMETERS, MARGIN_PARAMETERS,
    DERIVED_PARAMETERS); `peak_input` (N) sizes the contact floor (default: the task's f_min, the
    estimate the planner starts from)."""
    v = {name: getattr(task, name) for name in TASK_PARAMETERS if hasattr(task, name)}
    v["finger1_mass_kg"], v["finger2_mass_kg"] = task.finger_mass_kg
    v.update({name: getattr(options, name) for name in MARGIN_PARAMETERS})
    v["contact_floor_N"] = contact_floor_N(task, options, task.min_normal_force_N if peak_input is None else peak_input)
    return {name: float(v[name]) for name in TASK_PARAMETERS + MARGIN_PARAMETERS + DERIVED_PARAMETERS}


def impact_reset(task: Task, options: PlannerOptions):
    """The reset map of the planner's switches: switch j lands finger task.contact_finger(j + 1) with a
    plastic radial impact, ṙ → 0. The impulse is radial, through the disk's axis: φ̇ and the tangential
    velocities are unchanged (they match at landing). None (continuity) without guarded landings."""
    if not guarded(task, options):
        return None

    def reset(j, x):
        col = FINGER[task.contact_finger(j + 1)].r_dot
        return ca.vertcat(*[0 if i == col else x[i] for i in range(NX)])
    return reset


def build_problem(task: Task, options: PlannerOptions = PlannerOptions(),
                  elements: tuple[int, ...] | None = None, windows: tuple[int, ...] | None = None) -> Problem:
    """The grasp-gait variational problem for `task` (paper §4), on the general planner.

    Every task constant and margin is a parameter of the problem (set to `task`'s and `options`'
    values), so its transcription serves every task with the same structure (`structure_key`: switch
    count, grid, transcription, constraint set, landing kind). `elements` and `windows` give each
    phase's main elements and elements per window (default `options.elements` and
    `options.window_elements` in every phase; a refined mesh, `plan_grasp_gait`).

    Raises:
        InfeasibleTaskError: the phases are too short for the guarded landings' windows.
    """
    if options.constraints not in CONSTRAINT_SETS:
        raise ValueError(f"unknown constraint set {options.constraints!r}; use one of {CONSTRAINT_SETS}")
    realistic = options.constraints == "realistic"
    if not realistic and task.landing_speed_m_s != 0:
        raise ValueError("the paper constraint set plans no-impact landings: use landing_speed_m_s = 0")
    guard = guarded(task, options)
    values = parameter_values(task, options)
    ocp = Problem(STATE_NAMES, INPUT_NAMES, CONTACT_FORCE_NAMES, t_initial=0.0)
    prm = {name: ocp.parameter(name, v) for name, v in values.items()}
    st = _SymbolicTask(prm)
    ocp.t_final = st.duration_s
    ocp.min_phase_duration = MIN_PHASE_FRACTION * st.duration_s
    R, Rc, alpha = st.disk_radius_m, st.contact_radius_m, st.workspace_half_angle_rad
    mu, fmin, clear = st.friction_coefficient * prm["friction_margin"], st.min_normal_force_N, st.clearance_m
    vn, floor = st.landing_speed_m_s, prm["contact_floor_N"]

    def dynamics(x, u, z):  # eqs. 17–18 with the contact force z the sticking contact determines
        return finger_disk_rhs(st, x, u, z)

    def energy(x, u, z):  # eq. 21
        return 0.5 * ca.sumsqr(u)

    def hold(p, i):  # the normal force that keeps a tip turning with the disk in MuJoCo's contact
        return prm["contact_hold_factor"] * st.finger_mass_kg[i - 1] * p[f"r{i}"] * p[f"theta{i}_dot"] ** 2

    guesses, switch_guess = initial_guess(task)
    counts = phase_elements(task, options, elements)
    wins = phase_windows(task, options, windows)
    per_phase_s = (task.n_switches + 1) / st.duration_s  # the inverse guessed phase length, a parameter expression
    phases = []
    for j, mode in enumerate(task.modes):
        c = task.contact_finger(j)
        fr = other(c)
        # with guarded landings the windows' elements are fixed in seconds: the grid moves with the duration
        grid = phase_grid_parametric(task, options, j, per_phase_s, counts[j], wins[j]) if guard else None
        ph = ocp.add_phase(mode, dynamics, energy, elements=counts[j], grid=grid)
        phases.append(ph)
        # The contact force is the one that keeps the contact finger sticking, r̈ = 0 and (R+ρ)θ̈ = Rφ̈
        # (its position and velocity levels are imposed where it lands); the free finger exerts none
        # (eq. 25). Derived rather than free, the forces cost the NLP no variables or equality rows.
        ph.set_outputs(lambda x, u, c=c: sticking_contact_force(st, x, u, c))
        if j > 0:  # finger c lands at this switch: on the rim, with sticking tangential velocity
            ph.subject_to_start("landing_radius", lambda p, c=c: p[f"r{c}"] - Rc)
            ph.subject_to_start("landing_sticking", lambda p, c=c: Rc * p[f"theta{c}_dot"] - R * p["phi_dot"])
            if guard:  # arriving at -v_n; the reset map's plastic impact zeroes ṙ at the switch
                phases[j - 1].subject_to_end("landing_radial_speed", lambda p, c=c: p[f"r{c}_dot"] + vn)
            else:  # no impact (paper §4.1)
                ph.subject_to_start("landing_radial_speed", lambda p, c=c: p[f"r{c}_dot"])
        for i in FINGERS:  # workspace cones, eq. 20
            ph.bound(f"theta{i}", CONE_AXIS_RAD[i] - alpha, CONE_AXIS_RAD[i] + alpha)
        if realistic:
            lifts = j < task.n_switches  # the contact finger lifts off at this phase's end
            w = prm["unload_fraction"]
            dep_at, app_at = window_widths(task, options, j)  # at this task's duration: which points (structure)
            # the widths as the duration moves them (one NLP serves every duration of the same grid counts)
            dep = options.departure_window_s * per_phase_s if (guard and j > 0) else 0.0
            app = options.approach_window_s * per_phase_s if guard else 0.0
            push = landing_push_N(prm["landing_push_s_inv"], st.finger_mass_kg[c - 1], vn) if (guard and j > 0) else None

            def cone(p, c=c, lifts=lifts, push=push, dep=dep):
                fn_, ft = normal_tangential(p[f"theta{c}"], p[f"F{c}x"], p[f"F{c}y"])
                top = ca.fmax(fmin, floor)
                # unloaded before a lift-off to the noise floor over the last unload_fraction of the phase
                # (it releases little stored force yet never flickers)
                lower = floor + (top - floor) * ca.fmin(1, (1 - p.tau) / w) if lifts else top
                if push is not None:  # just landed: press hard enough that the impact cannot rebound
                    lower = ca.fmax(lower, push * _smoothstep(2 * (dep - p.tau) / dep))
                return ca.vertcat(lower - fn_, ft - mu * fn_, -ft - mu * fn_, hold(p, c) - fn_)
            ph.subject_to_path("contact_force_cone", cone, kind="<=")
            if guard:
                trap = Transcription(options.transcription) is Transcription.TRAPEZOID
                _approach_window(ph, fr, app_at, options.approach_window_s, st, trap)
                if j > 0:
                    _departure_window(ph, fr, dep_at, dep, st, floor, trap)
            # clear of the disk between the windows; the bound and its slope vanish at their edges (at
            # the switches without guarded landings), where the windows' own constraints shape the path
            # near the rim (so it is left out at the phase's ends)

            def clearance(tau, lo=dep, hi=app):
                if isinstance(tau, np.ndarray):  # numbers: a fixed grid (no windows)
                    sfrac = np.clip((tau - lo) / (1 - lo - hi), 0.0, 1.0)
                    return Rc + clear * ca.DM((4 * sfrac * (1 - sfrac)) ** 2)
                sfrac = ca.fmin(ca.fmax((tau - lo) / (1 - lo - hi), 0.0), 1.0)  # expressions of the duration
                return Rc + clear * (4 * sfrac * (1 - sfrac)) ** 2
            ph.bound(f"r{fr}", clearance, interior=True)
        else:
            ph.bound(f"r{fr}", Rc, interior=True)
        ph.set_guess(guesses[j])
    ocp.link_phases(impact_reset(task, options))
    x0 = ca.SX(ca.DM(initial_state(task)))
    for i in FINGERS:
        x0[FINGER[i].r] = Rc
    ocp.subject_to_initial(lambda p: p.x - x0, name="initial_state")
    # At the end the last phase's contact finger already sits on the rim with matched velocity (its
    # landing conditions and the sticking accelerations imply it), so only φ, φ̇ and the free finger's
    # landing remain; constraining the rest again would make the equalities linearly dependent. The
    # free finger lands at the end like at a switch (ṙ = −v_n; the hold after the plan absorbs it).
    f_last = FINGER[other(task.contact_finger(task.n_switches))]
    final_idx = [PHI, PHI_DOT, f_last.r, f_last.r_dot, f_last.theta_dot]
    xf = ca.vertcat(st.rotation_rad, 0, Rc, -vn if guard else 0, 0)
    ocp.subject_to_final(lambda p: p.x[final_idx] - xf, name="final_state")
    ocp.set_switch_guess(switch_guess)
    return ocp


def _with_rim(phase, name: str, finger: int, st: "_SymbolicTask", velocity_at, acceleration_at) -> None:
    """The free `finger` moves with the rim, (R+ρ)·θ̇ = R·φ̇, at the points `velocity_at` selects, and with
    the rim's tangential acceleration, (R+ρ)·θ̈ = R·φ̈, at the points `acceleration_at` selects (None:
    nowhere).

    The trapezoid imposes the velocities where a window begins and the accelerations over it: velocity
    rows at every knot would leave each element's two end accelerations free but for their sum (the
    rule integrates their mean), so a mismatch where the window begins rings on, alternating sign from
    knot to knot (the inputs zig-zag), and between the knots the finger slips hundreds of µm/s against
    the rim (measured: ±520 µm/s in a 46 ms window); equal accelerations at every knot give the same
    velocities at the knots without it."""
    R, Rc = st.disk_radius_m, st.contact_radius_m
    if velocity_at is not None:
        phase.subject_to_path(name, lambda p: Rc * p[f"theta{finger}_dot"] - R * p["phi_dot"], when=velocity_at)
    if acceleration_at is not None:
        phase.subject_to_path(f"{name}_acceleration", lambda p: Rc * p.dot(f"theta{finger}_dot") - R * p.dot("phi_dot"),
                              when=acceleration_at)


def _approach_window(phase, finger: int, width: float, window_s: float, st: "_SymbolicTask",
                     trapezoid: bool = False) -> None:
    """The guarded approach of `finger`, which lands at the end of `phase`, over its last `width` (phase
    fraction), `window_s` seconds as the grid was sized.

    Over the window the finger moves with the rim, (R+ρ)·θ̇ = R·φ̇ (a state constraint, so the inputs stay
    continuous where it begins; at the landing itself the contact phase's start imposes it), and pushes
    toward the axis with `approach_push_N` weighted by a smooth step from 0 `window_s` before the landing
    to 1 at half that (a push that began abruptly would need a jump of u). A push that over 3/4 of the
    window changed ṙ by v_n or more would have the finger rise at the window's start; 0.8 of that most
    (APPROACH_PUSH_FRACTION) is what holds an early touch: a finger that touches before its landing is
    pressed on by what it pushes with (docs/physics.md, "Guarded landings").
    """
    m = st.finger_mass_kg[finger - 1]
    push = approach_push_N(m, st.landing_speed_m_s, window_s)

    def guard(p):
        # the ramp counts seconds before the landing, not phase fraction: the window's fraction was sized
        # from the guessed phase length, and in a phase that turns out longer a fraction-based ramp
        # would change ṙ by more than v_n (the finger would have to rise where the window begins, and the
        # planner brought it down onto the rim before it to do so)
        w = _smoothstep(2 * (window_s - (1 - p.tau) * p.duration) / window_s)
        return m * p.dot(f"r{finger}_dot") + push * w
    phase.subject_to_path("landing_guard", guard, kind="<=", when=_window_mask(1 - width, 1.0, False, True))
    if trapezoid:  # velocities where the window begins, accelerations over it (`_with_rim`)
        _with_rim(phase, "landing_with_rim", finger, st, _window_mask(1 - width, 1 - width, True, True),
                  _window_mask(1 - width, 1.0, True, False))
    else:
        _with_rim(phase, "landing_with_rim", finger, st, _window_mask(1 - width, 1.0, True, False), None)


def _departure_window(phase, finger: int, width: float, width_of, st: "_SymbolicTask", floor,
                      trapezoid: bool = False) -> None:
    """The departure of `finger`, which lifted off at the start of `phase`, over its first `width` (the
    points it selects; `width_of`, the same width as an expression of the duration, shapes the pull): it
    moves with the rim (at the lift-off itself continuity from the contact phase implies it) and is
    pulled outward with the floor weighted by a smooth step from 1 at the lift-off to 0 at the window's
    end, so once the contact releases, force noise cannot press it back."""
    m = st.finger_mass_kg[finger - 1]

    def pull(p):
        w = _smoothstep(2 * (width_of - p.tau) / width_of)
        return floor * w - m * p.dot(f"r{finger}_dot")
    phase.subject_to_path("liftoff_departure", pull, kind="<=", when=_window_mask(0.0, width, True, False))
    if trapezoid:  # the velocities match at the lift-off (continuity); accelerations over the window
        _with_rim(phase, "liftoff_with_rim", finger, st, None, _window_mask(0.0, width, True, True))
    else:
        _with_rim(phase, "liftoff_with_rim", finger, st, _window_mask(0.0, width, False, True), None)


def phase_elements(task: Task, options: PlannerOptions, elements: tuple[int, ...] | None = None) -> tuple[int, ...]:
    """Each phase's main elements: `elements` as given, else `options.elements` in every phase."""
    if elements is None:
        return (options.elements,) * (task.n_switches + 1)
    if len(elements) != task.n_switches + 1:
        raise ValueError(f"{len(elements)} element counts for {task.n_switches + 1} phases")
    return tuple(int(n) for n in elements)


def phase_windows(task: Task, options: PlannerOptions, windows: tuple[int, ...] | None = None) -> tuple[int, ...]:
    """Each phase's elements per guarded window: `windows` as given, else `options.window_elements`."""
    if windows is None:
        return (options.window_elements,) * (task.n_switches + 1)
    if len(windows) != task.n_switches + 1:
        raise ValueError(f"{len(windows)} window element counts for {task.n_switches + 1} phases")
    return tuple(int(m) for m in windows)


def structure_key(task: Task, options: PlannerOptions, elements: tuple[int, ...] | None = None,
                  windows: tuple[int, ...] | None = None) -> tuple:
    """What decides the NLP's structure (the rest are parameter values): switch count, grid,
    transcription, constraint set, and the landing kind; with guarded landings the element counts of
    the windows and of the grading from them (the grid itself moves with the duration,
    `phase_grid_parametric`, so durations of the same counts share one NLP) and the window options.
    `elements`: each phase's main elements (a refined mesh; default `options.elements` in every
    phase) and `windows` its elements per window."""
    counts = phase_elements(task, options, elements)
    wins = phase_windows(task, options, windows)
    n = counts[0] if len(set(counts)) == 1 else counts  # equal counts: the key of `--elements n`
    key = (task.n_switches, n, Transcription(options.transcription).value, options.constraints,
           guarded(task, options))
    if guarded(task, options):
        # the grid moves with the duration (`phase_grid_parametric`): only its element counts are structure
        regions = tuple(_grid_counts(task, options, j, counts[j], wins[j]) for j in range(task.n_switches + 1))
        key += (regions, wins, options.approach_window_s, options.departure_window_s)
    return key


def transcribed(task: Task, options: PlannerOptions, progress: Callable[[str], None] | None = None,
                elements: tuple[int, ...] | None = None, windows: tuple[int, ...] | None = None,
                compile: bool | None = None):
    """(NLP for task's structure, whether it was reused in this process): one per structure
    (`structure_key`) and process, restored from the disk cache's snapshot where one is stored
    (`graspgait.planner.reuse`). `elements`, `windows`: each phase's main elements and elements per
    window (default `options.elements`, `options.window_elements`); `compile`: as `NLP`'s."""
    return reuse.transcribed(structure_key(task, options, elements, windows),
                             lambda: build_problem(task, options, elements, windows),
                             Transcription(options.transcription).value, progress, compile)


def clear_solver_cache() -> None:
    """Forget the transcribed NLPs and solvers of this process (the disk cache is kept)."""
    reuse.clear()


# --- the integration defect and its tolerance ------------------------------------------------------------
DEFECT_FRACTION = 0.1
"""The share of an execution threshold a plan's integration defect may use (docs/physics.md, "The
integration defect"). The defect is one of several errors an open-loop landing adds up: the replay's
own drift (open-loop growth) reaches 27 µm, 9 ms at 3 mm/s, at the 90th percentile of the moderate-growth
tasks, and the approach window's full-strength 20 ms are what holds an early touch. A tenth of the
50 ms landing threshold, 5 ms (15 µm at 3 mm/s), keeps drift plus defect (14 ms) inside those 20 ms."""
LANDING_TIMING_THRESHOLD_S = 0.050
"""report.json's landing_timing_error_max_ms (validate.metrics.THRESHOLDS; a test holds them equal)."""
FINAL_ANGLE_THRESHOLD_RAD = math.radians(0.05)
"""report.json's final_angle_error_deg (validate.metrics.THRESHOLDS; a test holds them equal)."""
SLIP_MATCH_S = CONTACT_TIMECONST_S * CONTACT_DAMPRATIO
"""How fast the simulator's soft contact takes up a touching finger's slip, s: its time constant times
its damping ratio (0.4 ms at the default settings); the holding finger's friction must deliver its share
of that impulse within it (`slip_tolerance_m_s`)."""
DEFECT_STEP_RTOL, DEFECT_STEP_ATOL = 0.01, 1e-9
"""The re-integration is converged when halving its step changes every state's largest defect by less
than 1 % or by less than 1e-9 (m, rad, m/s, rad/s)."""
REFINED_MESH_COMPILE: bool | None = False
"""Whether a refined mesh's NLP is compiled (None: as any NLP). Not: a refined mesh is a structure of
its own, rarely planned again, and compiling one took 15–20 s against a few seconds more to solve it
uncompiled (docs/performance.md, "Mesh refinement"); compiled and uncompiled give the same plan."""
REFINE_SAFETY = 1.2
"""A refined phase gets this many times the elements its defect's order of convergence predicts."""
REFINE_MAX_GROWTH = 4.0
"""A refinement multiplies a phase's elements by at most this (a prediction from a coarse mesh may be
far off its asymptotic order)."""
DEFECT_ORDER = {Transcription.TRAPEZOID: 2, Transcription.HERMITE_SIMPSON: 4}
"""The order in the element length h at which a phase's defect falls: the trapezoid's inputs are
consistent with its states to O(h²), Hermite–Simpson's to O(h⁴)."""


@functools.lru_cache(maxsize=128)
def phase_dynamics(task: Task, contact: int) -> ca.Function:
    """f(x, u) -> ẋ of a phase whose contact finger is `contact`: eqs. 17–18 with the sticking contact
    force of that finger and none of the free one's, as in the planner."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", len(INPUT_NAMES))
    F = sticking_contact_force(task, x, u, contact)
    return ca.Function("phase_dynamics", [x, u], [finger_disk_rhs(task, x, u, F)])


def defect_tolerance(task: Task, constraints: str) -> dict | None:
    """What execution tolerates of a plan's integration defect (docs/physics.md, "The integration
    defect"), or None for the paper's set (point fingers and bilateral contact without a friction
    limit: no simulator executes it as planned, and its landings have no clearance to time a touch by)
    and for no-impact landings without clearance (nothing then times the touch either).

    Every landing may move its touch by at most DEFECT_FRACTION of the landing timing threshold: a
    guarded landing (v_n > 0) descends at v_n, so |δr| <= v_n·shift, and its impact speed may be off by
    DEFECT_FRACTION of v_n; a no-impact landing's bound depends on its phase (`landing_ratio`). The
    slip a touch brings has its own bound per landing (`slip_tolerance_m_s`). The disk's angle defects,
    summed over the phases, may use DEFECT_FRACTION of the final-angle threshold."""
    vn = task.landing_speed_m_s
    if constraints == "paper" or (vn == 0 and task.clearance_m == 0):
        return None
    f = DEFECT_FRACTION
    tol = {"fraction": f, "landing_timing_threshold_s": LANDING_TIMING_THRESHOLD_S,
           "touch_shift_s": f * LANDING_TIMING_THRESHOLD_S, "final_angle_threshold_rad": FINAL_ANGLE_THRESHOLD_RAD,
           "angle_rad": f * FINAL_ANGLE_THRESHOLD_RAD}
    if vn > 0:
        tol["landing_radial_m"] = vn * tol["touch_shift_s"]
        tol["landing_radial_velocity_m_s"] = f * vn
    return tol


def slip_tolerance_m_s(task: Task, lander: int, hold_N: float, friction_margin: float) -> float:
    """The slip (tangential velocity against the rim, m/s) a landing finger may touch with while the
    other finger holds the disk with `hold_N` of normal force.

    The touch takes up the slip v_s with a tangential impulse; the rim's speed changes by
    v_s·m_l/(m_l + I/R² + m_h), and the holding finger must follow it, m_h·Δv, with the friction it has
    in reserve, (1 − friction_margin)·μ·hold_N (the plan uses at most friction_margin of μ), within the
    contact's SLIP_MATCH_S: v_s <= (1 − margin)·μ·hold_N·SLIP_MATCH_S·(m_l + I/R² + m_h)/(m_l·m_h).
    At a switch the holding finger is unloaded to its floor (0.030 N on the default task: 15 µm/s);
    at the plan's end it holds with f_min."""
    m_l, m_h = task.finger_mass_kg[lander - 1], task.finger_mass_kg[other(lander) - 1]
    disk = task.disk_inertia_kgm2 / task.disk_radius_m**2
    reserve = (1.0 - friction_margin) * task.friction_coefficient * hold_N
    return reserve * SLIP_MATCH_S * (m_l + disk + m_h) / (m_l * m_h)


def landing_ratio(task: Task, tol: dict, dr: float, drd: float, phase_s: float) -> tuple[float, float]:
    """(touch shift, s; its ratio to what the tolerance allows, > 1 exceeds it) of a landing whose
    finger ends its free phase of `phase_s` seconds δr = `dr` m and δṙ = `drd` m/s off the plan.

    Guarded (v_n > 0): the finger descends at v_n, so the touch moves by |δr|/v_n; the ratio is the
    larger of |δr| and |δṙ| against their tolerances. No impact (v_n = 0): the finger arrives with ṙ = 0
    along the clearance bound c·(4s(1−s))², which near the landing is a·τ² above the rim τ before it,
    a = 16c/T² (T the phase's length); displaced by δr with δṙ it reaches the rim τ* early, where
    a·τ*² = |δr| + |δṙ|·τ*. The ratio is (|δr| + |δṙ|·τ_lim)/(a·τ_lim²), τ_lim the touch shift allowed
    (0.36 µm at δṙ = 0 on the default task with --landing-speed 0)."""
    vn, lim = task.landing_speed_m_s, tol["touch_shift_s"]
    dr, drd = abs(dr), abs(drd)
    if vn > 0:
        return dr / vn, max(dr / tol["landing_radial_m"], drd / tol["landing_radial_velocity_m_s"])
    a = 16.0 * task.clearance_m / phase_s**2  # > 0: `defect_tolerance` gives none without clearance
    shift = (drd + math.sqrt(drd**2 + 4 * a * dr)) / (2 * a)
    return shift, (dr + drd * lim) / (a * lim**2)


def _finger_errors(xa: np.ndarray, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) distance between the fingers' tip positions and between their velocities of two state
    series (m, m/s)."""
    pa, va = polar_to_cartesian(xa)
    pb, vb = polar_to_cartesian(xb)
    return np.linalg.norm(pa - pb, axis=-1), np.linalg.norm(va - vb, axis=-1)


def _landed(task: Task, j: int, e: np.ndarray) -> np.ndarray:
    """The part of a state defect `e` at switch j that phase j carries on: the finger that lands there
    touches the rim and sticks to it (a plastic impact), so its radial position and velocity errors
    end there, and the slip it touches with is shared with the disk as the impact conserves the angular
    momentum of finger and disk about the axis: δφ̇⁺ = (m·Rc²·δθ̇ + I·δφ̇)/(m·Rc²·k + I), δθ̇⁺ = k·δφ̇⁺,
    k = R/Rc, Rc = R + ρ. Its angle error (where along the rim it landed), the disk's angle error and
    the lifting finger's errors carry on."""
    e = e.copy()
    lander = task.contact_finger(j)
    f = FINGER[lander]
    m, inertia, Rc = task.finger_mass_kg[lander - 1], task.disk_inertia_kgm2, task.contact_radius_m
    k = task.disk_radius_m / Rc
    e[PHI_DOT] = (m * Rc**2 * e[f.theta_dot] + inertia * e[PHI_DOT]) / (m * Rc**2 * k + inertia)
    e[f.r], e[f.r_dot], e[f.theta_dot] = 0.0, 0.0, k * e[PHI_DOT]
    return e


def integration_defect(plan: Plan, constraints: str | None = None) -> dict:
    """The plan's integration defect: its inputs (interpolated as `plan.u_interpolation` says) integrated
    through the task's dynamics phase by phase, from each phase's own start state, against its states.

    Per phase: the largest tip position and velocity defect of either finger and the disk's angle and
    rate defect. Per landing (the free finger at the end of each phase): its radial position and
    velocity defect at the switch (along the rim normal), along the rim, and its slip against the rim
    ((R+ρ)·δθ̇ − R·δφ̇); what the previous phase's own defect adds to them (`carried_*`: each phase
    integrated again from its start state plus the defect the previous one ended with, the landed
    finger's part of it absorbed by its contact, `_landed`: the landing finger lifted off with it); the
    touch shift their sums cause and the ratio to the tolerance (`landing_ratio`, `slip_tolerance_m_s`);
    the tolerance (`defect_tolerance`) and whether the plan meets it; and the largest angle defect with
    every earlier phase's carried on (`open_loop_angle_rad`: what the open-loop instability then makes
    of the defects, recorded, not bounded — no mesh removes that growth). The integrator is RK4 with its
    substeps doubled until halving the step changes the defect by < 1 % or < 1e-9
    (`graspgait.planner.integrate.integrate_converged`).
    """
    task = plan.task
    constraints = constraints or plan.planner.constraints
    tol = defect_tolerance(task, constraints)
    zoh = plan.u_interpolation == "zoh"
    bounds = np.concatenate([[0.0], np.asarray(plan.switch_times, float), [task.duration_s]])
    floor = float(plan.solver.get("contact_floor_N", 0.0))
    phases, landings = [], []
    substeps, halving, open_loop_angle, angle_sum = 0, 0.0, 0.0, 0.0
    carried = np.zeros(NX)  # the previous phase's own defect at its end, as the next one starts
    chain = np.zeros(NX)  # every earlier phase's, accumulated: the open-loop drift (recorded, not bounded)
    for j in range(task.n_switches + 1):
        m = np.asarray(plan.phase) == j
        t, x, u = np.asarray(plan.t, float)[m], np.asarray(plan.x, float)[m], np.asarray(plan.u, float)[m]

        def converged(fine, coarse, x=x):
            d = np.max(np.abs(fine - x), axis=0)
            ch = np.max(np.abs(fine - coarse), axis=0)
            return bool(np.all((ch <= DEFECT_STEP_RTOL * d) | (ch <= DEFECT_STEP_ATOL)))

        f = phase_dynamics(task, task.contact_finger(j))
        run = integrate_converged(f, t, x[0], u, converged, zoh)
        d = run.x - x
        if j > 0:
            carried, chain = _landed(task, j, carried), _landed(task, j, chain)
        chained = integrate_inputs(f, t, x[0] + carried, u, run.substeps, zoh) - x if np.any(carried) else d
        drift = integrate_inputs(f, t, x[0] + chain, u, run.substeps, zoh) - x if np.any(chain) else d
        dp, dv = _finger_errors(run.x, x)
        substeps = max(substeps, run.substeps)
        ch = run.change
        halving = max(halving, *(ch[FINGER[i].r] for i in FINGERS),
                      *(task.contact_radius_m * ch[FINGER[i].theta] for i in FINGERS), task.disk_radius_m * ch[PHI])
        angle = float(np.max(np.abs(d[:, PHI])))
        angle_sum += angle
        open_loop_angle = max(open_loop_angle, float(np.max(np.abs(drift[:, PHI]))))
        phases.append({"phase": j, "mode": task.modes[j], "max_position_m": float(dp.max()),
                       "max_velocity_m_s": float(dv.max()), "max_angle_rad": angle,
                       "max_angular_velocity_rad_s": float(np.max(np.abs(d[:, PHI_DOT])))})
        lander = other(task.contact_finger(j))
        fl = FINGER[lander]

        def slip(e, fl=fl):
            return float(task.contact_radius_m * e[fl.theta_dot] - task.disk_radius_m * e[PHI_DOT])
        own = (float(d[-1, fl.r]), float(d[-1, fl.r_dot]), slip(d[-1]))
        came = tuple(float(v) for v in np.subtract((chained[-1, fl.r], chained[-1, fl.r_dot], slip(chained[-1])), own))
        row = {"phase": j, "finger": lander, "time_s": float(t[-1]), "radial_m": own[0],
               "radial_velocity_m_s": own[1], "slip_m_s": own[2], "along_rim_m": float(x[-1, fl.r] * d[-1, fl.theta]),
               "carried_radial_m": came[0], "carried_radial_velocity_m_s": came[1], "carried_slip_m_s": came[2]}
        if tol is not None:
            hold = floor if j < task.n_switches else task.min_normal_force_N
            row["slip_tolerance_m_s"] = slip_tolerance_m_s(task, lander, hold, plan.planner.friction_margin)
            length = float(bounds[j + 1] - bounds[j])
            shift, ratio = landing_ratio(task, tol, own[0] + came[0], own[1] + came[1], length)
            row["touch_shift_s"] = shift
            row["ratio"] = max(ratio, abs(own[2] + came[2]) / row["slip_tolerance_m_s"])
            # each part's ratio alone, for refining where the defect arose (`refined_elements`)
            row["own_ratio"] = max(landing_ratio(task, tol, own[0], own[1], length)[1],
                                   abs(own[2]) / row["slip_tolerance_m_s"])
            row["carried_ratio"] = max(landing_ratio(task, tol, came[0], came[1], length)[1],
                                       abs(came[2]) / row["slip_tolerance_m_s"])
        landings.append(row)
        carried, chain = d[-1], drift[-1]
    within = None
    if tol is not None:
        within = bool(all(ld["ratio"] <= 1.0 for ld in landings) and angle_sum <= tol["angle_rad"])
    return {"method": "rk4", "substeps_per_interval": int(substeps), "step_halving_change_m": float(halving),
            "phases": phases, "landings": landings, "angle_sum_rad": float(angle_sum),
            "open_loop_angle_rad": open_loop_angle, "tolerance": tol, "within_tolerance": within}


def refined_elements(elements: tuple[int, ...], windows: tuple[int, ...], defect: dict, transcription: str,
                     most: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Each phase's (main elements, elements per window) for the next solve, refined where the defect
    is largest.

    A landing that exceeds its tolerance blames its own phase for its own defect and the phase before
    for what that one carried into it (the lift-off state of the landing finger, mostly), each against
    half the tolerance; an angle sum over its tolerance blames each phase for its own angle defect
    against an equal share. A blamed phase is refined evenly, h-refinement of all of its elements: its
    main elements and its elements per window each grow REFINE_SAFETY × ratio^(1/order) times (at most
    REFINE_MAX_GROWTH times, at least one more; main elements at most `most`), and the grading between
    them follows; the others keep theirs. Evenly, because the defect accumulates over a whole flight,
    and the windows too: there the inputs bend where the windows' constraints begin, and the largest
    local errors of a Hermite–Simpson plan sit in the elements around them (measured: refining only the
    main elements left a four-switch plan's defect where it was)."""
    tol = defect["tolerance"]
    P = len(elements)
    order = DEFECT_ORDER[Transcription(transcription)]
    blame = [0.0] * P
    for ld in defect["landings"]:
        if ld["ratio"] <= 1.0:
            continue
        j = ld["phase"]
        blame[j] = max(blame[j], 2 * ld["own_ratio"])
        if j > 0:
            blame[j - 1] = max(blame[j - 1], 2 * ld["carried_ratio"])
    if defect["angle_sum_rad"] > tol["angle_rad"]:
        for j, ph in enumerate(defect["phases"]):
            blame[j] = max(blame[j], P * ph["max_angle_rad"] / tol["angle_rad"])
    out, out_w = [], []
    for n, m, ratio in zip(elements, windows, blame):
        if ratio > 1.0:
            grow = min(REFINE_MAX_GROWTH, REFINE_SAFETY * ratio ** (1.0 / order))
            n = min(most, max(n + 1, math.ceil(n * grow)))
            m = max(m + 1, math.ceil(m * grow))
        out.append(int(n))
        out_w.append(int(m))
    return tuple(out), tuple(out_w)


def _defect_summary(defect: dict) -> str:
    """The landing that misses its tolerance the most, in words."""
    worst = max(defect["landings"], key=lambda ld: ld["ratio"])
    tol = defect["tolerance"]
    dr = worst["radial_m"] + worst["carried_radial_m"]
    drd = worst["radial_velocity_m_s"] + worst["carried_radial_velocity_m_s"]
    slip = worst["slip_m_s"] + worst["carried_slip_m_s"]
    text = (f"finger {worst['finger']}'s landing at {worst['time_s']:.3f} s is {dr * 1e6:+.3g} µm, "
            f"{drd * 1e6:+.3g} µm/s off the plan, touching {worst['touch_shift_s'] * 1e3:.3g} ms early or late "
            f"(tolerance {tol['touch_shift_s'] * 1e3:.3g} ms) with {slip * 1e6:+.3g} µm/s of slip (tolerance "
            f"{worst['slip_tolerance_m_s'] * 1e6:.3g} µm/s)")
    if defect["angle_sum_rad"] > tol["angle_rad"]:
        text += (f"; the disk's angle defects sum to {math.degrees(defect['angle_sum_rad']):.3g}° "
                 f"(tolerance {math.degrees(tol['angle_rad']):.3g}°)")
    return text


# solver statistics that say how this process got its solver, not how the plan was made: left out of
# plan.json so the same task gives the same file whether the kernels were compiled, loaded or neither
_PROCESS_STATS = ("assembly", "compiled", "kernel_cache", "nlp_reused", "nlp_restored")


def planner_record(options: PlannerOptions, task: Task | None = None, elements: tuple[int, ...] | None = None,
                   refinements: int = 0, windows: tuple[int, ...] | None = None) -> PlannerRecord:
    """Every planner choice that shaped a plan: plan.json's "planner" block; with `task`, the mesh it
    was solved on (each phase's main elements, elements per window and element boundaries)."""
    hs = Transcription(options.transcription) is Transcription.HERMITE_SIMPSON
    mesh = {}
    if task is not None:
        counts, wins = phase_elements(task, options, elements), phase_windows(task, options, windows)
        grids = [phase_grid(task, options, j, n, m) for j, (n, m) in enumerate(zip(counts, wins))]
        mesh = {"phase_elements": counts, "refinements": int(refinements),
                "phase_window_elements": wins if guarded(task, options) else (),
                "grid": tuple(tuple(float(b) for b in (np.linspace(0.0, 1.0, n + 1) if g is None else g))
                              for g, n in zip(grids, counts))}
    return PlannerRecord.from_options(
        options, solver_settings={str(k): v for k, v in _solver_options(options).items()},
        min_phase_fraction=MIN_PHASE_FRACTION, export_points_per_element=HS_EXPORT_REFINE if hs else 1, **mesh)


def to_plan(task: Task, res: OCPResult, options: PlannerOptions, elements: tuple[int, ...] | None = None,
            refinements: int = 0, windows: tuple[int, ...] | None = None) -> Plan:
    """Convert a solved (or failed) OCP result into a Plan (knots in time order per phase), solved on
    `elements` main elements and `windows` elements per window in each phase (default the options')
    after `refinements` refinements."""
    solver = {k: v for k, v in res.stats.items() if k not in _PROCESS_STATS}
    solver["constraints"] = options.constraints
    if res.worst and res.status is not Status.SOLVED:
        solver["worst_violation"] = dict(res.worst)
    sens = {f: res.sensitivity[f] for f in SENSITIVITY_FIELDS if f in res.sensitivity}
    return Plan(status=res.status, message=res.message, task=task, switch_times=res.switch_times,
                t=res.t, phase=res.phase, x=res.x, u=res.u, contact_force=res.z, cost=res.cost,
                solver=solver, u_interpolation="linear", max_violation=res.max_violation,
                sensitivity=sens, planner=planner_record(options, task, elements, refinements, windows))


def planning_task(task: Task, options: PlannerOptions) -> Task:
    """The task as planned: the paper's constraint set uses the paper's point fingers (r = R, ρ = 0) and
    its no-impact landings (landing_speed_m_s = 0)."""
    return task.replace(tip_radius_m=0.0, landing_speed_m_s=0.0) if options.constraints == "paper" else task


def _solver_options(options: PlannerOptions) -> dict:
    """The settings the grasp gait gives its solver: its defaults, then the user's `solver_options`."""
    base = dict(AUGLAG_OPTIONS) if options.solver == "auglag" else dict(IPOPT_OPTIONS)
    base.update(dict(options.solver_options))
    return base


def plan_grasp_gait(task: Task = Task(), options: PlannerOptions = PlannerOptions(), *,
                    progress: Callable[[str], None] | None = None) -> Plan:
    """Plan the grasp gait for `task` with exactly task.n_switches switches.

    The NLP of the task's structure (`structure_key`) is transcribed once per process and its solver
    reused; its compiled kernels come from the disk cache (`graspgait.planner.cache`), compiled on
    first use (`progress` is told).

    The noise floor of the contact events (`contact_floor_N`, an NLP parameter) is sized from the plan's
    peak input: the first solve assumes `peak_input_estimate_N` (a lower bound of it); if the plan's
    peak input exceeds that by more than PEAK_FORCE_RESOLVE_RTOL the task is solved once more, on the
    same NLP, with the floor of that peak.
    `plan.solver` records the floor used (`contact_floor_N`) and the peak it was sized from
    (`floor_peak_input_N`).

    The plan's integration defect is measured (`integration_defect`, `plan.defect`); while it exceeds
    its tolerance the mesh is refined where it is largest (`refined_elements`) and the task solved
    again, warm-started from the last solution interpolated onto the new mesh, at most
    `options.max_refinements` times. A plan that still exceeds it keeps status "solved" (its NLP was
    solved) and says so in its message and in `plan.defect["within_tolerance"]`. `plan.solver`
    records each solve (`solves`); `iterations` and `solve_time_s` are their sums.

    Raises:
        InfeasibleTaskError: the rotation is out of reach with task.n_switches switches, the friction
            coefficient is 0 (realistic set), or the phases are too short for the guarded landings' windows.
        LimitError: the grid would need more memory than the budget (models/limits.py).

    Returns:
        The plan; check `plan.ok` (the last iterate and the reason are kept on failure).
    """
    task = planning_task(task, options)
    check_reachable(task)
    check_friction(task, options.constraints)
    check_force_scale(task, options)
    grids = [phase_grid(task, options, j) for j in range(task.n_switches + 1)]  # InfeasibleTaskError first
    most = max(options.elements if g is None else g.size - 1 for g in grids)
    check_planner_size(most, task.n_switches + 1, options.transcription, options.solver)  # before building
    sized = options.constraints == "realistic" and options.liftoff_normal_force_N is None
    peak = peak_input_estimate_N(task, options)
    elements, windows = phase_elements(task, options), phase_windows(task, options)
    res, peak = _solve_on_mesh(task, options, elements, windows, peak, sized, None, progress)
    solves = [_solve_record(elements, windows, res)]
    p = _finish(task, options, res, peak, elements, windows, 0, solves)
    if not p.ok:
        return p
    defect = integration_defect(p, options.constraints)
    refinements = 0
    note = ""
    n_phases = task.n_switches + 1
    cap = max_elements_per_phase(n_phases, options.transcription, options.solver)
    while defect["within_tolerance"] is False:
        if refinements >= options.max_refinements:
            note = (f"; the integration defect exceeds its tolerance after {refinements} mesh refinement"
                    f"{'s' if refinements != 1 else ''} (the limit, max_refinements = {options.max_refinements}): "
                    f"{_defect_summary(defect)}")
            break
        finer, finer_w = refined_elements(elements, windows, defect, options.transcription,
                                          _most_main_elements(task, options, cap))
        if not guarded(task, options):
            finer_w = windows  # no windows to refine
        if finer == elements and finer_w == windows:
            note = (f"; the integration defect exceeds its tolerance and the mesh cannot be refined further "
                    f"within the memory budget: {_defect_summary(defect)}")
            break
        if progress is not None:
            progress(f"refining the mesh: {'/'.join(map(str, finer))} elements per phase (integration defect: "
                     f"{_defect_summary(defect)})")
        trial, trial_peak = _solve_on_mesh(task, options, finer, finer_w, peak, sized, res, progress)
        solves.append(_solve_record(finer, finer_w, trial))
        if trial.status is not Status.SOLVED:
            note = (f"; refining the mesh to {'/'.join(map(str, finer))} elements per phase failed ({trial.message}), "
                    f"so this is the plan of the last mesh, whose integration defect exceeds its tolerance: "
                    f"{_defect_summary(defect)}")
            break
        res, peak, elements, windows = trial, trial_peak, finer, finer_w
        refinements += 1
        p = _finish(task, options, res, peak, elements, windows, refinements, solves)
        defect = integration_defect(p, options.constraints)
    if refinements and defect["within_tolerance"]:
        note = (f"; the mesh was refined {refinements} time{'s' if refinements != 1 else ''} (to "
                f"{'/'.join(map(str, elements))} elements per phase) until the integration defect met its tolerance")
    return _finish(task, options, res, peak, elements, windows, refinements, solves, defect, note)


def _most_main_elements(task: Task, options: PlannerOptions, cap: int) -> int:
    """The most main elements a phase may have within the memory budget (`cap` elements in all)."""
    extra = 0
    if guarded(task, options):
        extra = max(phase_grid(task, options, j).size - 1 - options.elements for j in range(task.n_switches + 1))
    return max(options.elements, cap - extra)


def _solve_on_mesh(task: Task, options: PlannerOptions, elements: tuple[int, ...], windows: tuple[int, ...],
                   peak: float, sized: bool, warm: OCPResult | None, progress):
    """(result, the peak input its floor was sized from) of the task on a mesh of `elements` main
    elements and `windows` elements per window in each phase, from the task's own guess or warm from
    `warm` (a refined mesh: its NLP is solved uncompiled, REFINED_MESH_COMPILE); solved once more with
    the floor of its peak input where that exceeds `peak` by PEAK_FORCE_RESOLVE_RTOL."""
    nlp, reused = transcribed(task, options, progress, elements, windows,
                              compile=None if warm is None else REFINED_MESH_COMPILE)
    if warm is None:
        guesses, switch_guess = initial_guess(task)
    else:
        guesses, switch_guess = warm.phase_guesses(), warm.switch_times

    def solve(peak: float):
        pv = np.array(list(parameter_values(task, options, peak).values()))
        w0 = nlp.initial_guess(guesses, switch_guess, p=pv)
        settings = _solver_options(options)
        if options.solver == "ipopt":
            settings = {**LINEAR_SOLVER_OPTIONS, **settings}
        return nlp.solve(options.solver, settings or None, w0=w0, p=pv)

    res = solve(peak)
    if sized and res.status is Status.SOLVED and peak_input_N(res.u) > peak * (1 + PEAK_FORCE_RESOLVE_RTOL):
        first_s, first_it = res.stats["solve_time_s"], res.stats["iterations"]
        peak = peak_input_N(res.u)
        res = solve(peak)
        res.stats["solve_time_s"] += first_s  # both solves made the plan
        res.stats["iterations"] += first_it
    res.stats["build_time_s"] = 0.0 if reused else nlp.build_time_s
    res.stats["nlp_reused"] = reused
    return res, peak


def _solve_record(elements: tuple[int, ...], windows: tuple[int, ...], res: OCPResult) -> dict:
    return {"phase_elements": list(elements), "phase_window_elements": list(windows), "status": res.status.value,
            "iterations": res.stats["iterations"], "solve_time_s": res.stats["solve_time_s"]}


def _finish(task: Task, options: PlannerOptions, res: OCPResult, peak: float, elements: tuple[int, ...],
            windows: tuple[int, ...], refinements: int, solves: list[dict], defect: dict | None = None,
            note: str = "") -> Plan:
    """The plan of `res` with its solver record: the contact floor, and every solve that made it."""
    floor = contact_floor_N(task, options, peak) if options.constraints == "realistic" else 0.0
    res.stats["contact_floor_N"], res.stats["floor_peak_input_N"] = floor, peak
    p = to_plan(task, res, options, elements, refinements, windows)
    solver = dict(p.solver)
    if len(solves) > 1:
        solver["iterations"] = int(sum(s["iterations"] for s in solves))
        solver["solve_time_s"] = float(sum(s["solve_time_s"] for s in solves))
        solver["solves"] = [dict(s) for s in solves]
    return dataclasses.replace(p, solver=solver, message=p.message + note, defect=defect or {})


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
    check_friction(planned, options.constraints)  # no switch count helps
    first = planned.min_switches()
    if first is None:
        raise InfeasibleTaskError(
            f"no switch count up to {MAX_SWITCHES} can turn the disk {math.degrees(task.rotation_rad):g}° with "
            f"alpha = {math.degrees(task.workspace_half_angle_rad):g}°; widen alpha or turn less")
    for n in range(first):
        tried.append(f"{plural(n, 'switch', 'switches')}: out of reach (at most {math.degrees(planned.max_rotation_rad(n)):.1f}°)")
        say(tried[-1])
    result = None
    for n in range(first, min(first + AUTO_EXTRA_COUNTS, MAX_SWITCHES) + 1):
        try:
            candidate = plan_grasp_gait(task.replace(n_switches=n), options, progress=progress)
        except InfeasibleTaskError as e:  # e.g. phases too short for the landing windows
            tried.append(f"{plural(n, 'switch', 'switches')}: {e}")
            say(tried[-1])
            break  # more switches only make the phases shorter
        result = candidate
        tried.append(f"{plural(n, 'switch', 'switches')}: {'solved' if result.ok else result.message}")
        say(tried[-1])
        if result.ok:
            break
    if result is None:
        raise InfeasibleTaskError("no switch count gave a plan: " + "; ".join(tried))
    solver = dict(result.solver, switches_tried=tried)
    message = result.message if result.ok else "no switch count gave a plan: " + "; ".join(tried)
    return dataclasses.replace(result, solver=solver, message=message)
