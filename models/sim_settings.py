"""MuJoCo simulator settings (not physics of the task): the defaults, each with why, and `SimSettings`.

Kept apart from `models.mjcf` (which renders and compiles the model) so that reading or defaulting the
settings — the command line does it for every subcommand — does not import MuJoCo.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

TIMESTEP_S = 0.0001
"""Integration step. It must resolve the contact time constant (MuJoCo wants timeconst >= 2 steps), and
a stiffer contact releases a lifting finger more cleanly, so landings come later the longer the step
(docs/physics.md, "The simulator settings"). Events are timed to 0.1 ms."""

CONTACT_TIMECONST_S = 2 * TIMESTEP_S
"""solref[0] of the finger-disk pairs, the stiffest MuJoCo integrates stably (2 steps). The default
0.02 s makes the contact a soft spring: an open-loop replay drifts and a finger that lifts off a loaded
contact is pushed off late and too fast by the stored penetration (docs/physics.md, "The margins")."""

CONTACT_DAMPRATIO = 2.0
"""solref[1]: over-damped. A critically damped spring-damper contact still rebounds with restitution
about e^-2 = 0.14 (the force reaches zero before the penetration does), and a finger landing a few
milliseconds late at a few mm/s bounced off once; at 2 the rebound is too slow to separate
(docs/physics.md, "The simulator settings")."""

CONTACT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
"""solimp (dmin, dmax, width_m, midpoint, power), MuJoCo's default impedance, on purpose. MuJoCo's contact
constraint drives the *Cartesian* normal acceleration to its reference and ignores the centripetal term
(J̇·q̇), so a tip sliding round the rim with the disk is pulled off it unless the soft-contact share of the
push covers it: (1 − d)·F_n/m > d·r·θ̇². d = 0.99 breaks that at θ̇ ≈ 0.07 rad/s (the default plan turns at
0.15 rad/s) and the contact chatters; d = 0.9 holds it up to θ̇ ≈ 0.23 rad/s at F_n = 0.5 N."""

INTEGRATOR = "implicitfast"
"""Implicit in velocity-dependent forces, explicit in positions; stable with the stiff 2 ms contact and
as cheap as Euler for this model (no damping/actuator dynamics, so it matches semi-implicit Euler)."""

CONE = "elliptic"
"""Elliptic friction cone: |F_t| <= μ F_n exactly as the planner's friction constraint (MuJoCo's pyramid
is inscribed in that cone: μ F_n along each tangent axis but only μ F_n / √2 on the diagonals, so it
biases the tangential force direction; "pyramidal" gets its own impratio, `PYRAMIDAL_IMPRATIO`)."""

IMPRATIO = 10.0
"""Ratio of frictional to normal constraint impedance, elliptic cone. > 1 makes friction stiffer than the
normal direction, which suppresses the tangential creep of soft contacts (the planner's sticking contact)."""

PYRAMIDAL_IMPRATIO = 1.0
"""The ratio a pyramidal cone gets, and the largest it accepts. A pyramid's edges each combine the normal
and a frictional direction, so a ratio > 1 stiffens the normal response too: the contact rings, a
pushing finger chatters on and off the rim (measured: impratio 10, pyramidal, the default plan open loop:
about 2600 spurious contact events; impratio 1: none; docs/physics.md, "The simulator settings")."""

CONE_IMPRATIO = {"elliptic": IMPRATIO, "pyramidal": PYRAMIDAL_IMPRATIO}
"""The impratio each friction cone gets when none is given."""

SOLVER_ITERATIONS = 100
SOLVER_TOLERANCE = 1e-10
"""Newton solver: converges in a few iterations here; the tight tolerance keeps replays reproducible."""



@dataclasses.dataclass(frozen=True)
class SimSettings:
    """The simulator's settings (not physics of the task): what `simulate(..., settings=)` varies and
    report.json records. The defaults are the module constants, each explained above.

    Attributes:
        timestep_s: integration step.
        contact_timeconst_s: solref[0] of the finger–disk pairs (MuJoCo raises it to 2 steps).
        contact_dampratio: solref[1] (1: critically damped; > 1 over-damped).
        contact_solimp: solimp (dmin, dmax, width_m, midpoint, power).
        impratio: frictional to normal constraint impedance ratio; None (the default): the cone's own
            (`CONE_IMPRATIO`: 10 elliptic, 1 pyramidal). A pyramidal cone refuses more than 1.
        integrator: MuJoCo integrator name.
        cone: "elliptic" or "pyramidal".
        solver_iterations, solver_tolerance: the constraint solver's Newton iterations and tolerance.
        point_tip_radius_m: the radius, m, of the MuJoCo sphere tips a point-finger plan (tip_radius_m = 0,
            the paper's constraint set) is replayed with, its fingers' centres moved out by it; None (the
            default): such a plan is refused. Recorded in report.json's "simulator" block when set.
    """

    timestep_s: float = TIMESTEP_S
    contact_timeconst_s: float = CONTACT_TIMECONST_S
    contact_dampratio: float = CONTACT_DAMPRATIO
    contact_solimp: tuple[float, float, float, float, float] = CONTACT_SOLIMP
    impratio: float | None = None
    integrator: str = INTEGRATOR
    cone: str = CONE
    solver_iterations: int = SOLVER_ITERATIONS
    solver_tolerance: float = SOLVER_TOLERANCE
    point_tip_radius_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "contact_solimp", tuple(float(v) for v in self.contact_solimp))
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"simulator setting cone={self.cone!r} is invalid: allowed elliptic or pyramidal")
        if self.impratio is None:
            object.__setattr__(self, "impratio", CONE_IMPRATIO[self.cone])
        for name in ("timestep_s", "contact_timeconst_s", "contact_dampratio", "impratio", "solver_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"simulator setting {name}={v!r} is invalid: allowed a finite number > 0")
        if len(self.contact_solimp) != 5:
            raise ValueError(f"simulator setting contact_solimp={self.contact_solimp!r} is invalid: allowed 5 numbers")
        if self.integrator not in ("Euler", "RK4", "implicit", "implicitfast"):
            raise ValueError(f"simulator setting integrator={self.integrator!r} is invalid: allowed Euler, RK4, "
                             f"implicit, implicitfast")
        if self.cone == "pyramidal" and self.impratio > PYRAMIDAL_IMPRATIO:
            raise ValueError(f"simulator setting impratio={self.impratio!r} is invalid with cone='pyramidal': a "
                             f"pyramid's edges mix the normal direction into the friction, so a ratio > "
                             f"{PYRAMIDAL_IMPRATIO:g} stiffens the normal contact and the fingers chatter; allowed "
                             f"impratio <= {PYRAMIDAL_IMPRATIO:g} (the pyramid's default), or cone='elliptic'")
        r = self.point_tip_radius_m
        if r is not None and not (isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and r > 0):
            raise ValueError(f"simulator setting point_tip_radius_m={r!r} is invalid: allowed a finite number > 0 "
                             f"(m), e.g. 0.001")
        if not (isinstance(self.solver_iterations, int) and self.solver_iterations >= 1):
            raise ValueError(f"simulator setting solver_iterations={self.solver_iterations!r} is invalid: "
                             f"allowed an integer >= 1")

    @property
    def effective_contact_timeconst_s(self) -> float:
        """The time constant MuJoCo uses: solref[0] raised to 2 timesteps (its stability floor)."""
        return max(self.contact_timeconst_s, 2 * self.timestep_s)

    def replace(self, **changes: Any) -> "SimSettings":
        """A copy with `changes`; a new cone brings its own impratio unless one is given or this one's
        was not its cone's default."""
        if "cone" in changes and "impratio" not in changes and self.impratio == CONE_IMPRATIO[self.cone]:
            changes["impratio"] = None
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """report.json's "simulator" block (docs/formats.md)."""
        d = dataclasses.asdict(self)
        if self.point_tip_radius_m is None:  # only a point-finger plan's replay has one
            del d["point_tip_radius_m"]
        d["contact_solimp"] = list(self.contact_solimp)
        d["effective_contact_timeconst_s"] = self.effective_contact_timeconst_s
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SimSettings":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
