"""Every file graspgait writes goes through here: a temporary file beside the target, then a rename,
so a reader never sees a half-written file and an interrupted run leaves none behind."""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from pathlib import Path
from typing import Iterator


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
