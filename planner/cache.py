"""Compiled planner kernels, cached on disk: one shared library per NLP structure.

The NLP's assembled functions (objective and constraints, gradient, Jacobian, Hessian of the
Lagrangian, and its reverse derivative) are generated as C by CasADi, compiled once with the system's C
compiler and kept under a key of everything that defines them: the NLP's content (kernels, index tables,
rows; see `NLP.key`), the planner's code, CasADi's version and the compiler flags. A later process with
the same structure loads the library in milliseconds.

Beside the libraries, the cache keeps transcription snapshots (`graspgait.planner.snapshot`, files
``*.nlp``): the NLP's layout, kernels and index tables, keyed by the caller's structure key, the code that builds
problems and the Python, CasADi and numpy versions. A fresh process restores its NLP from one instead of
transcribing the problem again (`graspgait.planner.reuse`).

Where: ``$GRASPGAIT_CACHE`` if set, else the platform's cache folder (``$XDG_CACHE_HOME/graspgait`` or
``~/.cache/graspgait`` on Linux, ``~/Library/Caches/graspgait`` on macOS, ``%LOCALAPPDATA%\\graspgait\\Cache``
on Windows). Writes are atomic (a temporary file, then a rename), so two processes that fill the cache
at once both end with a complete library. ``GRASPGAIT_COMPILE=0`` turns compilation off; without a
C compiler (``$CC``, else gcc, cc or clang on PATH) the planner silently uses its uncompiled kernels.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Callable

import casadi as ca

from graspgait.models.files import atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)

CFLAGS = ("-O2", "-fPIC", "-shared")
"""Compiler flags (part of the key)."""
FUNCTIONS = ("gg_nlp", "gg_grad_f", "gg_jac_g", "gg_hess_l", "adj1_gg_nlp")
"""The functions a library holds (`NLP._assemble`)."""
COMPILE_TIMEOUT_S = 600
_SUFFIX = ".dll" if sys.platform == "win32" else ".so"
SNAPSHOT_SUFFIX = ".nlp"
"""Transcription snapshots (`graspgait.planner.snapshot`): a fresh process loads one instead of building
the NLP."""
_OFF = ("0", "no", "false", "off")


def _source_hash(files) -> str:
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        with contextlib.suppress(OSError):
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


_HERE = Path(__file__).resolve().parent
CODE_VERSION = _source_hash([_HERE / "transcription.py", _HERE / "cache.py"])
"""Hash of the code that writes the libraries (the transcription's assembly and this module)."""


@functools.cache
def problem_code_version() -> str:
    """Hash of every module that can shape a problem's transcription (the planner and the models)."""
    return _source_hash(sorted(_HERE.glob("*.py")) + sorted((_HERE.parent / "models").glob("*.py")))


def snapshot_key(structure: str) -> str:
    """The cache key of a transcription snapshot: the caller's structure key (its repr), the code that
    builds problems, and the versions of Python, CasADi and numpy (the snapshot is a pickle)."""
    import numpy as np

    parts = (structure, problem_code_version(), "%d.%d" % sys.version_info[:2], ca.__version__, np.__version__)
    return "t" + hashlib.sha256("|".join(parts).encode()).hexdigest()[:31]


def load_snapshot(key: str) -> bytes | None:
    """The snapshot bytes stored under `key`, or None (also when the file cannot be read)."""
    try:
        return (cache_dir() / f"{key}{SNAPSHOT_SUFFIX}").read_bytes()
    except OSError:
        return None


def store_snapshot(key: str, data: bytes) -> None:
    """Store snapshot bytes under `key` atomically; a cache that cannot be written is skipped (logged)."""
    try:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(folder / f"{key}{SNAPSHOT_SUFFIX}", data)
    except OSError as e:
        log.info("the transcription cache in %s cannot be written (%s)", cache_dir(), e)


def cache_dir() -> Path:
    """The folder of compiled kernels: $GRASPGAIT_CACHE, else the platform's cache folder."""
    env = os.environ.get("GRASPGAIT_CACHE")
    if env:
        return Path(env).expanduser()
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local")) / "graspgait" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "graspgait"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache") / "graspgait"


def compile_enabled(flag: bool | None = None) -> bool:
    """Whether to compile: an explicit flag wins, else GRASPGAIT_COMPILE (default on)."""
    if flag is not None:
        return bool(flag)
    return os.environ.get("GRASPGAIT_COMPILE", "1").strip().lower() not in _OFF


def compiler() -> str | None:
    """Path of the C compiler to use ($CC, else gcc, cc or clang on PATH), or None."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    for name in ("gcc", "cc", "clang"):
        found = shutil.which(name)
        if found:
            return found
    return None


def library_key(nlp_key: str) -> str:
    """The cache key of an NLP: its content key, the planner's code, CasADi's version, the flags."""
    h = hashlib.sha256("|".join((nlp_key, CODE_VERSION, ca.__version__, " ".join(CFLAGS))).encode())
    return h.hexdigest()[:32]


def _load(path: Path) -> dict:
    return {name: ca.external(name, str(path)) for name in FUNCTIONS}


def load_or_compile(nlp_key: str, assemble: Callable[[], dict], progress: Callable[[str], None] | None = None,
                    describe: dict | None = None) -> tuple[dict | None, str]:
    """The NLP's compiled functions: from the cache, else compiled now (and cached), else None.

    Args:
        nlp_key: `NLP.key`.
        assemble: builds the functions to compile (`NLP._assemble`), called only on a cache miss.
        progress: told, in one line, when a compile starts (it takes seconds).
        describe: a readable summary of the structure, stored beside the library.

    Returns:
        (functions or None, event): event is "hit", "compiled", "no-compiler" or "failed: ...".
    """
    key = library_key(nlp_key)
    folder = cache_dir()
    lib = folder / f"{key}{_SUFFIX}"
    if lib.is_file():
        try:
            return _load(lib), "hit"
        except Exception as e:  # a damaged file: compile it again
            log.warning("cached kernel library %s cannot be loaded (%s); compiling it again", lib, e)
    cc = compiler()
    if cc is None:
        log.info("no C compiler found: using the uncompiled planner kernels")
        return None, "no-compiler"
    import secrets  # only a compile needs these (a cache hit stays light)
    import subprocess
    import tempfile

    say = progress or (lambda _m: None)
    say(f"compiling the planner's kernels for this problem structure with {Path(cc).name} "
        f"(once, a few seconds; cached in {folder})")
    t0 = time.perf_counter()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fns = assemble()
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            cg = ca.CodeGenerator(f"k{key}.c")
            for name in FUNCTIONS:
                cg.add(fns[name])
            cg.generate(tmp + os.sep)
            src = Path(tmp) / f"k{key}.c"
            out = Path(tmp) / f"k{key}{_SUFFIX}"
            r = subprocess.run([cc, *CFLAGS, "-o", str(out), str(src), "-lm"], capture_output=True, text=True,
                               timeout=COMPILE_TIMEOUT_S)
            if r.returncode != 0:
                raise RuntimeError(f"{Path(cc).name} exited {r.returncode}: {r.stderr.strip()[-300:]}")
            # a unique name beside the target, then one rename: readers see no half-written library
            final_tmp = folder / f".{key}.{secrets.token_hex(6)}{_SUFFIX}"
            shutil.move(str(out), final_tmp)
            os.replace(final_tmp, lib)
        compile_s = time.perf_counter() - t0
        meta = {"key": key, "nlp_key": nlp_key, "code_version": CODE_VERSION, "casadi": ca.__version__,
                "compiler": Path(cc).name, "cflags": list(CFLAGS), "compile_s": round(compile_s, 3),
                "created_unix_s": int(time.time()), "structure": describe or {}}
        atomic_write_text(folder / f"{key}.json", json.dumps(meta, indent=1) + "\n")
        return _load(lib), "compiled"
    except Exception as e:  # no working compiler after all: the uncompiled kernels do the same work
        log.warning("compiling the planner kernels failed (%s); using the uncompiled kernels", e)
        return None, f"failed: {str(e).splitlines()[0][:200] if str(e) else type(e).__name__}"


def info() -> dict:
    """What the cache holds: its folder, and per library its key, size, age and structure."""
    folder = cache_dir()
    entries = []
    if folder.is_dir():
        for lib in sorted(folder.glob(f"*{_SUFFIX}")):
            if lib.name.startswith("."):
                continue
            meta = {}
            with contextlib.suppress(OSError, ValueError):
                meta = json.loads((folder / f"{lib.stem}.json").read_text())
            entries.append({"key": lib.stem, "bytes": lib.stat().st_size, "structure": meta.get("structure", {}),
                            "compile_s": meta.get("compile_s"), "created_unix_s": meta.get("created_unix_s"),
                            "casadi": meta.get("casadi"), "current": meta.get("code_version") == CODE_VERSION})
    snaps = [f.stat().st_size for f in folder.glob(f"*{SNAPSHOT_SUFFIX}") if not f.name.startswith(".")] \
        if folder.is_dir() else []
    return {"folder": str(folder), "compiler": compiler(), "compile_enabled": compile_enabled(),
            "libraries": entries, "transcriptions": len(snaps),
            "bytes": sum(e["bytes"] for e in entries) + sum(snaps)}


def clear() -> int:
    """Remove every cached library (and its description) and transcription snapshot; returns how many
    libraries were removed."""
    folder = cache_dir()
    n = 0
    if not folder.is_dir():
        return 0
    for f in folder.iterdir():
        if f.suffix in (_SUFFIX, ".json", SNAPSHOT_SUFFIX) or f.name.startswith("."):
            if f.is_dir():
                shutil.rmtree(f, ignore_errors=True)
                continue
            n += f.suffix == _SUFFIX and not f.name.startswith(".")
            with contextlib.suppress(FileNotFoundError):
                f.unlink()
    return n
