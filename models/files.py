"""Every file graspgait writes goes through here: a temporary file beside the target, then a rename,
so a reader never sees a half-written file and an interrupted run leaves none behind; and a command's
files go into their folder as one set (`OutputSet`): all of them, or none."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json as _json
import math
import numbers
import os
import re
import secrets
import shutil
import socket
import time
import zipfile
from pathlib import Path
from typing import Any, Callable, ContextManager, Iterator, Mapping, Sequence


_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.[0-9a-f]{12}\.tmp$")


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")


def target_of(path: str | os.PathLike) -> Path:
    """The file a temporary path stands for (`path` itself if it is not one): the target of an
    `atomic_path` temporary file, and a file of an `OutputSet`'s staging folder as the file it becomes in
    the output folder; so that a message about a failed write names the user's file, not ours."""
    path = Path(path)
    m = _TEMP_NAME.match(path.name)
    path = path.with_name(m.group("name")) if m else path
    for stage, out in list(_STAGED.items()):
        with contextlib.suppress(ValueError):
            return out / path.relative_to(stage)
    return path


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
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(e, OSError) and not e.filename:  # a write() that failed says no file: name ours
            e.filename = str(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically (see `atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # every member's timestamp: an archive's bytes depend on its arrays only


def npz_bytes(arrays: Mapping[str, Any]) -> bytes:
    """An .npz archive of the arrays (uncompressed, fixed order and timestamps: the same bytes for the
    same arrays), every one written without pickle."""
    import numpy as np  # here: most writers of this module need no numpy

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME), member.getvalue())
    return buf.getvalue()


# --- a command's files as one set ------------------------------------------------------------------------------
_STAGED: dict[Path, Path] = {}
"""Staging folders of the sets being written in this process -> their output folders (`target_of`)."""
SET_MARK = "graspgait-set-"
_SET_RE = re.compile(r"^\.(?:(?P<sibling>.+)\.)?graspgait-set-(?P<host>[0-9a-f]{8})-(?P<pid>[0-9]{1,10})-[0-9a-f]{12}$")
COMMIT_RECORD = ".commit.json"
"""In a staging folder: the set's names, written when its files start to move into place."""
STALE_SET_S = 3600.0
"""A staging folder this old belongs to no live command, whatever its process id says (a set is written in
seconds)."""


def _host() -> str:
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on a folder (flock on the folder itself: nothing is created), so that two
    commands never move their sets into one folder at once. No-op where flock is missing."""
    try:
        import fcntl
    except ImportError:  # Windows
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _replace_into(stage: Path, out: Path, names: Sequence[str], remove: Sequence[str]) -> None:
    """Move the staged files `names` over their namesakes in `out`, and remove `remove` there, all or
    nothing: the commit record goes first (so a process killed half-way is completed by `recover_sets`),
    every file replaced is kept as a hard link (or moved) into the staging folder until the last one is
    in place, and on an error the ones already moved are put back before the error is raised."""
    backups = stage / ".old"
    os.mkdir(backups)
    remove = [n for n in remove if os.path.lexists(out / n)]
    atomic_write_text(stage / COMMIT_RECORD, _json.dumps({"names": list(names), "remove": remove}) + "\n")
    done: list[str] = []
    try:
        for name in [*names, *remove]:
            target, backup = out / name, backups / name
            if os.path.lexists(target):
                try:
                    os.link(target, backup, follow_symlinks=False)
                except OSError:  # no hard links here (some network and FAT file systems): move it instead
                    os.replace(target, backup)
            done.append(name)
            if name in names:
                os.replace(stage / name, target)
            elif os.path.lexists(target):
                os.unlink(target)
    except BaseException:
        for name in reversed(done):
            target, backup = out / name, backups / name
            with contextlib.suppress(OSError):
                if os.path.lexists(backup):
                    os.replace(backup, target)
                elif name in names and os.path.lexists(target):
                    os.unlink(target)
        with contextlib.suppress(OSError):
            os.unlink(stage / COMMIT_RECORD)
        raise


def _finish(stage: Path, out: Path) -> None:
    """Complete the commit of a staging folder left by a process that died while moving its set into
    `out` (its commit record says which files), or drop one that never started (no record)."""
    try:
        record = _json.loads((stage / COMMIT_RECORD).read_text(encoding="utf-8"))
        names, remove = list(record["names"]), list(record["remove"])
    except (OSError, ValueError, KeyError, TypeError):
        shutil.rmtree(stage, ignore_errors=True)
        return
    if os.path.isdir(out):
        for name in names:
            if isinstance(name, str) and "/" not in name and os.path.lexists(stage / name):
                os.replace(stage / name, out / name)
        for name in remove:
            if isinstance(name, str) and "/" not in name and os.path.lexists(out / name):
                with contextlib.suppress(OSError):
                    os.unlink(out / name)
    shutil.rmtree(stage, ignore_errors=True)


def recover_sets(out_dir: str | os.PathLike) -> None:
    """Deal with what commands that died (kill -9, a crash) left around `out_dir`: a set whose move
    into place had begun is completed (so the folder holds that complete set), a set still being staged
    is dropped. Only staging folders of dead processes on this host, or older than STALE_SET_S, are
    touched."""
    out = Path(out_dir)
    host, now = _host(), time.time()
    places = [(out, lambda m: m.group("sibling") is None)]
    places.append((out.parent, lambda m: m.group("sibling") == out.name))
    for folder, mine in places:
        try:
            names = os.listdir(folder)
        except OSError:
            continue
        for name in names:
            m = _SET_RE.match(name)
            if not m or not mine(m):
                continue
            stage = folder / name
            try:
                st = os.lstat(stage)
            except OSError:
                continue
            dead = m.group("host") == host and not _alive(int(m.group("pid")))
            if not (dead or now - st.st_mtime > STALE_SET_S) or not os.path.isdir(stage) or os.path.islink(stage):
                continue
            if os.path.isdir(out):
                with _folder_lock(out):
                    _finish(stage, out)
            else:
                shutil.rmtree(stage, ignore_errors=True)


class OutputSet:
    """A command's files, written as one set: into a staging folder, then moved into `out_dir` together.

    ``with OutputSet(out, names) as stage:`` gives the folder to write every file of `names` into. When the
    block ends normally the set is moved into place: when `out` does not exist, by renaming the staging
    folder (a sibling of `out`) to it — one atomic step; when it exists, each staged file replaces its
    namesake (the staging folder is then inside `out`, on its file system) and the files of `remove` there
    are removed, all under `critical` (the caller's way to hold off interrupts) and a lock on the folder,
    with the replaced files kept until the last is in place and put back on any error. When the block
    raises (an error, a full disk, an interrupt), the staging folder is removed: nothing of this set
    remains, and `out` holds exactly what it held before. A process killed (SIGKILL) while moving its set
    leaves a commit record, and the next OutputSet on that folder completes the move first
    (`recover_sets`). Folders created for `out`'s parents are removed again when the set is not written.
    """

    def __init__(self, out_dir: str | os.PathLike, names: Sequence[str], *, remove: Sequence[str] = (),
                 critical: Callable[[], ContextManager] = contextlib.nullcontext):
        self.out = Path(out_dir)
        self.names = tuple(names)
        self.remove = tuple(n for n in remove if n not in self.names)
        self.critical = critical
        self.stage: Path | None = None
        self._created: list[Path] = []

    def __enter__(self) -> Path:
        recover_sets(self.out)
        tag = f"{SET_MARK}{_host()}-{os.getpid()}-{secrets.token_hex(6)}"
        if os.path.isdir(self.out):
            self.inside, stage = True, self.out / f".{tag}"
        else:
            self.inside = False
            parent = self.out.absolute().parent
            missing = []
            while not os.path.lexists(parent):
                missing.append(parent)
                parent = parent.parent
            for p in reversed(missing):
                os.mkdir(p)
                self._created.append(p)
            stage = self.out.absolute().parent / f".{self.out.name}.{tag}"
        try:
            os.mkdir(stage)  # mode 0o777 minus the umask: what the output folder gets when it is renamed into place
        except OSError as e:
            for p in reversed(self._created):
                with contextlib.suppress(OSError):
                    os.rmdir(p)
            raise OSError(e.errno, e.strerror, str(self.out)) from None
        self.stage = stage
        _STAGED[stage] = self.out
        return stage

    def __exit__(self, exc_type, exc, tb) -> bool:
        ok = False
        try:
            if exc_type is None:
                self._commit()
                ok = True
        except OSError as e:
            exc = e
            raise
        finally:
            if isinstance(exc, OSError):  # name the user's file, not the staging folder's (`target_of`)
                for attr in ("filename", "filename2"):
                    if getattr(exc, attr, None):
                        setattr(exc, attr, str(target_of(getattr(exc, attr))))
            _STAGED.pop(self.stage, None)
            if os.path.lexists(self.stage):
                shutil.rmtree(self.stage, ignore_errors=True)
            if not ok:
                for p in reversed(self._created):
                    with contextlib.suppress(OSError):
                        os.rmdir(p)
        return False

    def _commit(self) -> None:
        missing = [n for n in self.names if not os.path.isfile(self.stage / n)]
        if missing:
            raise RuntimeError(f"the output set lacks {missing}: nothing was moved into {str(self.out)!r}")
        with self.critical():
            if not self.inside:
                try:
                    os.rename(self.stage, self.out)
                    return
                except OSError as e:  # `out` appeared meanwhile (another command): replace file by file
                    if e.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.EISDIR) or not os.path.isdir(self.out):
                        raise
            with _folder_lock(self.out):
                _replace_into(self.stage, self.out, self.names, self.remove)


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
