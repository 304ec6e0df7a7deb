"""How a replay executes a plan: open loop (feedforward) or with a bench controller around it (tracking).

- feedforward: the plan's forces only — what validates a plan (`graspgait simulate`'s default).
- tracking: a controller at its own rate (1 kHz) on simulated sensors with noise and a delay inside
  the loop (`validate.bench`), one design for every task (`validate.tracking`): force control in
  contact, contact modes switched on sensed events with timeouts, guarded landings by a push from a
  hover height, the disk's own angle corrected through the holding finger, Kalman filters on the
  readings and a rim model estimated from the holding finger's radius.

The controller is designed for a bench *specification* (`BenchSpec`: its rate, expected and worst
delays, the sensors' noise, the model errors it must survive — the bench distribution's largest
magnitudes) with `Margins`; `design(plan, spec, margins)` derives its gains for a plan (the task's
masses, inertia and radius, the plan's largest force). Each derived number carries its one-line
reason below; docs/bench.md has the derivations. report.json's "control" block records the mode, the
specification, the margins and the derived gains (`Control.to_dict`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from graspgait.planner.planfile import Plan

CONTROL_MODES = ("feedforward", "tracking")
CROSSOVER_PER_BANDWIDTH = 2.058
"""A critically damped PD loop m·s² + 2mω·s + mω² crosses over (|L| = 1, L = (2ωs + ω²)/s²) at
2.058·ω: the frequency at which a delay τ costs 2.058·ω·τ of phase margin."""


class ControlError(ValueError):
    """An unknown control mode or an invalid specification or margin."""


@dataclasses.dataclass(frozen=True)
class BenchSpec:
    """The bench a tracking controller is designed for (what it is told, never a trial's draw): the
    bench distribution's expected delays and largest errors (`validate.perturb.BENCH`).

    Attributes:
        tick_s: the controller's period (its output is held between ticks).
        loop_delay_s, actuator_lag_s: the expected sensing-to-actuation delay and motor lag (the bench's
            means): estimates are predicted this far ahead, and the filters' input is the command issued
            that long ago.
        worst_delay_s: the largest delay + lag the loop must tolerate (2 ms + 1 ms).
        position_noise_m, velocity_noise_m_s, angle_noise_rad, rate_noise_rad_s, force_sensor_noise_N:
            the sensors' σ.
        force_noise_fraction: the motors' white force noise, σ / the plan's largest |u|, white at
            force_noise_rate_hz.
        friction_low_factor: the weakest friction, × the planned μ.
        inertia_rel_error, mass_rel_error: the largest relative error of the disk inertia, finger masses.
        disk_radius_rel_error, disk_offset_max_m: the disk's machining tolerances.
    """

    tick_s: float = 1e-3
    loop_delay_s: float = 1.5e-3
    actuator_lag_s: float = 0.5e-3
    worst_delay_s: float = 3e-3
    position_noise_m: float = 10e-6
    velocity_noise_m_s: float = 1e-3
    angle_noise_rad: float = math.radians(0.003)
    rate_noise_rad_s: float = math.radians(0.05)
    force_sensor_noise_N: float = 0.005
    force_noise_fraction: float = 0.03
    force_noise_rate_hz: float = 1e4
    friction_low_factor: float = 0.5
    inertia_rel_error: float = 0.2
    mass_rel_error: float = 0.1
    disk_radius_rel_error: float = 5e-5
    disk_offset_max_m: float = 0.1e-3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0):
                raise ControlError(f"bench specification {f.name} must be finite and >= 0, got {v!r}")
        if not (self.tick_s > 0 and self.worst_delay_s > 0 and 0 < self.friction_low_factor <= 1):
            raise ControlError("bench specification: tick_s and worst_delay_s must be > 0 and "
                               "friction_low_factor in (0, 1]")

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class Margins:
    """The controller's margins and schedule constants (docs/bench.md gives each its reason).

    Attributes (SI):
        friction_usage: the fraction of the weakest friction cone the holder lets itself use.
        floor_sigmas: the normal-force floor in σ of the motors' per-step noise.
        phase_margin_loss_rad: the phase the worst delay may cost a free finger's loop at crossover.
        angle_noise_budget_N: the tangential force jitter the disk-angle loop may inject.
        angle_bandwidth_max_rad_s: a ceiling on the disk-angle loop's bandwidth.
        unmodelled_force_N: the model error a finger's filter treats as white (the 10 % mass error of
            the ~0.5 N a holding finger carries).
        bias_time_s: the filters' bias states follow a model error within about this.
        finger_acc_max_m_s2, disk_acc_max_rad_s2: the largest planned accelerations (size the bias walks).
        hover_sigmas, hover_min_m: a free finger's hover height above the estimated rim, in σ of the rim
            model and the tip estimate, and its least value.
        hover_blend_m: the reference joins the hover height over this (a smooth max).
        land_accel_m_s2, land_accel_per_gap_s2, land_gap_sigmas: the landing push per kg — at least the
            first, and at least the second × the largest gap it may meet (the hover's 3σ + 2σ).
        push_lead_s: the latest the landing push may start before its aimed touch (it starts
            √(2h/a) before, a few ms).
        early_s: the landing finger aims its touch this long before the switch.
        landing_push_s: the landing push is held this long after the sensed touch.
        v_depart_m_s: a released finger rises to its hover height at this speed.
        liftoff_wait_s: the holder is released at most this long after the switch without a touch.
        press_N, press_ramp_s, press_lead_s: the holder's normal force while the other finger lands,
            its ramp, and how long before the landing push it is reached.
        release_ramp_s: after the sensed touch the holder returns to its floor over this, then is released.
        release_clear_sigmas, release_time_s, release_timeout_s: a release pulls until the touch is off
            and the tip is this many σ of position noise out (pull sized to get there in release_time_s),
            or the timeout.
        angle_blend_s, finger_blend_s: initial errors of the disk angle and of a free finger are joined
            by a smooth step over these.
        rim_samples_per_independent, rim_update_ticks: the holding finger's radius readings count as one
            independent sample per this many ticks; the rim model is refitted every this many ticks.
        approach_s, approach_position_ratio: over the last approach_s before the landing push the
            tangential position bandwidth is this fraction of the free finger's.
        touch_sigmas: the touch comparator's threshold in σ of the load cell's noise.
        touch_window_s: a touch counts as a landing within this before a planned one.
        handover_window_s: a switch is handled within this of its planned time.
    """

    friction_usage: float = 0.7
    floor_sigmas: float = 8.0
    phase_margin_loss_rad: float = math.radians(20.0)
    angle_noise_budget_N: float = 0.05
    angle_bandwidth_max_rad_s: float = 30.0
    unmodelled_force_N: float = 0.05
    bias_time_s: float = 0.05
    finger_acc_max_m_s2: float = 1.0
    disk_acc_max_rad_s2: float = 0.5
    hover_sigmas: float = 3.0
    hover_min_m: float = 20e-6
    hover_blend_m: float = 100e-6
    land_accel_m_s2: float = 6.0
    land_accel_per_gap_s2: float = 1.2e5
    land_gap_sigmas: float = 5.0
    push_lead_s: float = 0.02
    early_s: float = 0.005
    landing_push_s: float = 0.020
    v_depart_m_s: float = 0.003
    liftoff_wait_s: float = 0.005
    press_N: float = 4.0
    press_ramp_s: float = 0.010
    press_lead_s: float = 0.015
    release_ramp_s: float = 0.003
    release_clear_sigmas: float = 3.0
    release_time_s: float = 0.020
    release_timeout_s: float = 0.030
    angle_blend_s: float = 0.5
    finger_blend_s: float = 0.2
    rim_samples_per_independent: int = 10
    rim_update_ticks: int = 20
    approach_s: float = 0.04
    approach_position_ratio: float = 0.25
    touch_sigmas: float = 6.0
    touch_window_s: float = 0.25
    handover_window_s: float = 0.5

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v > 0):
                raise ControlError(f"margin {f.name} must be finite and > 0, got {v!r}")

    def to_dict(self) -> dict[str, float]:
        return {k: (int(v) if isinstance(v, int) else float(v)) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class Gains:
    """The controller's numbers derived for one plan (`design`; per finger: finger 1, finger 2).

    Attributes (SI):
        predict_s: estimates are predicted this far ahead, to when the command acts.
        free_bandwidth_rad_s, kp_N_per_m, kd_N_s_per_m: a free finger's PD loop, ω_f, m·ω_f², 2·m·ω_f.
        angle_bandwidth_rad_s: the disk-angle loop's ω_φ (through the holder, M_eff·R·(ω_φ²e + 2ω_φė)).
        effective_mass_kg: M_eff = m + I/R², what the holder moves tangentially.
        motor_noise_N: σ of the motors' per-step force noise (spec fraction × the plan's largest |u|).
        normal_force_floor_N: the least normal force in contact.
        release_pull_N: the outward pull of a release.
        finger_filter_gain, disk_filter_gain: the steady-state Kalman gains (3 × 2, row-major: position,
            rate, bias from the position and rate innovations).
        finger_filter_sigma_m, finger_filter_sigma_m_s, disk_filter_sigma_rad, disk_filter_sigma_rad_s:
            the filters' steady-state σ.
        finger_filter_accel_sigma_m_s2, disk_filter_accel_sigma_rad_s2: the white accelerations they
            assume.
        rim_prior_sigma_m: (radius error, centre offset per component) σ of the rim model's prior.
        rim_sample_weight_per_m2: the information one tick's radius reading adds.
        touch_threshold_N: the touch comparator's threshold.
    """

    predict_s: float
    free_bandwidth_rad_s: float
    kp_N_per_m: tuple[float, float]
    kd_N_s_per_m: tuple[float, float]
    angle_bandwidth_rad_s: float
    effective_mass_kg: tuple[float, float]
    motor_noise_N: float
    normal_force_floor_N: float
    release_pull_N: tuple[float, float]
    finger_filter_gain: tuple[float, ...]
    finger_filter_sigma_m: float
    finger_filter_sigma_m_s: float
    finger_filter_accel_sigma_m_s2: float
    disk_filter_gain: tuple[float, ...]
    disk_filter_sigma_rad: float
    disk_filter_sigma_rad_s: float
    disk_filter_accel_sigma_rad_s2: float
    rim_prior_sigma_m: tuple[float, float]
    rim_sample_weight_per_m2: float
    touch_threshold_N: float

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else float(v)) for k, v in dataclasses.asdict(self).items()}


def steady_kalman(T: float, sigma_a: float, sigma_b: float, sigma_p: float, sigma_v: float,
                  iters: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state gain K (3×2) and covariance P of a Kalman filter on x = [position, rate, bias] over a
    tick T: the bias an unmodelled acceleration (random walk, σ_b per tick), white acceleration σ_a,
    position and rate measured (σ_p, σ_v). Riccati iteration (no scipy)."""
    A = np.array([[1.0, T, 0.5 * T * T], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    G = np.array([[T * T / 2], [T], [0.0]])
    Q = sigma_a**2 * (G @ G.T) + np.diag([0.0, 0.0, sigma_b**2])
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    Rm = np.diag([max(sigma_p, 1e-12) ** 2, max(sigma_v, 1e-12) ** 2])
    P = np.diag([sigma_p**2 + 1e-24, sigma_v**2 + 1e-24, sigma_b**2 * 100 + 1e-24])
    K = np.zeros((3, 2))
    eye = np.eye(3)
    for _ in range(iters):
        Pp = A @ P @ A.T + Q
        K_new = Pp @ H.T @ np.linalg.inv(H @ Pp @ H.T + Rm)
        P = (eye - K_new @ H) @ Pp
        if np.array_equal(K_new, K):  # converged to the last bit
            break
        K = K_new
    return K, P


SENSOR_FLOOR_M = 1e-6
"""A position σ below this (a noiseless nominal model) sizes the release and the rim weight as 1 µm:
the numbers stay finite and a few µm of clearance is still a clearance."""


def design(plan: Plan, spec: BenchSpec, margins: Margins) -> Gains:
    """The controller's gains for `plan` on the bench `spec` with `margins` (module docstring)."""
    task = plan.task
    T = spec.tick_s
    R = task.disk_radius_m
    m = task.finger_mass_kg
    I = task.disk_inertia_kgm2
    # white per simulator step at σ_F; a tick averages force_noise_rate·T of them
    sigma_F = spec.force_noise_fraction * float(np.max(np.abs(plan.u)))
    n_avg = max(1.0, spec.force_noise_rate_hz * T)
    # the floor: far above the noise the contact sees, so the unload never chatters
    floor = margins.floor_sigmas * sigma_F
    # the worst delay + lag may cost ≤ phase_margin_loss at the ζ = 1 crossover 2.058·ω
    w_f = margins.phase_margin_loss_rad / (CROSSOVER_PER_BANDWIDTH * spec.worst_delay_s)
    sp = max(spec.position_noise_m, SENSOR_FLOOR_M)
    # decisive: the pull clears release_clear_sigmas·σ_p within release_time_s and dominates the floor
    pull = tuple(max(mi * 2 * margins.release_clear_sigmas * sp / margins.release_time_s**2, 2 * floor) for mi in m)
    # the finger filter: input (command in effect − load cell)/m; white: motor noise over a tick, the
    # unmodelled force, the load cell; bias walk: the mass error of the largest planned acceleration
    na = math.sqrt((sigma_F / math.sqrt(n_avg)) ** 2 + margins.unmodelled_force_N**2 + spec.force_sensor_noise_N**2)
    sigma_af = na / min(m)
    walk = math.sqrt(T / margins.bias_time_s)
    Kf, Pf = steady_kalman(T, sigma_af, spec.mass_rel_error * margins.finger_acc_max_m_s2 * walk,
                           spec.position_noise_m, spec.velocity_noise_m_s)
    # the disk filter: input the load cells' torque R·F_t / I; the same noises as torque; bias walk from
    # the inertia error of the largest planned angular acceleration
    na_d = math.sqrt((sigma_F * R / I) ** 2 / n_avg + (R * spec.force_sensor_noise_N / I) ** 2)
    Kd, Pd = steady_kalman(T, na_d, spec.inertia_rel_error * margins.disk_acc_max_rad_s2 * walk,
                           spec.angle_noise_rad, spec.rate_noise_rad_s)
    sig_phi, sig_rate = math.sqrt(Pd[0, 0]), math.sqrt(Pd[1, 1])
    # the largest ω_φ whose estimate jitter M_eff·R·(ω²σ_φ + 2ωσ_φ̇) stays within the noise budget
    M_eff = tuple(mi + I / R**2 for mi in m)
    a, b = max(M_eff) * R * sig_phi, 2 * max(M_eff) * R * sig_rate
    w_noise = (-b + math.sqrt(b * b + 4 * a * margins.angle_noise_budget_N)) / (2 * a) if a > 0 else math.inf
    w_phi = min(w_noise, w_f, margins.angle_bandwidth_max_rad_s)
    # the rim prior: a radius uniform within ±tol (σ = tol/√3); an offset uniform in magnitude up to
    # e_max with a uniform direction (E|e|² = e_max²/3, σ per component e_max/√6)
    s_dr = spec.disk_radius_rel_error * R / math.sqrt(3) + 1e-9
    s_e = spec.disk_offset_max_m / math.sqrt(6) + 1e-9
    return Gains(
        predict_s=spec.loop_delay_s + spec.actuator_lag_s, free_bandwidth_rad_s=w_f,
        kp_N_per_m=tuple(mi * w_f**2 for mi in m), kd_N_s_per_m=tuple(2 * mi * w_f for mi in m),
        angle_bandwidth_rad_s=w_phi, effective_mass_kg=M_eff, motor_noise_N=sigma_F,
        normal_force_floor_N=floor, release_pull_N=pull,
        finger_filter_gain=tuple(float(v) for v in Kf.ravel()), finger_filter_sigma_m=math.sqrt(Pf[0, 0]),
        finger_filter_sigma_m_s=math.sqrt(Pf[1, 1]), finger_filter_accel_sigma_m_s2=sigma_af,
        disk_filter_gain=tuple(float(v) for v in Kd.ravel()), disk_filter_sigma_rad=sig_phi,
        disk_filter_sigma_rad_s=sig_rate, disk_filter_accel_sigma_rad_s2=na_d, rim_prior_sigma_m=(s_dr, s_e),
        # one tick's reading counts as 1/rim_samples_per_independent of an independent sample
        rim_sample_weight_per_m2=1.0 / (sp**2 * margins.rim_samples_per_independent),
        # false trigger at 6σ: 1e-9 per step, 2e-4 per 10 s run and finger
        touch_threshold_N=margins.touch_sigmas * spec.force_sensor_noise_N)


@dataclasses.dataclass(frozen=True)
class Control:
    """The execution mode of a replay and, for tracking, the controller's design.

    Attributes:
        mode: "feedforward" or "tracking".
        spec: the bench the tracking controller is designed for (None for feedforward).
        margins: its margins (None for feedforward).
        gains: its gains derived for the plan (`resolve_control` fills them in; None for feedforward).
    """

    mode: str = "feedforward"
    spec: BenchSpec | None = None
    margins: Margins | None = None
    gains: Gains | None = None

    @property
    def tracking(self) -> bool:
        return self.mode == "tracking"

    @classmethod
    def feedforward(cls) -> "Control":
        return cls()

    @classmethod
    def tracking_for(cls, plan: Plan, spec: BenchSpec | None = None, margins: Margins | None = None) -> "Control":
        """The tracking controller for `plan`: `spec` and `margins` (default: the bench's), gains derived."""
        spec, margins = spec or BenchSpec(), margins or Margins()
        return cls("tracking", spec, margins, design(plan, spec, margins))

    def to_dict(self) -> dict[str, Any]:
        """report.json's "control" block."""
        if not self.tracking:
            return {"mode": self.mode}
        return {"mode": self.mode, "spec": self.spec.to_dict(), "margins": self.margins.to_dict(),
                "gains": None if self.gains is None else self.gains.to_dict()}


def resolve_control(control: Control | str | None, plan: Plan) -> Control:
    """A Control from a mode name ("feedforward"; "tracking": the bench design for `plan`), None
    (feedforward) or a Control (a tracking one without gains gets them derived for `plan`)."""
    if control is None or control == "feedforward":
        return Control.feedforward()
    if control == "tracking":
        return Control.tracking_for(plan)
    if isinstance(control, Control):
        if control.mode not in CONTROL_MODES:
            raise ControlError(f"unknown control mode {control.mode!r}; use one of {CONTROL_MODES}")
        if control.tracking and control.gains is None:
            return Control.tracking_for(plan, control.spec, control.margins)
        return control
    raise ControlError(f"unknown control mode {control!r}; use one of {CONTROL_MODES}")
