"""Transcription snapshots: a transcribed NLP as bytes, so a later process restores it instead of
transcribing its problem again (the disk cache keeps them beside the compiled kernels,
`graspgait.planner.cache`)."""

from __future__ import annotations

import pickle
import time
from typing import Callable

from graspgait.planner.problem import Problem
from graspgait.planner.status import Transcription
from graspgait.planner.transcription import NLP

SNAPSHOT_FORMAT = "graspgait.nlp-snapshot/3"
"""Version of a snapshot's contents (a changed NLP layout bumps it)."""

_TRANSIENT = ("problem", "p_sym", "_progress", "_compile", "_functions", "_solvers", "compiled", "cache_event",
              "_bounds_ser", "build_time_s", "setup_time_s", "restored", "_grid_g_cache")
"""What a snapshot leaves out: the problem's closures and symbols (rebuilt by the caller), this process's
solvers and functions, and how this process got them."""


def snapshot(nlp: NLP) -> bytes:
    """The transcription as bytes (layout, kernels, index tables, rows kept, bounds) for `restore`:
    everything the NLP's constructor derives from the problem."""
    state = {k: v for k, v in nlp.__dict__.items() if k not in _TRANSIENT}
    return pickle.dumps((SNAPSHOT_FORMAT, state), protocol=pickle.HIGHEST_PROTOCOL)


def restore(problem: Problem, blob: bytes, compile: bool | None = None,
            progress: Callable[[str], None] | None = None) -> NLP:
    """The NLP of `problem` from `snapshot()` bytes of an NLP built from a problem of the same structure
    (the caller keys the snapshots by it).

    Raises:
        ValueError: the bytes are not a snapshot of this format, or do not fit `problem`.
    """
    t0 = time.perf_counter()
    try:
        fmt, state = pickle.loads(blob)
    except Exception as e:
        raise ValueError(f"not an NLP snapshot ({type(e).__name__}: {e})") from None
    if fmt != SNAPSHOT_FORMAT:
        raise ValueError(f"NLP snapshot format {fmt!r}, expected {SNAPSHOT_FORMAT!r}")
    nlp = NLP.__new__(NLP)
    nlp.__dict__.update(state)
    per_element = 2 if nlp.transcription is Transcription.HERMITE_SIMPSON else 1
    fits = (problem.p.numel() == nlp.np and problem.nx == nlp.xi[0].shape[0]
            and [ph.elements for ph in problem.phases] == [(n - 1) // per_element for n in nlp.npts]
            # a free final time is one more variable, and the kernels read it instead of t_final
            and problem.free_final_time == (nlp.Tf_idx.size > 0))
    if not fits:
        raise ValueError("the NLP snapshot does not fit the problem (parameters, phases, elements or a free "
                         "final time differ)")
    nlp.problem, nlp.p_sym = problem, problem.p
    nlp._progress, nlp._compile = progress, compile
    nlp._functions, nlp._solvers = None, {}
    nlp.compiled, nlp.cache_event, nlp.restored = False, "none", True
    nlp.build_time_s, nlp.setup_time_s = time.perf_counter() - t0, 0.0
    return nlp
