"""Model errors for robustness trials: a `Perturbation` of the simulated world and how to draw one.

The plan stays the nominal one; the simulated model is built from a perturbed Task and perturbed
simulator settings (`perturbed_task`, `perturbed_settings`) and, for the bench's geometry and motor
errors, edited by name (`validate.bench.build_model`); the replay applies the actuator noise, the
delays, the initial offsets and (for `--control tracking`) the sensors' noise. The controller is
designed for the nominal task and a bench specification (`validate.control`): it never sees a
trial's perturbation.

Two distributions (`DISTRIBUTIONS`; each factor drawn independently per trial; docs/formats.md has the
table): `nominal` (`DEFAULT_DISTRIBUTION`: model errors of a well-identified simulator, no sensor
noise) and `bench` (what a real bench adds: sensor noise, a delay inside the loop, motor lag, the disk's
machining tolerances, wider model errors). A trial's draws come from
`numpy.random.default_rng([seed, index])` (and its noise from a seed drawn there), never from worker
state, so a study gives the same trials whatever the number of workers.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from graspgait.models.sim_settings import SimSettings
from graspgait.models.task import Task


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """One trial's error of the simulated world; the default is the nominal model (no error, no noise).

    Model (both control modes):
        disk_inertia_factor: simulated disk inertia / planned.
        finger1_mass_factor, finger2_mass_factor: simulated finger mass / planned.
        friction_factor: simulated friction coefficient / planned.
        contact_timeconst_factor: simulated solref time constant / the settings'.
        contact_dampratio: the simulated solref damping ratio (None: the settings').
        force_noise_fraction: σ of the motors' white force noise, a new value every simulator step,
            as a fraction of the plan's largest input; it acts after the motors' lag.
        control_delay_steps: whole simulator steps by which every command arrives late.
        initial_angle_rad: added to the disk's initial angle.
        finger1_offset_m, finger2_offset_m: initial displacement of each finger along the rim
            (counter-clockwise positive).
        noise_seed: seed of every noise sequence of the trial (motors and sensors).
        actuator_lag_s: time constant of each force motor's first-order lag (MuJoCo filterexact).
        disk_offset_m, disk_offset_angle_rad: the disk's geometric centre sits this far off the hinge
            axis, in this direction of the disk's body frame.
        disk_radius_factor: simulated disk radius / planned.

    Sensors and loop (`--control tracking` only; a feedforward replay reads no sensor):
        position_noise_m, velocity_noise_m_s: σ per axis of each finger's tip position / velocity reading.
        angle_noise_rad, rate_noise_rad_s: σ of the disk encoder's angle / rate reading.
        force_sensor_noise_N: σ per axis of each fingertip load cell's reading (and, white per simulator
            step, of the signal its touch comparator sees).
        loop_delay_s: a measurement taken at t acts on the motors at t + loop_delay_s (whole simulator
            steps, at least one: the controller's own computation); control_delay_steps adds to it.
    """

    disk_inertia_factor: float = 1.0
    finger1_mass_factor: float = 1.0
    finger2_mass_factor: float = 1.0
    friction_factor: float = 1.0
    contact_timeconst_factor: float = 1.0
    contact_dampratio: float | None = None
    force_noise_fraction: float = 0.0
    control_delay_steps: int = 0
    initial_angle_rad: float = 0.0
    finger1_offset_m: float = 0.0
    finger2_offset_m: float = 0.0
    noise_seed: int = 0
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    angle_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    force_sensor_noise_N: float = 0.0
    loop_delay_s: float = 0.0
    actuator_lag_s: float = 0.0
    disk_offset_m: float = 0.0
    disk_offset_angle_rad: float = 0.0
    disk_radius_factor: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None or isinstance(v, bool):
                continue
            if not math.isfinite(v):
                raise PerturbationError(f"perturbation {f.name} must be finite, got {v!r}")
            if f.name in NON_NEGATIVE and v < 0:
                raise PerturbationError(f"perturbation {f.name} must be >= 0, got {v!r}")
            if f.name in POSITIVE and not v > 0:
                raise PerturbationError(f"perturbation {f.name} must be > 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        """{factor: value} as robustness.json records it (noise_seed included: the trial is reproducible)."""
        return {k: (None if v is None else (int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                            else float(v)))
                for k, v in dataclasses.asdict(self).items()}

    @property
    def nominal(self) -> bool:
        return self == Perturbation()

    @property
    def geometry_changed(self) -> bool:
        """The disk's rim is not the planned one (centre off the axis, or another radius)."""
        return self.disk_offset_m != 0.0 or self.disk_radius_factor != 1.0


class PerturbationError(ValueError):
    """A perturbation or distribution value out of its range, or an unknown distribution or factor."""


POSITIVE = {"disk_inertia_factor", "finger1_mass_factor", "finger2_mass_factor", "friction_factor",
            "contact_timeconst_factor", "contact_dampratio", "disk_radius_factor"}
NON_NEGATIVE = {"force_noise_fraction", "control_delay_steps", "noise_seed", "position_noise_m",
                "velocity_noise_m_s", "angle_noise_rad", "rate_noise_rad_s", "force_sensor_noise_N",
                "loop_delay_s", "actuator_lag_s", "disk_offset_m"}
FACTORS = tuple(f.name for f in dataclasses.fields(Perturbation) if f.name != "noise_seed")
"""The perturbation's factors (what an envelope may set), in field order."""


def perturbed_task(task: Task, p: Perturbation) -> Task:
    """The physical task the perturbed model is built from."""
    m1, m2 = task.finger_mass_kg
    return task.replace(disk_inertia_kgm2=task.disk_inertia_kgm2 * p.disk_inertia_factor,
                        finger_mass_kg=(m1 * p.finger1_mass_factor, m2 * p.finger2_mass_factor),
                        friction_coefficient=task.friction_coefficient * p.friction_factor)


def perturbed_settings(settings: SimSettings, p: Perturbation) -> SimSettings:
    """The simulator settings of the perturbed model."""
    return settings.replace(contact_timeconst_s=settings.contact_timeconst_s * p.contact_timeconst_factor,
                            contact_dampratio=settings.contact_dampratio if p.contact_dampratio is None
                            else p.contact_dampratio)


@dataclasses.dataclass(frozen=True)
class Distribution:
    """The perturbation distribution of a robustness study (defaults: the nominal one, under the name
    "custom"; `NOMINAL` and `BENCH` are the two named ones).

    Attributes:
        name: what robustness.json calls it ("nominal", "bench", or "custom" for one built by hand).
        disk_inertia_range, finger_mass_range, friction_range, contact_timeconst_range: (low, high) of the
            uniform factors.
        contact_dampratio_range: (low, high) of the uniform damping ratio.
        force_noise_fraction: σ / largest planned input of the motors' white force noise.
        control_delay_max_s: the command delay is a whole number of steps drawn uniformly from 0 to this.
        initial_angle_std_rad: σ of the initial disk-angle offset.
        finger_offset_std_m: σ of each finger's initial offset along the rim.
        actuator_lag_range_s, loop_delay_range_s: (low, high) of the uniform motor lag and loop delay.
        position_noise_m, velocity_noise_m_s, angle_noise_rad, rate_noise_rad_s, force_sensor_noise_N:
            the sensors' σ (constants).
        disk_offset_max_m: the disk centre's offset is U(0, this), its direction U(−π, π).
        disk_radius_rel_max: the disk radius is × (1 ± U(0, this)), the sign drawn.
    """

    name: str = "custom"
    disk_inertia_range: tuple[float, float] = (0.9, 1.1)
    finger_mass_range: tuple[float, float] = (0.95, 1.05)
    friction_range: tuple[float, float] = (0.7, 1.3)
    contact_timeconst_range: tuple[float, float] = (0.5, 2.0)
    contact_dampratio_range: tuple[float, float] = (1.0, 2.0)
    force_noise_fraction: float = 0.01
    control_delay_max_s: float = 0.001
    initial_angle_std_rad: float = math.radians(0.02)
    finger_offset_std_m: float = 0.05e-3
    actuator_lag_range_s: tuple[float, float] = (0.0, 0.0)
    loop_delay_range_s: tuple[float, float] = (0.0, 0.0)
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    angle_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    force_sensor_noise_N: float = 0.0
    disk_offset_max_m: float = 0.0
    disk_radius_rel_max: float = 0.0

    def sample(self, seed: int, index: int, timestep_s: float) -> Perturbation:
        """Trial `index`'s perturbation, from numpy.random.default_rng([seed, index]) only (the nominal
        factors first, in the order they have always been drawn, so a nominal study's trials stay what
        they were; then the bench's)."""
        rng = np.random.default_rng([int(seed), int(index)])
        u = rng.uniform
        max_steps = int(math.floor(self.control_delay_max_s / timestep_s + 1e-9))
        base = dict(
            disk_inertia_factor=float(u(*self.disk_inertia_range)),
            finger1_mass_factor=float(u(*self.finger_mass_range)),
            finger2_mass_factor=float(u(*self.finger_mass_range)),
            friction_factor=float(u(*self.friction_range)),
            contact_timeconst_factor=float(u(*self.contact_timeconst_range)),
            contact_dampratio=float(u(*self.contact_dampratio_range)),
            force_noise_fraction=float(self.force_noise_fraction),
            control_delay_steps=int(rng.integers(0, max_steps + 1)),
            initial_angle_rad=float(rng.normal(0.0, self.initial_angle_std_rad)),
            finger1_offset_m=float(rng.normal(0.0, self.finger_offset_std_m)),
            finger2_offset_m=float(rng.normal(0.0, self.finger_offset_std_m)),
            noise_seed=int(rng.integers(0, 2**31 - 1)),
        )
        lag = float(u(*self.actuator_lag_range_s))
        delay = float(u(*self.loop_delay_range_s))
        offset = float(u(0.0, self.disk_offset_max_m))
        direction = float(u(-math.pi, math.pi))
        radius = float(1.0 + rng.choice([-1.0, 1.0]) * u(0.0, self.disk_radius_rel_max))
        return Perturbation(
            **base, position_noise_m=float(self.position_noise_m), velocity_noise_m_s=float(self.velocity_noise_m_s),
            angle_noise_rad=float(self.angle_noise_rad), rate_noise_rad_s=float(self.rate_noise_rad_s),
            force_sensor_noise_N=float(self.force_sensor_noise_N), loop_delay_s=delay, actuator_lag_s=lag,
            disk_offset_m=offset, disk_offset_angle_rad=direction if offset > 0 else 0.0, disk_radius_factor=radius)

    def to_dict(self) -> dict[str, Any]:
        """robustness.json's "distribution" block (docs/formats.md): its name and every drawn quantity."""
        def uni(lo_hi, kind="factor"):
            return {"kind": "uniform", "of": kind, "low": float(lo_hi[0]), "high": float(lo_hi[1])}

        def const(v, note=None):
            return {"kind": "constant", "value": float(v), **({"note": note} if note else {})}
        return {
            "name": self.name,
            "disk_inertia_factor": uni(self.disk_inertia_range),
            "finger1_mass_factor": uni(self.finger_mass_range),
            "finger2_mass_factor": uni(self.finger_mass_range),
            "friction_factor": uni(self.friction_range),
            "contact_timeconst_factor": uni(self.contact_timeconst_range),
            "contact_dampratio": uni(self.contact_dampratio_range, "value"),
            "force_noise_fraction": const(self.force_noise_fraction,
                                          "white Gaussian per step, sigma = value x max|u| of the plan"),
            "control_delay_steps": {"kind": "uniform_integer", "low": 0, "high_s": float(self.control_delay_max_s),
                                    "note": "whole simulator steps, 0 .. high_s / timestep"},
            "initial_angle_rad": {"kind": "normal", "mean": 0.0, "std": float(self.initial_angle_std_rad)},
            "finger1_offset_m": {"kind": "normal", "mean": 0.0, "std": float(self.finger_offset_std_m)},
            "finger2_offset_m": {"kind": "normal", "mean": 0.0, "std": float(self.finger_offset_std_m)},
            "position_noise_m": const(self.position_noise_m),
            "velocity_noise_m_s": const(self.velocity_noise_m_s),
            "angle_noise_rad": const(self.angle_noise_rad),
            "rate_noise_rad_s": const(self.rate_noise_rad_s),
            "force_sensor_noise_N": const(self.force_sensor_noise_N),
            "loop_delay_s": uni(self.loop_delay_range_s, "value"),
            "actuator_lag_s": uni(self.actuator_lag_range_s, "value"),
            "disk_offset_m": uni((0.0, self.disk_offset_max_m), "value"),
            "disk_offset_angle_rad": {"kind": "uniform", "of": "value", "low": -math.pi, "high": math.pi,
                                      "note": "0 where the offset is 0"},
            "disk_radius_factor": {"kind": "plus_minus_uniform", "of": "factor", "max_rel": float(self.disk_radius_rel_max),
                                   "note": "1 + s x U(0, max_rel), the sign s drawn"},
        }


NOMINAL = Distribution(name="nominal")
"""Model errors of a well-identified simulator, no sensor noise (the module docstring; formats.md)."""

BENCH = Distribution(
    name="bench", disk_inertia_range=(0.8, 1.2), finger_mass_range=(0.9, 1.1), friction_range=(0.5, 1.3),
    force_noise_fraction=0.03, control_delay_max_s=0.0, initial_angle_std_rad=math.radians(0.03),
    finger_offset_std_m=0.2e-3, actuator_lag_range_s=(0.0, 1e-3), loop_delay_range_s=(1e-3, 2e-3),
    position_noise_m=10e-6, velocity_noise_m_s=1e-3, angle_noise_rad=math.radians(0.003),
    rate_noise_rad_s=math.radians(0.05), force_sensor_noise_N=0.005, disk_offset_max_m=0.1e-3,
    disk_radius_rel_max=5e-5)
"""What a real bench adds: the sensors' noise (a fingertip load cell of the ATI Nano17 class resolves
3.1 mN; 5 mN leaves margin for an unshielded bridge at 1 kHz), a 1–2 ms delay inside the loop, up to
1 ms of motor lag, the disk's machining tolerances, and wider model errors (docs/bench.md). The initial
angle is drawn at σ = 0.03°: report.json's 0.1° limit on the largest angle error counts t = 0, so a
wider draw would fail trials no controller can save."""

DEFAULT_DISTRIBUTION = NOMINAL
DISTRIBUTIONS = {"nominal": NOMINAL, "bench": BENCH}


def resolve_distribution(distribution: "Distribution | str") -> Distribution:
    """A Distribution from its name ("nominal", "bench") or a Distribution (returned as is)."""
    if isinstance(distribution, Distribution):
        return distribution
    try:
        return DISTRIBUTIONS[distribution]
    except (KeyError, TypeError):
        raise PerturbationError(f"unknown distribution {distribution!r}; use one of "
                                f"{', '.join(DISTRIBUTIONS)} or a Distribution") from None
