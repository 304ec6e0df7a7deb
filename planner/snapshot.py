"""Transcription snapshots: what transcribing a problem derived, as data, so a later process restores
its NLP instead of transcribing the problem again (the disk cache keeps them beside the compiled
kernels, `graspgait.planner.cache`).

A snapshot holds no code and nothing that can run code: an ``.npz`` archive (numpy's own format, read
with ``allow_pickle=False``) of integer, float and bool arrays — of every constraint group its variable
indices, constants, the rows the de-duplication kept, the equality flags, the phase fractions and point
ids, each kind concatenated over the groups, and a table of the groups' sizes — and one JSON document (as a uint8 array): the format, the NLP's content key and sizes, and per
group its name, phase and cost flag. No CasADi function is stored: a serialized Function can be an
`External` (a library to dlopen) or embed others, so none is read from disk. The kernels are built from
the problem again when something needs them (with compiled kernels, nothing does) and must reproduce
the stored tables and key (`NLP._kernels`). The archive is written byte for byte the same for the same
NLP (fixed member order and timestamps), so processes that store it at once store identical bytes.
"""

from __future__ import annotations

import io
import json
from typing import Callable

import numpy as np

from graspgait.models.files import npz_bytes
from graspgait.planner.problem import Problem
from graspgait.planner.status import Transcription
from graspgait.planner.transcription import NLP

SNAPSHOT_FORMAT = "graspgait.nlp-snapshot/3"
"""Version of a snapshot's contents (a changed NLP layout bumps it). /3: arrays and JSON, no pickle."""
_DOC = "document"
_ARRAYS = {"widx": np.int64, "c": np.float64, "keep": np.bool_, "eq": np.bool_, "tau": np.float64,
           "points": np.int64}


def snapshot(nlp: NLP) -> bytes:
    """The transcription's tables as the bytes of an .npz archive (see the module docstring), for
    `restore`: each kind of table of every group concatenated (few members load fast), with a table of
    each group's sizes."""
    groups, sizes = [], []
    parts: dict[str, list[np.ndarray]] = {a: [] for a in _ARRAYS}
    for g in nlp._groups:
        groups.append({"name": g.name, "phase": g.phase, "has_cost": bool(g.has_cost), "points": g.points is not None})
        sizes.append([g.widx.shape[0], g.widx.shape[1], g.c.shape[1], g.eq.size])
        for a, dtype in _ARRAYS.items():
            v = getattr(g, a)
            if v is not None:
                parts[a].append(np.asarray(v, dtype).ravel())
    arrays = {a: (np.concatenate(v) if v else np.zeros(0, _ARRAYS[a])).astype(_ARRAYS[a]) for a, v in parts.items()}
    arrays["sizes"] = np.asarray(sizes, np.int64).reshape(len(sizes), 4)
    doc = {"format": SNAPSHOT_FORMAT, "key": nlp.key, "transcription": nlp.transcription.value, "nw": int(nlp.nw),
           "ng": int(nlp.ng), "np": int(nlp.np), "npts": [int(n) for n in nlp.npts],
           "free_final_time": bool(nlp.Tf_idx.size), "groups": groups}
    arrays[_DOC] = np.frombuffer(json.dumps(doc, sort_keys=True).encode(), np.uint8)
    return npz_bytes(arrays)


def _document(arrays: dict[str, np.ndarray]) -> dict:
    raw = arrays.get(_DOC)
    if raw is None or raw.dtype != np.uint8 or raw.ndim != 1:
        raise ValueError("not an NLP snapshot (no document)")
    try:
        doc = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"not an NLP snapshot (its document is not JSON: {e})") from None
    if not isinstance(doc, dict):
        raise ValueError("not an NLP snapshot (its document is not an object)")
    return doc


def _groups(doc: dict, arrays: dict[str, np.ndarray]) -> list[dict]:
    """Each group's fields and arrays, cut from the concatenated tables; types and sizes checked
    (ValueError on anything else)."""
    groups, sizes = doc.get("groups"), arrays.get("sizes")
    if not isinstance(groups, list) or sizes is None or sizes.dtype != np.int64 or sizes.shape != (len(groups), 4):
        raise ValueError("the NLP snapshot has no group table")
    for a, dtype in _ARRAYS.items():
        v = arrays.get(a)
        if v is None or v.dtype != np.dtype(dtype) or v.ndim != 1:
            raise ValueError(f"the NLP snapshot lacks its {a} table of {np.dtype(dtype)}")
    if sizes.size and sizes.min() < 0:
        raise ValueError("the NLP snapshot's group table has negative sizes")
    at = dict.fromkeys(_ARRAYS, 0)
    out = []
    for i, (g, (n, nv, nc, nr)) in enumerate(zip(groups, sizes.tolist())):
        if not (isinstance(g, dict) and isinstance(g.get("name"), str) and isinstance(g.get("has_cost"), bool)
                and isinstance(g.get("points"), bool) and (g.get("phase") is None or type(g.get("phase")) is int)):
            raise ValueError(f"the NLP snapshot's group {i} is malformed")
        d = {"name": g["name"], "phase": g["phase"], "has_cost": g["has_cost"]}
        for a, shape in (("widx", (n, nv)), ("c", (n, nc)), ("keep", (n, nr)), ("eq", (nr,)), ("tau", (n,)),
                         ("points", (n,))):
            if a == "points" and not g["points"]:
                d[a] = None
                continue
            k = int(np.prod(shape))
            v = arrays[a][at[a]:at[a] + k]
            if v.size != k:
                raise ValueError(f"the NLP snapshot's {a} table is too short for group {i}")
            d[a], at[a] = v.reshape(shape), at[a] + k
        out.append(d)
    if any(at[a] != arrays[a].size for a in _ARRAYS):
        raise ValueError("the NLP snapshot's tables are longer than its groups")
    return out


def restore(problem: Problem, blob: bytes, compile: bool | None = None,
            progress: Callable[[str], None] | None = None) -> NLP:
    """The NLP of `problem` from `snapshot()` bytes of an NLP built from a problem of the same structure
    (the caller keys the snapshots by it).

    Raises:
        ValueError: the bytes are not a snapshot of this format, or do not fit `problem`.
    """
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except Exception as e:  # not an archive, a damaged one, or an object array (pickle refused)
        raise ValueError(f"not an NLP snapshot ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") \
            from None
    doc = _document(arrays)
    if doc.get("format") != SNAPSHOT_FORMAT:
        raise ValueError(f"NLP snapshot format {doc.get('format')!r}, expected {SNAPSHOT_FORMAT!r}")
    try:
        transcription = Transcription(doc.get("transcription"))
    except ValueError:
        raise ValueError(f"the NLP snapshot's transcription {doc.get('transcription')!r} is unknown") from None
    key = doc.get("key")
    if not isinstance(key, str):
        raise ValueError("the NLP snapshot has no content key")
    per_element = 2 if transcription is Transcription.HERMITE_SIMPSON else 1
    npts = doc.get("npts")
    fits = (isinstance(npts, list) and problem.p.numel() == doc.get("np")
            and [ph.elements for ph in problem.phases] == [(n - 1) // per_element for n in npts]
            # a free final time is one more variable, and the kernels read it instead of t_final
            and problem.free_final_time == doc.get("free_final_time"))
    if not fits:
        raise ValueError("the NLP snapshot does not fit the problem (parameters, phases, elements or a free "
                         "final time differ)")
    nlp = NLP.from_tables(problem, transcription, key, _groups(doc, arrays), compile=compile, progress=progress)
    if (nlp.nw, nlp.ng, list(nlp.npts)) != (doc.get("nw"), doc.get("ng"), npts):
        raise ValueError(f"the NLP snapshot does not fit the problem ({doc.get('nw')} variables and {doc.get('ng')} "
                         f"rows recorded, {nlp.nw} and {nlp.ng} restored)")
    return nlp
