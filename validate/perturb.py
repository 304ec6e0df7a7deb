"""Model errors for robustness trials: a `Perturbation` of the simulated model and how to draw one.

The plan stays the nominal one; the simulated model is built from a perturbed Task and perturbed
simulator settings (`perturbed_task`, `perturbed_settings`), and the replay applies the actuator noise,
the command delay and the initial offsets. The controller (tracking gains) is designed for the nominal
task: it does not know the model error.

Default distribution (`DEFAULT_DISTRIBUTION`; each factor drawn independently per trial):

| factor | draw |
|---|---|
| disk_inertia_factor | × U(0.9, 1.1) |
| finger1_mass_factor, finger2_mass_factor | × U(0.95, 1.05), each finger |
| friction_factor | × U(0.7, 1.3) |
| contact_timeconst_factor | × U(0.5, 2); MuJoCo raises a time constant below 2 steps to 2 steps, so at the default 0.1 ms step every draw below ×1 simulates ×1 (0.2 ms) |
| contact_dampratio | U(1, 2) (absolute) |
| force_noise_fraction | 0.01: white Gaussian noise on every force motor, σ = 1 % of the plan's largest input, a new value every simulator step |
| control_delay_steps | U{0 … 1 ms / step} whole steps: the whole command stream (forces and servo references) arrives late |
| initial_angle_rad | N(0, 0.02°) added to the disk's initial angle |
| finger1_offset_m, finger2_offset_m | N(0, 0.05 mm): each finger starts displaced along the rim |

A trial's draws come from `numpy.random.default_rng([seed, index])` (and its noise from a seed drawn
there), never from worker state, so a study gives the same trials whatever the number of workers.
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
    """One trial's model error; the default is the nominal model (no error, no noise).

    Attributes:
        disk_inertia_factor: simulated disk inertia / planned.
        finger1_mass_factor, finger2_mass_factor: simulated finger mass / planned.
        friction_factor: simulated friction coefficient / planned.
        contact_timeconst_factor: simulated solref time constant / the settings'.
        contact_dampratio: the simulated solref damping ratio (None: the settings').
        force_noise_fraction: σ of the white force noise per step, as a fraction of the plan's largest input.
        control_delay_steps: whole simulator steps by which every command arrives late.
        initial_angle_rad: added to the disk's initial angle.
        finger1_offset_m, finger2_offset_m: initial displacement of each finger along the rim
            (counter-clockwise positive).
        noise_seed: seed of the force-noise sequence.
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

    def to_dict(self) -> dict[str, Any]:
        """{factor: value} as robustness.json records it (noise_seed included: the trial is reproducible)."""
        return {k: (None if v is None else (int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                            else float(v)))
                for k, v in dataclasses.asdict(self).items()}

    @property
    def nominal(self) -> bool:
        return self == Perturbation()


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
    """The perturbation distribution of a robustness study (defaults: the module table).

    Attributes:
        disk_inertia_range, finger_mass_range, friction_range, contact_timeconst_range: (low, high) of the
            uniform factors.
        contact_dampratio_range: (low, high) of the uniform damping ratio.
        force_noise_fraction: σ / largest planned input of the white force noise.
        control_delay_max_s: the command delay is a whole number of steps drawn uniformly from 0 to this.
        initial_angle_std_rad: σ of the initial disk-angle offset.
        finger_offset_std_m: σ of each finger's initial offset along the rim.
    """

    disk_inertia_range: tuple[float, float] = (0.9, 1.1)
    finger_mass_range: tuple[float, float] = (0.95, 1.05)
    friction_range: tuple[float, float] = (0.7, 1.3)
    contact_timeconst_range: tuple[float, float] = (0.5, 2.0)
    contact_dampratio_range: tuple[float, float] = (1.0, 2.0)
    force_noise_fraction: float = 0.01
    control_delay_max_s: float = 0.001
    initial_angle_std_rad: float = math.radians(0.02)
    finger_offset_std_m: float = 0.05e-3

    def sample(self, seed: int, index: int, timestep_s: float) -> Perturbation:
        """Trial `index`'s perturbation, from numpy.random.default_rng([seed, index]) only."""
        rng = np.random.default_rng([int(seed), int(index)])
        u = rng.uniform
        max_steps = int(math.floor(self.control_delay_max_s / timestep_s + 1e-9))
        return Perturbation(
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

    def to_dict(self) -> dict[str, Any]:
        """robustness.json's "distribution" block (docs/formats.md)."""
        def uni(lo_hi, kind="factor"):
            return {"kind": "uniform", "of": kind, "low": float(lo_hi[0]), "high": float(lo_hi[1])}
        return {
            "disk_inertia_factor": uni(self.disk_inertia_range),
            "finger1_mass_factor": uni(self.finger_mass_range),
            "finger2_mass_factor": uni(self.finger_mass_range),
            "friction_factor": uni(self.friction_range),
            "contact_timeconst_factor": uni(self.contact_timeconst_range),
            "contact_dampratio": uni(self.contact_dampratio_range, "value"),
            "force_noise_fraction": {"kind": "constant", "value": float(self.force_noise_fraction),
                                     "note": "white Gaussian per step, sigma = value x max|u| of the plan"},
            "control_delay_steps": {"kind": "uniform_integer", "low": 0, "high_s": float(self.control_delay_max_s),
                                    "note": "whole simulator steps, 0 .. high_s / timestep"},
            "initial_angle_rad": {"kind": "normal", "mean": 0.0, "std": float(self.initial_angle_std_rad)},
            "finger1_offset_m": {"kind": "normal", "mean": 0.0, "std": float(self.finger_offset_std_m)},
            "finger2_offset_m": {"kind": "normal", "mean": 0.0, "std": float(self.finger_offset_std_m)},
        }


DEFAULT_DISTRIBUTION = Distribution()
