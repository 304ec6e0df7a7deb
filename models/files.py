"""Every file graspgait writes goes through here: a temporary file beside the target, then a rename,
so a reader never sees a half-written file and an interrupted run leaves none behind."""

from __future__ import annotations

import contextlib
import json as _json
import math
import numbers
import os
import re
import secrets
from pathlib import Path
from typing import Any, Iterator, Mapping


_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.[0-9a-f]{12}\.tmp$")


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def target_of(path: str | os.PathLike) -> Path:
    """The file a temporary path of `atomic_path` stands for (`path` itself if it is not one), so that
    a message about a failed write names the user's file, not ours."""
    path = Path(path)
    m = _TEMP_NAME.match(path.name)
    return path.with_name(m.group("name")) if m else path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside `path` for a writer that needs a file name; renamed onto `path` when
    the block ends normally, removed when it raises (interrupts included).

    The temporary file is created empty with mode 0o666 minus the process umask, the permissions a
    plain ``open(path, "w")`` gives.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically (see `atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_text(obj, *, sort_keys: bool = False) -> str:
    """``json.dumps(obj, indent=1, allow_nan=False, sort_keys=sort_keys) + "\\n"``, the same text, faster.

    Python's json module encodes in pure Python whenever it indents; a plan's tables are tens of
    thousands of numbers, so lists of plain numbers are joined here in one step (float.__repr__, as json
    does) and only the structure around them is walked.

    Raises:
        ValueError: a NaN or infinity anywhere (JSON has neither).
        TypeError: a value json cannot encode.
    """
    parts: list[str] = []
    _encode(obj, 0, sort_keys, parts)
    parts.append("\n")
    return "".join(parts)


def _number(v) -> str:
    if v is True:
        return "true"
    if v is False:
        return "false"
    if isinstance(v, int):
        return int.__repr__(v)
    if v != v or v in (_INF, -_INF):
        raise ValueError(f"Out of range float values are not JSON compliant: {v!r}")
    return float.__repr__(v)


_INF = float("inf")


def _encode(o, level: int, sort_keys: bool, parts: list[str]) -> None:
    if isinstance(o, str):
        parts.append(_json.encoder.encode_basestring_ascii(o))
    elif o is None:
        parts.append("null")
    elif isinstance(o, (int, float)):  # bool included
        parts.append(_number(o))
    elif isinstance(o, (list, tuple)):
        if not o:
            parts.append("[]")
            return
        ind = "\n" + " " * (level + 1)
        try:  # a row of floats: one join (float.__repr__ refuses ints, bools and everything else)
            s = ("," + ind).join(map(float.__repr__, o))
        except TypeError:
            pass
        else:
            if "n" in s:  # "nan", "inf": no other float's repr has an n
                raise ValueError("Out of range float values are not JSON compliant")
            parts += ("[", ind, s, "\n", " " * level, "]")
            return
        if isinstance(o[0], (list, tuple)):  # a table (rows of floats): each row joined in one step
            ind2 = "\n" + " " * (level + 2)
            try:
                rows = [("," + ind2).join(map(float.__repr__, r)) if r else None for r in o]
            except TypeError:
                pass
            else:
                if None not in rows and not any("n" in r for r in rows):
                    close = "\n" + " " * (level + 1) + "]"
                    parts += ("[", ind, "[", ind2, (close + "," + ind + "[" + ind2).join(rows), close,
                              "\n", " " * level, "]")
                    return
        parts.append("[")
        for i, v in enumerate(o):
            parts.append(ind if i == 0 else "," + ind)
            _encode(v, level + 1, sort_keys, parts)
        parts += ("\n", " " * level, "]")
    elif isinstance(o, dict):
        if not o:
            parts.append("{}")
            return
        items = [(_json_key(k), v) for k, v in o.items()]
        if sort_keys:
            items.sort(key=lambda kv: kv[0])
        ind = "\n" + " " * (level + 1)
        parts.append("{")
        for i, (k, v) in enumerate(items):
            parts += (ind if i == 0 else "," + ind, _json.encoder.encode_basestring_ascii(k), ": ")
            _encode(v, level + 1, sort_keys, parts)
        parts += ("\n", " " * level, "}")
    else:
        raise TypeError(f"Object of type {type(o).__name__} is not JSON serializable")


def _json_key(k) -> str:
    """A dict key as json writes it (strings as they are; numbers, bools and None as their JSON text)."""
    if isinstance(k, str):
        return k
    if k is None:
        return "null"
    if isinstance(k, (int, float)):
        return _number(k)
    raise TypeError(f"keys must be str, int, float, bool or None, not {type(k).__name__}")


def json_kind(v: Any) -> str:
    """What a JSON value is, briefly, for messages: "a bool (true)", "null", "a string '12'", "an object",
    "a list of 3", "Infinity", "0.5", ..."""
    if isinstance(v, bool):
        return f"a bool ({str(v).lower()})"
    if v is None:
        return "null"
    if isinstance(v, str):
        return f"a string {v[:40]!r}" + ("..." if len(v) > 40 else "")
    if isinstance(v, Mapping):
        return "an object"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, float) and not math.isfinite(v):
        return {math.inf: "Infinity", -math.inf: "-Infinity"}.get(v, "NaN")
    if isinstance(v, numbers.Real):
        return f"{v!r}"
    return type(v).__name__
