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

import dataclasses
import math
from typing import Callable

import casadi as ca
import numpy as np

from graspgait.models.state import (CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, NX, PHI,
                                    PHI_DOT, STATE_NAMES, normal_tangential, other, polar_to_world)
from graspgait.models.task import MAX_SWITCHES, Task
from graspgait.planner.dynamics import finger_disk_rhs, sticking_contact_force
from graspgait.planner.ocp import OCPResult, Problem, Status, Transcription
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
    """How to transcribe and solve, and the margins a soft-contact simulator needs. `elements` is per
    phase. The margins apply to the realistic constraint set only; each is derived in the README
    ("Physics beyond the paper") from the measurement named beside it."""

    transcription: str = Transcription.HERMITE_SIMPSON.value
    elements: int = DEFAULT_ELEMENTS
    solver: str = "ipopt"
    constraints: str = "realistic"
    solver_options: tuple = ()  # (key, value) pairs passed to the NLP solver
    # Actuator force noise the contact events must survive: white, σ = force_noise_fraction × the plan's
    # largest input magnitude, per simulator step (the robustness study's default). A contact whose
    # normal force stays above noise_sigmas·σ does not flicker (measured: README "lift-off"); the same
    # force floors a lift-off's unload, the outward pull that starts the departure, and the inward push
    # of a landing finger (so an early touch stays on).
    force_noise_fraction: float = 0.01
    noise_sigmas: float = 4.0
    # None: the floor is noise_sigmas × σ as above; a number fixes it, N.
    liftoff_normal_force_N: float | None = None
    # The normal force is unloaded from f_min to the floor over the last unload_fraction of a contact phase
    # (a loaded contact returns its stored force as an outward impulse ≈ F·timeconst at release).
    unload_fraction: float = 0.1
    # MuJoCo's contact keeps a tip that turns with the disk only while F_n exceeds about 5·m·r·θ̇² (its
    # contact acceleration omits the curvature term): the plan keeps F_n ≥ this factor × m·r·θ̇².
    contact_hold_factor: float = 8.0
    # Fraction of μ the plan may use: at the edge of its cone a soft friction contact creeps, and the tip
    # slides off the rim (seen as chatter in fast tasks).
    friction_margin: float = 0.6
    # Guarded landings (landing_speed_m_s > 0): over the last approach_window_s before a landing the free
    # finger moves with the rim tangentially (equal tangential acceleration) and pushes toward the axis
    # with at least the noise floor plus the contact hold, so a finger that touches early stays on and
    # hits radially; over the first departure_window_s after a lift-off it moves with the rim and is
    # pulled outward with at least the floor. Each window is resolved by window_elements short elements
    # (a constraint on the inputs at a single point would be met by a jump of u there).
    approach_window_s: float = 0.04
    departure_window_s: float = 0.02
    window_elements: int = 4
    # A finger that has just landed pushes with at least landing_push_s_inv × m × v_n over the departure
    # window (the other finger's), so the impact cannot rebound: at damping ratio 1 (the robustness
    # study's lowest) drop tests need 0.5 N at 3 mm/s with a 1 kg finger (≈ 170 s⁻¹ × m·v_n); 250 s⁻¹
    # keeps a 1.5× margin. 0 disables it.
    landing_push_s_inv: float = 250.0


PEAK_FORCE_RESOLVE_RTOL = 0.1
"""The noise floor is sized from the plan's largest input, known only after solving: the planner solves
with an estimate (f_min) and solves once more when the plan's peak input exceeds it by more than this
fraction (the floor then sits within 10 % of noise_sigmas·σ, i.e. at ≥ 3.6σ)."""


def contact_floor_N(task: Task, options: PlannerOptions, peak_input_N: float) -> float:
    """The least normal force of a loaded contact near a lift-off and of a landing finger's push, N:
    `options.liftoff_normal_force_N` if given, else noise_sigmas × force_noise_fraction × peak input."""
    if options.liftoff_normal_force_N is not None:
        return float(options.liftoff_normal_force_N)
    return float(options.noise_sigmas * options.force_noise_fraction * peak_input_N)


def _unload_profile(tau, fmin: float, floor: float, width: float, lifts: bool):
    """Lower bound on the contact finger's normal force at phase fraction tau (symbolic or numeric):
    max(f_min, floor) through the phase; before a lift-off it falls linearly over the last `width` of
    the phase to the noise floor, so the contact releases little stored force yet never flickers."""
    top = max(fmin, floor)
    if not lifts or floor >= top:
        return top
    return floor + (top - floor) * ca.fmin(1, (1 - tau) / width)


def _landing_conditions(task: Task, free_phase, contact_phase, finger: int, floor_N: float, hold_factor: float) -> None:
    """Constraints of `finger` landing at the switch between `free_phase` and `contact_phase`.

    v_n = task.landing_speed_m_s. With v_n = 0 (the paper's no-impact landing) the finger arrives on the
    rim with r = R + ρ, ṙ = 0 and sticking tangential velocity, imposed at the contact phase's start.
    With v_n > 0 (a guarded landing) it arrives with r = R + ρ and sticking tangential velocity, and at
    the free phase's end ṙ = −v_n (`_landing_approach`); the plastic radial impact (`impact_reset`)
    zeroes ṙ at the switch.
    """
    R, Rc, vn = task.disk_radius_m, task.contact_radius_m, task.landing_speed_m_s
    contact_phase.subject_to_start("landing_radius", lambda p: p[f"r{finger}"] - Rc)
    contact_phase.subject_to_start("landing_sticking", lambda p: Rc * p[f"theta{finger}_dot"] - R * p["phi_dot"])
    if vn == 0:
        contact_phase.subject_to_start("landing_radial_speed", lambda p: p[f"r{finger}_dot"])
        return
    free_phase.subject_to_end("landing_radial_speed", lambda p: p[f"r{finger}_dot"] + vn)


GRID_GROWTH = 2.0
"""Between a window's short elements and the phase's equal elements each element is at most this many
times its neighbour: the inputs bend where a window's constraints begin, and an element that is long
beside that bend carries its curvature into the exported (piecewise-linear) inputs."""


def _graded(h0: float, h: float, growth: float) -> list[float]:
    """Element lengths growing geometrically from h0 toward h (exclusive), e.g. 1, 2, 4 for (1, 6, 2)."""
    out = []
    while h0 * growth < h:
        h0 *= growth
        out.append(h0)
    return out


def _free_phase_grid(task: Task, options: PlannerOptions, j: int) -> np.ndarray | None:
    """Element boundaries (in the phase fraction) of phase j for a guarded-landing plan: window_elements
    short elements over the departure window at its start (after a lift-off, j > 0) and over the approach
    window at its end, elements growing by at most GRID_GROWTH from them, and `options.elements` equal
    elements in between; sized from the guessed phase duration (duration / phases). None (equal
    elements) for no-impact plans."""
    if task.landing_speed_m_s == 0 or options.constraints != "realistic":
        return None
    dur = task.duration_s / (task.n_switches + 1)
    m, n = options.window_elements, options.elements
    h_main = dur / n
    tail = [options.approach_window_s / m] * m
    tail = tail + _graded(tail[-1], h_main, GRID_GROWTH)
    head = []
    if j > 0:
        head = [options.departure_window_s / m] * m
        head = head + _graded(head[-1], h_main, GRID_GROWTH)
    rest = dur - sum(head) - sum(tail)
    if rest < 0.5 * dur:
        raise InfeasibleTaskError(f"phases of about {dur:g} s are too short for the {options.approach_window_s:g} s "
                                  f"approach and {options.departure_window_s:g} s departure windows; "
                                  f"lengthen the duration or use fewer switches")
    lengths = np.array(head + [rest / n] * n + tail[::-1])
    grid = np.concatenate([[0.0], np.cumsum(lengths) / dur])
    grid[-1] = 1.0
    return grid


def _guess_duration(task: Task) -> float:
    return task.duration_s / (task.n_switches + 1)


def landing_push_N(task: Task, options: PlannerOptions, finger: int) -> float:
    """The least normal force of `finger` just after a guarded landing, N (see PlannerOptions)."""
    return options.landing_push_s_inv * task.finger_mass_kg[finger - 1] * task.landing_speed_m_s


def _window_widths(task: Task, options: PlannerOptions, j: int) -> tuple[float, float]:
    """(departure, approach) window widths of phase j in its phase fraction (no departure in phase 0)."""
    dur = _guess_duration(task)
    return (options.departure_window_s / dur if j > 0 else 0.0), options.approach_window_s / dur


def _smoothstep(x):
    """0 for x <= 0, 1 for x >= 1, 3x² − 2x³ between (zero slope at both ends); numpy or CasADi."""
    if isinstance(x, (int, float, np.ndarray, np.generic)):
        x = np.clip(x, 0.0, 1.0)
    else:
        x = ca.fmin(ca.fmax(x, 0), 1)
    return x * x * (3 - 2 * x)


def _window_mask(lo: float, hi: float, closed_lo: bool, closed_hi: bool) -> Callable[[np.ndarray], np.ndarray]:
    eps = 1e-12
    return lambda tau: ((tau >= lo - eps) if closed_lo else (tau > lo + eps)) & \
        ((tau <= hi + eps) if closed_hi else (tau < hi - eps))


def _approach_window(task: Task, phase, finger: int, options: PlannerOptions, floor_N: float) -> None:
    """The guarded approach of `finger`, which lands at the end of `phase` (see PlannerOptions).

    Over the window the finger moves with the rim, (R+ρ)·θ̇ = R·φ̇ (a state constraint: the inputs stay
    continuous where it begins; at the landing itself the contact phase's start imposes it), and
    pushes toward the axis with min(floor + hold_factor·m·r·θ̇², m·v_n/(0.75·window)) weighted by w, a
    smooth step from 0 at the window's start to 1 over its first half (a push that began abruptly would
    need a jump of u).
    """
    R, Rc = task.disk_radius_m, task.contact_radius_m
    m = task.finger_mass_kg[finger - 1]
    width = options.approach_window_s / _guess_duration(task)

    # The push may not exceed what still lets the finger descend through the whole window: a push that
    # over 3/4 of the window (the smooth step's weight) changed ṙ by more than v_n would have it rise at
    # the window's start. Fast tasks (large θ̇, so a large hold) are capped there instead of infeasible.
    cap = m * task.landing_speed_m_s / (0.75 * options.approach_window_s)

    def guard(p):
        hold = options.contact_hold_factor * m * p[f"r{finger}"] * p[f"theta{finger}_dot"] ** 2
        w = _smoothstep(2 * (p.tau - (1 - width)) / width)
        room = max(cap - floor_N, 0.0)  # the hold, saturated smoothly at what the cap leaves
        return m * p.dot(f"r{finger}_dot") + (min(floor_N, cap) + hold * room / (hold + room + 1e-12)) * w
    phase.subject_to_path("landing_guard", guard, kind="<=", when=_window_mask(1 - width, 1.0, False, True))
    phase.subject_to_path("landing_with_rim", lambda p: Rc * p[f"theta{finger}_dot"] - R * p["phi_dot"],
                          when=_window_mask(1 - width, 1.0, True, False))


def _departure_window(task: Task, phase, finger: int, options: PlannerOptions, floor_N: float) -> None:
    """The departure of `finger`, which lifted off at the start of `phase` (see PlannerOptions): it moves
    with the rim over the window (at the lift-off itself continuity from the contact phase implies it)
    and is pulled outward with the floor weighted by a smooth step from 1 at the lift-off to 0 at the
    window's end."""
    R, Rc = task.disk_radius_m, task.contact_radius_m
    m = task.finger_mass_kg[finger - 1]
    width = options.departure_window_s / _guess_duration(task)

    def pull(p):
        w = _smoothstep(2 * (width - p.tau) / width)
        return floor_N * w - m * p.dot(f"r{finger}_dot")
    phase.subject_to_path("liftoff_departure", pull, kind="<=", when=_window_mask(0.0, width, True, False))
    phase.subject_to_path("liftoff_with_rim", lambda p: Rc * p[f"theta{finger}_dot"] - R * p["phi_dot"],
                          when=_window_mask(0.0, width, False, True))


def impact_reset(task: Task):
    """The reset map of the planner's switches: switch j lands finger task.contact_finger(j + 1) with a
    plastic radial impact, ṙ → 0. The impulse is radial, through the disk's axis: φ̇ and the tangential
    velocities are unchanged (they match at landing). Identity when landing_speed_m_s = 0."""
    if task.landing_speed_m_s == 0:
        return None

    def reset(j, x):
        col = FINGER[task.contact_finger(j + 1)].r_dot
        return ca.vertcat(*[0 if i == col else x[i] for i in range(NX)])
    return reset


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


def _interior(tau: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """A bound only strictly inside the phase: at the switches the landing/lift-off conditions hold,
    and an active bound there as well would make the active constraints linearly dependent."""
    return np.where((tau > 0) & (tau < 1), bound, -np.inf)


def build_problem(task: Task, options: PlannerOptions = PlannerOptions(), peak_input_N: float | None = None) -> Problem:
    """The grasp-gait variational problem for `task` (paper §4), on the general planner.

    Args:
        peak_input_N: the plan's largest input magnitude the noise floor is sized from (default: the
            task's f_min, the estimate `plan_grasp_gait` starts from).
    """
    if options.constraints not in CONSTRAINT_SETS:
        raise ValueError(f"unknown constraint set {options.constraints!r}; use one of {CONSTRAINT_SETS}")
    realistic = options.constraints == "realistic"
    if not realistic and task.landing_speed_m_s != 0:
        raise ValueError("the paper constraint set plans no-impact landings: use landing_speed_m_s = 0")
    R, Rc, alpha = task.disk_radius_m, task.contact_radius_m, task.workspace_half_angle_rad
    mu, fmin, clear = task.friction_coefficient * options.friction_margin, task.min_normal_force_N, task.clearance_m
    floor = contact_floor_N(task, options, fmin if peak_input_N is None else peak_input_N) if realistic else 0.0

    def dynamics(x, u, z):  # eqs. 17–18 with the contact force z the sticking contact determines
        return finger_disk_rhs(task, x, u, z)

    def energy(x, u, z):  # eq. 21
        return 0.5 * ca.sumsqr(u)

    ocp = Problem(STATE_NAMES, INPUT_NAMES, CONTACT_FORCE_NAMES, t_initial=0.0, t_final=task.duration_s,
                  min_phase_duration=MIN_PHASE_FRACTION * task.duration_s)
    guesses, switch_guess = _guess(task)
    phases = []
    for j, mode in enumerate(task.modes):
        c = task.contact_finger(j)
        fr = other(c)
        grid = _free_phase_grid(task, options, j)
        ph = ocp.add_phase(mode, dynamics, energy, elements=options.elements, grid=grid)
        phases.append(ph)
        # The contact force is the one that keeps the contact finger sticking, r̈ = 0 and (R+ρ)θ̈ = Rφ̈
        # (its position and velocity levels are imposed where it lands); the free finger exerts none
        # (eq. 25). Derived rather than free, the forces cost the NLP no variables or equality rows.
        ph.set_outputs(lambda x, u, c=c: sticking_contact_force(task, x, u, c))
        if j > 0:  # finger c lands at this switch
            _landing_conditions(task, phases[j - 1], ph, c, floor, options.contact_hold_factor)
        for i in FINGERS:  # workspace cones, eq. 20
            ph.bound(f"theta{i}", CONE_AXIS_RAD[i] - alpha, CONE_AXIS_RAD[i] + alpha)
        if realistic:
            lifts = j < task.n_switches  # the contact finger lifts off at this phase's end
            w = options.unload_fraction
            push = landing_push_N(task, options, c) if (j > 0 and grid is not None) else 0.0
            push_width = _window_widths(task, options, j)[0] if push > 0 else 1.0

            def cone(p, c=c, lifts=lifts, push=push, push_width=push_width):
                fn_, ft = normal_tangential(p[f"theta{c}"], p[f"F{c}x"], p[f"F{c}y"])
                lower = _unload_profile(p.tau, fmin, floor, w, lifts)
                if push > 0:  # just landed: press hard enough that the impact cannot rebound
                    lower = ca.fmax(lower, push * _smoothstep(2 * (push_width - p.tau) / push_width))
                hold = options.contact_hold_factor * task.finger_mass_kg[c - 1] * p[f"r{c}"] * p[f"theta{c}_dot"] ** 2
                return ca.vertcat(lower - fn_, ft - mu * fn_, -ft - mu * fn_, hold - fn_)
            ph.subject_to_path("contact_force_cone", cone, kind="<=")
            if grid is not None:  # guarded landing at this phase's end, departure at its start
                _approach_window(task, ph, fr, options, floor)
                if j > 0:
                    _departure_window(task, ph, fr, options, floor)
            # clear of the disk mid-phase; the bound and its slope vanish at the switches (with guarded
            # landings: at the edges of the approach and departure windows, where the windows' own
            # constraints shape the path near the rim)
            lo, hi = _window_widths(task, options, j) if grid is not None else (0.0, 0.0)

            def clearance(tau, lo=lo, hi=hi):
                s = np.clip((tau - lo) / (1 - lo - hi), 0.0, 1.0)
                return _interior(tau, Rc + clear * (4 * s * (1 - s)) ** 2)
            ph.bound(f"r{fr}", clearance)
        else:
            ph.bound(f"r{fr}", lambda tau: _interior(tau, np.full_like(tau, Rc)))
        ph.set_guess(guesses[j])
    ocp.link_phases(impact_reset(task))
    x0 = initial_state(task)
    ocp.subject_to_initial(lambda x: x - x0, name="initial_state")
    # At the end the last phase's contact finger already sits on the rim with matched velocity (its
    # landing conditions and the sticking accelerations imply it), so only φ, φ̇ and the free finger's
    # landing remain; constraining the rest again would make the equalities linearly dependent. The
    # free finger lands at the end like at a switch: ṙ = −v_n, pushed toward the axis when v_n > 0.
    last_free = other(task.contact_finger(task.n_switches))
    f_last = FINGER[last_free]
    final_idx = [PHI, PHI_DOT, f_last.r, f_last.r_dot, f_last.theta_dot]
    xf = np.array([task.rotation_rad, 0, Rc, -task.landing_speed_m_s, 0], float)
    ocp.subject_to_final(lambda x: x[final_idx] - xf, name="final_state")
    ocp.set_switch_guess(switch_guess)
    return ocp


def to_plan(task: Task, res: OCPResult, options: PlannerOptions) -> Plan:
    """Convert a solved (or failed) OCP result into a Plan (knots in time order per phase)."""
    solver = dict(res.stats)
    solver["constraints"] = options.constraints
    return Plan(status=res.status, message=res.message, task=task, switch_times=res.switch_times,
                t=res.t, phase=res.phase, x=res.x, u=res.u, contact_force=res.z, cost=res.cost,
                solver=solver, u_interpolation="linear", max_violation=res.max_violation)


def planning_task(task: Task, options: PlannerOptions) -> Task:
    """The task as planned: the paper's constraint set uses the paper's point fingers (r = R, ρ = 0) and
    its no-impact landings (landing_speed_m_s = 0)."""
    return task.replace(tip_radius_m=0.0, landing_speed_m_s=0.0) if options.constraints == "paper" else task


def _solver_options(options: PlannerOptions) -> dict:
    base = dict(AUGLAG_OPTIONS) if options.solver == "auglag" else {}
    base.update(dict(options.solver_options))
    return base


def peak_input_N(u: np.ndarray) -> float:
    """The largest input magnitude of a plan, max |u| over every knot and input column, N (the force
    noise of the robustness study is a fraction of it)."""
    return float(np.max(np.abs(u))) if np.size(u) else 0.0


def _solve(task: Task, options: PlannerOptions, peak: float) -> OCPResult:
    nlp = build_problem(task, options, peak_input_N=peak).transcribe(options.transcription)
    return nlp.solve(options.solver, _solver_options(options) or None)


def plan_grasp_gait(task: Task = Task(), options: PlannerOptions = PlannerOptions()) -> Plan:
    """Plan the grasp gait for `task` with exactly task.n_switches switches.

    The noise floor of the contact events (`contact_floor_N`) is sized from the plan's peak input: the
    first solve assumes f_min; if the plan's peak input exceeds it by more than PEAK_FORCE_RESOLVE_RTOL
    the task is solved once more with the floor of that peak. `plan.solver` records the floor used
    (`contact_floor_N`) and the peak it was sized from (`floor_peak_input_N`).

    Raises:
        InfeasibleTaskError: the rotation is out of reach with task.n_switches switches.

    Returns:
        The plan; check `plan.ok` (the last iterate and the reason are kept on failure).
    """
    task = planning_task(task, options)
    check_reachable(task)
    peak = task.min_normal_force_N
    res = _solve(task, options, peak)
    sized = options.constraints == "realistic" and options.liftoff_normal_force_N is None
    if sized and res.status is Status.SOLVED and peak_input_N(res.u) > peak * (1 + PEAK_FORCE_RESOLVE_RTOL):
        peak = peak_input_N(res.u)
        res = _solve(task, options, peak)
    plan_ = to_plan(task, res, options)
    floor = contact_floor_N(task, options, peak) if options.constraints == "realistic" else 0.0
    return dataclasses.replace(plan_, solver=dict(plan_.solver, contact_floor_N=floor, floor_peak_input_N=peak))


def plan(task: Task = Task(), options: PlannerOptions | None = None, *, switches: int | str | None = None,
         progress: Callable[[str], None] | None = None) -> Plan:
    """Plan a grasp gait for `task`: the library's planning entry point.

    Args:
        task: the physical task.
        options: transcription, grid, solver and margins (default `PlannerOptions()`).
        switches: None for task.n_switches; an integer count; or "auto" for the fewest switches that
            give a plan. "auto" rules out counts whose gait cannot reach the rotation without solving,
            then solves from the first reachable count on, at most AUTO_EXTRA_COUNTS more after it.
        progress: called with one line per switch count tried ("auto") — library code does not print.

    Raises:
        InfeasibleTaskError: the rotation is out of reach (with the given count, or with any count).

    Returns:
        The plan; check `plan.ok`. On failure it keeps the last iterate and `plan.message` says why.
        With "auto", `plan.solver["switches_tried"]` lists what each count gave.
    """
    options = options or PlannerOptions()
    if switches is None:
        return plan_grasp_gait(task, options)
    if switches != "auto":
        if isinstance(switches, bool) or not isinstance(switches, int):
            raise ValueError(f"switches must be an integer >= 0, 'auto' or None, got {switches!r}")
        return plan_grasp_gait(task.replace(n_switches=switches), options)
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
        result = plan_grasp_gait(task.replace(n_switches=n), options)
        tried.append(f"{n} switches: {'solved' if result.ok else result.message}")
        say(tried[-1])
        if result.ok:
            break
    solver = dict(result.solver, switches_tried=tried)
    message = result.message if result.ok else "no switch count gave a plan: " + "; ".join(tried)
    return dataclasses.replace(result, solver=solver, message=message)
