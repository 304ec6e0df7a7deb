"""How a solve ended, and which transcription made it: plain enums, importable without CasADi.

Reading a plan file needs `Status` (plan.json's "status"), and nothing of the solver: this module imports
nothing but the standard library.
"""

from __future__ import annotations

import enum


class Status(enum.Enum):
    """How a solve ended. Only SOLVED is a solution to use; the others keep the last iterate."""

    SOLVED = "solved"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


STATUSES = tuple(s.value for s in Status)
"""The status names plan.json may carry."""

SOLVED_VIOLATION_TOL = 1e-6
"""A converged solve whose constraints are violated by more than this (SI units) is reported FAILED
(`graspgait.planner.solvers`): every constraint row of a SOLVED plan, its collocation defects included,
holds within it, which is what a plan file's reader checks again (`graspgait.planner.plancheck`)."""


class InfeasibleTaskError(ValueError):
    """The task cannot be done as asked (e.g. too few switches); the message says what would work."""


class Transcription(enum.Enum):
    """How a phase's dynamics are turned into constraints between its points (paper §2)."""

    TRAPEZOID = "trapezoid"  # the paper's piecewise-linear finite elements (eqs. 7–10)
    HERMITE_SIMPSON = "hermite-simpson"
