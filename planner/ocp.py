"""The general multi-phase variational planner (Žefran & Kumar §2–§3.2): its face.

    from graspgait.planner.ocp import Problem, FreeTime, solve

    ocp = Problem(["y", "v"], ["a"], t_final=FreeTime(1.0))
    phase = ocp.add_phase("flight", dynamics=lambda x, u, z: ca.vertcat(x[1], u[0] - 9.81), cost=...)
    ...
    result = solve(ocp)                   # an OCPResult: status, switch times, final time, arrays

The parts: the declaration (`graspgait.planner.problem`: Problem, Phase, Point, FreeTime, OCPResult),
the transcription (`graspgait.planner.transcription`: NLP), the solvers and sensitivities
(`graspgait.planner.solvers`), one NLP per structure with its snapshot on disk
(`graspgait.planner.reuse`), and the status of a solve (`graspgait.planner.status`, without CasADi).
Nothing here knows about fingers; `graspgait.planner.grasp` is the grasp gait built on it, and
examples/ shows it on other hybrid systems.
"""

from __future__ import annotations

from typing import Callable

from graspgait.planner.problem import FreeTime, OCPResult, Phase, Point, Problem, ProblemError
from graspgait.planner.status import Status, Transcription
from graspgait.planner.transcription import HS_EXPORT_REFINE, NLP

__all__ = ["FreeTime", "HS_EXPORT_REFINE", "NLP", "OCPResult", "Phase", "Point", "Problem", "ProblemError", "Status",
           "Transcription", "solve", "transcribe"]


def transcribe(problem: Problem, transcription: Transcription | str = Transcription.HERMITE_SIMPSON,
               assembly: str = "kernels", compile: bool | None = None,
               progress: Callable[[str], None] | None = None) -> NLP:
    """The nonlinear program of `problem` (eq. 10 in s-time).

    Args:
        transcription: "hermite-simpson" (default) or "trapezoid" (the paper's finite elements).
        assembly: "kernels" (default: per-point/per-element kernels assembled through index tables) or
            "flat" (one expression graph differentiated by CasADi; the reference).
        compile: compile the kernel assembly to C and cache it on disk; None: for NLPs of at least
            `transcription.COMPILE_MIN_VARIABLES` variables, unless the environment says not to
            (`graspgait.planner.cache`). Without a C compiler the uncompiled kernels are used.
        progress: called with a line when something slow happens (the first compile).
    """
    return NLP(problem, Transcription(transcription), assembly=assembly, compile=compile, progress=progress)


def solve(problem: Problem, transcription: Transcription | str = Transcription.HERMITE_SIMPSON,
          solver: str = "ipopt", options: dict | None = None) -> OCPResult:
    """Transcribe `problem` and solve it: "ipopt" (CasADi's IPOPT) or "auglag" (the paper's augmented
    Lagrangian with Newton steps). The result keeps the last iterate on failure and says why."""
    return transcribe(problem, transcription).solve(solver, options)
