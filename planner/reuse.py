"""One transcription per problem structure: the NLPs of this process, and their snapshots on disk.

A problem family whose constants are all NLP parameters has one NLP per *structure* (what changes the
NLP's variables and rows: for the grasp gait, the switch count, grid, transcription and constraint set).
`transcribed` keeps the most recently used ones in this process, with their built solvers, and restores
a structure's NLP from its snapshot in the disk cache (`graspgait.planner.cache`) instead of transcribing
the problem again; the first build of a structure stores one. A snapshot is data (index tables and kept
rows, `graspgait.planner.snapshot`) whose hash the cache checks before it is read.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
from typing import Callable

from graspgait.planner import cache, snapshot
from graspgait.planner.problem import Problem
from graspgait.planner.status import Transcription
from graspgait.planner.transcription import NLP

log = logging.getLogger(__name__)

SOLVER_CACHE_SIZE = 16
"""Transcribed NLPs (with their built solvers) kept per process, most recently used first."""

_NLPS: "collections.OrderedDict[tuple, NLP]" = collections.OrderedDict()
_LOCK = threading.Lock()


def assembly() -> str:
    """GRASPGAIT_ASSEMBLY=flat selects the reference flat-graph assembly (no kernels, no compiled code,
    no snapshots), for `graspgait bench`; default "kernels"."""
    v = os.environ.get("GRASPGAIT_ASSEMBLY", "kernels").strip().lower()
    if v not in ("kernels", "flat"):
        raise ValueError(f"GRASPGAIT_ASSEMBLY={v!r} is unknown; use 'kernels' or 'flat'")
    return v


def transcribed(structure: tuple, build: Callable[[], Problem], transcription: str,
                progress: Callable[[str], None] | None = None, compile: bool | None = None) -> tuple[NLP, bool]:
    """(the NLP of a structure, whether it was reused in this process).

    Args:
        structure: what decides the NLP's structure (hashable, with a stable repr: the disk key).
        build: builds the problem (called unless this process already holds the structure's NLP).
        transcription: "hermite-simpson" or "trapezoid".
        progress: told when something slow happens (a first compile).
        compile: whether to compile the NLP's functions (`NLP`; None: when it is large enough).
    """
    how = assembly()
    key = structure + (how,)
    with _LOCK:
        nlp = _NLPS.get(key)
        if nlp is not None:
            _NLPS.move_to_end(key)
            return nlp, True
    problem = build()
    stored = how == "kernels"  # the flat assembly is the reference path: no disk cache of any kind
    snap_key = cache.snapshot_key(repr(key))
    nlp = _restored(problem, snap_key, progress, compile) if stored else None
    if nlp is None:
        nlp = NLP(problem, Transcription(transcription), assembly=how, compile=compile, progress=progress)
        if stored:
            cache.store_snapshot(snap_key, snapshot.snapshot(nlp), describe={"structure": repr(key)})
    with _LOCK:
        _NLPS[key] = nlp
        while len(_NLPS) > SOLVER_CACHE_SIZE:
            _NLPS.popitem(last=False)
    return nlp, False


def _restored(problem: Problem, snap_key: str, progress, compile: bool | None = None) -> NLP | None:
    """The NLP of `problem` from the disk cache's snapshot of its structure, or None (none stored, or one
    that cannot be used: it is then built again and the snapshot replaced)."""
    blob = cache.load_snapshot(snap_key)  # None also when it cannot be trusted (it says why, once)
    if blob is None:
        return None
    try:
        return snapshot.restore(problem, blob, compile=compile, progress=progress)
    except ValueError as e:
        log.warning("transcription snapshot %s unusable (%s); transcribing again", snap_key, e)
        return None


def clear() -> None:
    """Forget the transcribed NLPs and solvers of this process (the disk cache is kept)."""
    with _LOCK:
        _NLPS.clear()
