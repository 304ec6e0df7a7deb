"""Compiled planner kernels and transcription snapshots, cached on disk; only what this user wrote is used.

The NLP's assembled functions (objective and constraints, gradient, Jacobian, Hessian of the
Lagrangian, and its reverse derivative) are generated as C by CasADi, compiled once with the system's C
compiler and kept under a key of everything that defines them: the NLP's content (kernels, index tables,
rows; see `NLP.key`), the planner's code, CasADi's version and the compiler flags. A later process with
the same structure loads the library in milliseconds.

Beside the libraries, the cache keeps transcription snapshots (`graspgait.planner.snapshot`): the NLP's
index tables and the rows its de-duplication kept, as numpy arrays and JSON (no pickle, no code), keyed
by the caller's structure key, the code that builds problems and the Python, CasADi and numpy versions.
A fresh process restores its NLP from one instead of transcribing the problem again
(`graspgait.planner.reuse`).

Trust (docs/formats.md, "The compiled-kernel cache"):
- The folder is created with mode 0700. A folder that is not owned by this user, or that group or others
  may write (or whose parents others may write, unless sticky like /tmp), is not used at all: the planner
  runs without the cache (uncompiled kernels, no snapshots) and says why in one line.
- Every entry is a regular file owned by this user and not writable by group or others, and its record
  (``<key>.json``, ``t<key>.json``) gives its SHA-256: the bytes are hashed before they are used, a
  library before it is loaded (dlopen runs code). A damaged, truncated, foreign or unrecorded entry is
  rebuilt, never used, with one warning line.
- `clear` removes only names the cache makes and refuses a folder that holds anything else.
- A compile builds in ``.build-<host>-<pid>-<random>``; one killed on the way (kill -9) is removed by the
  next process that uses the cache (its process is gone, or it is older than a compile may take).

A structure's first plan does not wait for its compile (``GRASPGAIT_COMPILE`` unset or ``background``):
it solves with the uncompiled kernels (the same plan, to the bit) while a detached copy of this process
(`os.fork`, then its own session, lowest priority, no terminal, stdio on /dev/null) compiles them into
the cache for the next plan, through the same path a waited-for compile takes: a build folder of its own,
the record (with the library's SHA-256) written before the library is renamed into place, so a reader sees
either no library or a complete, recorded one. A lock file ``.compiling-<key>`` (created exclusively,
naming the compiler's host and process) keeps a second one of the same key from starting; a killed one
leaves a lock whose process is gone (or older than a compile may take), which the next process removes.
``GRASPGAIT_COMPILE=1`` (or ``wait``) compiles before solving, showing its progress against an estimate;
where `os.fork` is missing (Windows) the compile is waited for.

Where: ``$GRASPGAIT_CACHE`` if set (an empty value is an error), else the platform's cache folder
(``$XDG_CACHE_HOME/graspgait`` or ``~/.cache/graspgait`` on Linux, ``~/Library/Caches/graspgait`` on
macOS, ``%LOCALAPPDATA%\\graspgait\\Cache`` on Windows). Writes are atomic (a temporary file, then a
rename), so two processes that fill the cache at once both end with a complete entry.
``GRASPGAIT_COMPILE=0`` turns compilation off; without a C compiler (``$CC``, else gcc, cc or clang on
PATH) the planner silently uses its uncompiled kernels.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import re
import shutil
import socket
import stat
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
COMPILE_ESTIMATE_S_PER_VARIABLE = 0.006
"""A compile's expected seconds per NLP variable before the cache has timed one (the default structure's
3582 variables: 12-21 s with gcc -O2 on 2 cores, 34 s on 2 cores under a load of 8); later estimates
scale the compiles the cache recorded."""
PROGRESS_EVERY_S = 5.0  # a waited-for compile says how far it is this often
STALE_AFTER_S = 2 * COMPILE_TIMEOUT_S
"""A build folder or temporary file older than this is left over from a process that died (a compile
is stopped after COMPILE_TIMEOUT_S), whatever its process id says."""
_SUFFIX = ".dll" if sys.platform == "win32" else ".so"
SNAPSHOT_SUFFIX = ".npz"
"""Transcription snapshots (`graspgait.planner.snapshot`): numpy arrays, read with allow_pickle=False."""
LEGACY_SNAPSHOT_SUFFIX = ".nlp"
"""Snapshots of earlier versions (pickles): never read; `clear` removes them."""
LIBRARY_RECORD = "graspgait.kernel-library/2"
SNAPSHOT_RECORD = "graspgait.snapshot-record/1"
RECORD_MAX_BYTES = 1 << 20
"""A record (``*.json``) larger than this is not one of ours."""
_OFF = ("0", "no", "false", "off")
_SAFE_MODE_BITS = stat.S_IWGRP | stat.S_IWOTH

# Every name the cache makes (`clear` removes these and nothing else)
_LIB_RE = re.compile(r"^[0-9a-f]{32}" + re.escape(_SUFFIX) + "$")
_LIB_RECORD_RE = re.compile(r"^[0-9a-f]{32}\.json$")
_SNAP_RE = re.compile(r"^t[0-9a-f]{31}\.npz$")
_SNAP_RECORD_RE = re.compile(r"^t[0-9a-f]{31}\.json$")
_LEGACY_SNAP_RE = re.compile(r"^t[0-9a-f]{31}\.nlp$")
_LOCK_RE = re.compile(r"^\.compiling-(?P<key>[0-9a-f]{32})$")  # a compile under way (`_take_lock`)
_ENTRY_RES = (_LIB_RE, _LIB_RECORD_RE, _SNAP_RE, _SNAP_RECORD_RE, _LEGACY_SNAP_RE, _LOCK_RE)
_TEMP_RE = re.compile(r"^\.(?P<name>[^/]+)\.[0-9a-f]{12}\.tmp$")  # models.files.atomic_path
_LIB_TEMP_RE = re.compile(r"^\.[0-9a-f]{32}\.[0-9a-f]{12}" + re.escape(_SUFFIX) + "$")  # a compile's last step
_BUILD_RE = re.compile(r"^\.build-(?:(?P<host>[0-9a-f]{8})-(?P<pid>[0-9]{1,10})-)?[a-z0-9_]{8}$")


class CacheError(ValueError):
    """The cache cannot be used as configured (an empty GRASPGAIT_CACHE), or `clear` refuses a folder."""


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
    builds problems, and the versions of Python, CasADi and numpy."""
    import numpy as np

    parts = (structure, problem_code_version(), "%d.%d" % sys.version_info[:2], ca.__version__, np.__version__)
    return "t" + hashlib.sha256("|".join(parts).encode()).hexdigest()[:31]


# --- where, and whether it can be trusted ------------------------------------------------------------------
def check_env() -> None:
    """Raise CacheError if GRASPGAIT_CACHE is set but empty (the command line checks it first)."""
    env = os.environ.get("GRASPGAIT_CACHE")
    if env is not None and not env.strip():
        raise CacheError("GRASPGAIT_CACHE is set but empty: give the cache a folder, or unset it for the default "
                         f"({_default_dir()})")


def _default_dir() -> Path:
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local")) / "graspgait" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "graspgait"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache") / "graspgait"


def cache_dir() -> Path:
    """The folder of the cache: $GRASPGAIT_CACHE, else the platform's cache folder.

    Raises:
        CacheError: GRASPGAIT_CACHE is set but empty (it is not taken for the current folder).
    """
    check_env()
    env = os.environ.get("GRASPGAIT_CACHE")
    return Path(env).expanduser() if env else _default_dir()


def _uid() -> int | None:
    return os.geteuid() if hasattr(os, "geteuid") else None


def _mode_problem(st: os.stat_result, what: str) -> str | None:
    """Why an entry or folder with this stat is not ours to trust, or None."""
    uid = _uid()
    if uid is None:  # Windows: no owners or modes to check
        return None
    if st.st_uid != uid:
        return f"{what} is owned by uid {st.st_uid}, not by this user (uid {uid})"
    if st.st_mode & _SAFE_MODE_BITS:
        return f"{what} is writable by {'others' if st.st_mode & stat.S_IWOTH else 'its group'} " \
               f"(mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def folder_problem(folder: Path) -> str | None:
    """Why the cache folder cannot be trusted (it exists), or None: it must be a directory owned by this
    user that group and others cannot write, under parents that only root or this user can change (a
    sticky world-writable parent such as /tmp is fine)."""
    uid = _uid()
    try:
        st = os.stat(folder)
    except OSError as e:
        return f"it cannot be read ({e.strerror})"
    if not stat.S_ISDIR(st.st_mode):
        return "it is not a directory"
    if uid is None:
        return None
    why = _mode_problem(st, "it")
    if why:
        return why
    real = Path(os.path.realpath(folder))
    for parent in real.parents:
        try:
            pst = os.stat(parent)
        except OSError as e:
            return f"its parent {str(parent)!r} cannot be read ({e.strerror})"
        if pst.st_uid not in (0, uid):
            return f"its parent {str(parent)!r} is owned by uid {pst.st_uid} (only root or this user may own it)"
        if pst.st_mode & _SAFE_MODE_BITS and not pst.st_mode & stat.S_ISVTX:
            return (f"its parent {str(parent)!r} is writable by group or others and not sticky (mode "
                    f"{stat.S_IMODE(pst.st_mode):04o}): another user could replace the cache")
    return None


_SAID: set[str] = set()
_CLEANED: set[str] = set()


def _warn_once(text: str) -> None:
    if text not in _SAID:
        _SAID.add(text)
        log.warning(text)


def trusted_dir(create: bool = True) -> Path | None:
    """The cache folder if this process may use it (created 0700 if missing and `create`), else None:
    one warning line says why (once per process)."""
    folder = cache_dir()
    if not os.path.lexists(folder):
        if not create:
            return None
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            os.mkdir(folder, 0o700)
            os.chmod(folder, 0o700)
        except FileExistsError:
            pass
        except OSError as e:
            _warn_once(f"the planner cache {str(folder)!r} cannot be created ({e.strerror}); planning without it")
            return None
    why = folder_problem(folder)
    if why:
        _warn_once(f"the planner cache {str(folder)!r} is not used: {why}; planning without it (uncompiled "
                   f"kernels, no snapshots). Use a folder of your own: chmod 700 it, or set GRASPGAIT_CACHE")
        return None
    if str(folder) not in _CLEANED:
        _CLEANED.add(str(folder))
        clean_stale(folder)
    return folder


def _entry_problem(path: Path) -> str | None:
    """Why an existing cache entry cannot be used (not a regular file, not ours, writable by others)."""
    try:
        st = os.lstat(path)
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    return _mode_problem(st, "it")


def _read_entry(path: Path, limit: int | None = None) -> bytes:
    """The bytes of a cache entry, after the ownership check (ValueError says why not)."""
    why = _entry_problem(path)
    if why:
        raise ValueError(why)
    with open(path, "rb") as f:
        data = f.read() if limit is None else f.read(limit + 1)
    if limit is not None and len(data) > limit:
        raise ValueError(f"is larger than {limit} bytes")
    return data


def _record_text(doc: dict) -> str:
    """A record as stored: its fields, then the SHA-256 of their canonical text (`record_sha256`)."""
    body = {k: v for k, v in doc.items() if k != "record_sha256"}
    digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    return json.dumps({**body, "record_sha256": digest}, indent=1, sort_keys=True) + "\n"


def _read_record(path: Path, fmt: str) -> dict:
    """A record (JSON) of this format whose own hash holds (ValueError says why not)."""
    data = _read_entry(path, RECORD_MAX_BYTES)
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError("is not a JSON record") from None
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise ValueError(f"is not a {fmt} record")
    if _record_text(doc) != data.decode("utf-8"):
        raise ValueError("does not match its own hash (damaged)")
    return doc


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _build_prefix() -> str:
    host = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
    return f".build-{host}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    with contextlib.suppress(OSError, IndexError):  # a zombie (killed, not yet reaped) runs no more
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    return True


def clean_stale(folder: Path) -> int:
    """Remove what processes that died left in the cache: build folders whose process (on this host) is
    gone or that are older than STALE_AFTER_S, and temporary files older than that. Returns the count."""
    host = _build_prefix().split("-")[1]
    now = time.time()
    n = 0
    try:
        names = os.listdir(folder)
    except OSError:
        return 0
    for name in names:
        path = folder / name
        try:
            st = os.lstat(path)
        except OSError:
            continue
        old = now - st.st_mtime > STALE_AFTER_S
        m = _BUILD_RE.match(name)
        if m and stat.S_ISDIR(st.st_mode):
            dead = m.group("host") == host and not _alive(int(m.group("pid")))
            if old or dead:
                shutil.rmtree(path, ignore_errors=True)
                n += 1
        elif _LOCK_RE.match(name) and stat.S_ISREG(st.st_mode) and (old or _lock_dead(path, host)):
            with contextlib.suppress(OSError):
                os.unlink(path)
                n += 1
        elif (_TEMP_RE.match(name) or _LIB_TEMP_RE.match(name)) and stat.S_ISREG(st.st_mode) and old:
            with contextlib.suppress(OSError):
                os.unlink(path)
                n += 1
    return n


# --- compile flags and keys ---------------------------------------------------------------------------------
def compile_enabled(flag: bool | None = None) -> bool:
    """Whether to compile: an explicit flag wins, else GRASPGAIT_COMPILE (default on)."""
    if flag is not None:
        return bool(flag)
    return os.environ.get("GRASPGAIT_COMPILE", "1").strip().lower() not in _OFF


def compile_mode() -> str:
    """GRASPGAIT_COMPILE as a mode: "off" (0, no, false, off), "background" (unset or background: solve
    uncompiled now, compile for the next plan) or "wait" (anything else, e.g. 1: compile, then solve)."""
    v = os.environ.get("GRASPGAIT_COMPILE", "background").strip().lower()
    if v in _OFF:
        return "off"
    return "background" if v == "background" else "wait"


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


# --- transcription snapshots -------------------------------------------------------------------------------
def load_snapshot(key: str) -> bytes | None:
    """The snapshot bytes stored under `key` (their hash checked against `t<key>.json`), or None: none
    stored, or one that cannot be trusted (one warning line; the caller transcribes again and stores a
    new one)."""
    folder = trusted_dir()
    if folder is None:
        return None
    data_path, record_path = folder / f"{key}{SNAPSHOT_SUFFIX}", folder / f"{key}.json"
    if not os.path.lexists(data_path):
        return None
    try:
        if not os.path.lexists(record_path):
            raise ValueError("has no record (t<key>.json)")
        record = _read_record(record_path, SNAPSHOT_RECORD)
        if record.get("key") != key:
            raise ValueError(f"its record names another entry ({str(record.get('key'))[:40]!r})")
        data = _read_entry(data_path)
        if len(data) != record.get("bytes") or _sha256(data) != record.get("sha256"):
            raise ValueError("does not match the SHA-256 its record gives (damaged or replaced)")
        return data
    except (OSError, ValueError) as e:
        _warn_once(f"transcription snapshot {str(data_path)!r} is not used: it {e}; transcribing again")
        return None


def store_snapshot(key: str, data: bytes, describe: dict | None = None) -> None:
    """Store snapshot bytes under `key` with their record, atomically; a cache that cannot be written is
    skipped (logged)."""
    folder = trusted_dir()
    if folder is None:
        return
    record = {"format": SNAPSHOT_RECORD, "key": key, "bytes": len(data), "sha256": _sha256(data),
              "created_unix_s": int(time.time()), "structure": describe or {}}
    try:
        atomic_write_bytes(folder / f"{key}{SNAPSHOT_SUFFIX}", data)
        atomic_write_text(folder / f"{key}.json", _record_text(record))
    except OSError as e:
        log.info("the transcription cache in %s cannot be written (%s)", folder, e)


# --- compiled libraries ------------------------------------------------------------------------------------
def _load(path: Path) -> dict:
    return {name: ca.external(name, str(path)) for name in FUNCTIONS}


def _verified_library(key: str, folder: Path) -> Path | None:
    """The library of `key` if its bytes match its record (checked before anything loads it), else None
    (one warning line when one is there but cannot be trusted)."""
    lib, record_path = folder / f"{key}{_SUFFIX}", folder / f"{key}.json"
    if not os.path.lexists(lib):
        return None
    try:
        if not os.path.lexists(record_path):
            raise ValueError("has no record (<key>.json)")
        record = _read_record(record_path, LIBRARY_RECORD)
        if record.get("key") != key:
            raise ValueError(f"its record names another library ({str(record.get('key'))[:40]!r})")
        data = _read_entry(lib)
        if len(data) != record.get("bytes") or _sha256(data) != record.get("sha256"):
            raise ValueError("does not match the SHA-256 its record gives (damaged, truncated or replaced)")
        return lib
    except (OSError, ValueError) as e:
        _warn_once(f"cached kernel library {str(lib)!r} is not loaded: it {e}; compiling it again")
        return None


def load_or_compile(nlp_key: str, assemble: Callable[[], dict], progress: Callable[[str], None] | None = None,
                    describe: dict | None = None, wait: bool = True) -> tuple[dict | None, str]:
    """The NLP's compiled functions: from the cache, else compiled now (and cached), else None; or, when
    not `wait`, the uncompiled functions while a detached process compiles them for the next plan.

    Args:
        nlp_key: `NLP.key`.
        assemble: builds the functions to compile (`NLP._assemble`), called only on a cache miss; what it
            raises propagates (it is not a compiler failure).
        progress: told when a compile starts (with its estimate) and, while one is waited for, how far it is.
        describe: a readable summary of the structure, stored beside the library.
        wait: compile before returning (True), or return the uncompiled functions and compile in the
            background (where `os.fork` exists; module docstring).

    Returns:
        (functions or None, event): event is "hit", "compiled", "background" (the functions are the
        uncompiled ones; a detached compile started), "compiling" (uncompiled; one of the same key is
        under way), "no-compiler", "no-cache" (the folder cannot be trusted) or "failed: ...".
    """
    folder = trusted_dir()
    if folder is None:
        return None, "no-cache"
    key = library_key(nlp_key)
    lib = _verified_library(key, folder)
    if lib is not None:
        try:
            return _load(lib), "hit"
        except Exception as e:  # verified yet not loadable (another CasADi build): compile it again
            log.warning("cached kernel library %s cannot be loaded (%s); compiling it again", lib,
                        str(e).splitlines()[0] if str(e) else type(e).__name__)
    cc = compiler()
    if cc is None:
        log.info("no C compiler found: using the uncompiled planner kernels")
        return None, "no-compiler"
    fns = assemble()
    say = progress or (lambda _m: None)
    estimate = compile_estimate_s(folder, (describe or {}).get("n_variables"))
    if not wait and hasattr(os, "fork"):
        if not _take_lock(folder / f".compiling-{key}"):  # taken here, so no second one starts meanwhile
            return fns, "compiling"
        _compile_detached(folder, key, nlp_key, fns, cc, describe)
        say(f"solving with the uncompiled kernels; compiling them for the next plan of this structure in the "
            f"background ({Path(cc).name}, about {estimate:.0f} s; cached in {folder})")
        return fns, "background"
    say(f"compiling the planner's kernels for this problem structure with {Path(cc).name} "
        f"(once, about {estimate:.0f} s; cached in {folder})")
    try:
        _compile_into(folder, key, nlp_key, fns, cc, describe, say, estimate)
        return _load(folder / f"{key}{_SUFFIX}"), "compiled"
    except Exception as e:  # no working compiler after all: the uncompiled kernels do the same work
        log.warning("compiling the planner kernels failed (%s); using the uncompiled kernels",
                    str(e).splitlines()[0] if str(e) else type(e).__name__)
        return None, f"failed: {str(e).splitlines()[0][:200] if str(e) else type(e).__name__}"


def compile_estimate_s(folder: Path, n_variables: int | None) -> float:
    """Expected seconds of a compile of an NLP of `n_variables`: the recorded compiles' seconds per
    variable (their median) times it, else `COMPILE_ESTIMATE_S_PER_VARIABLE`'s."""
    rates = []
    for path in folder.glob("*.json"):
        if not _LIB_RECORD_RE.match(path.name):
            continue
        with contextlib.suppress(OSError, ValueError):
            rec = _read_record(path, LIBRARY_RECORD)
            nv = (rec.get("structure") or {}).get("n_variables")
            if isinstance(nv, int) and nv > 0 and isinstance(rec.get("compile_s"), (int, float)):
                rates.append(rec["compile_s"] / nv)
    rate = sorted(rates)[len(rates) // 2] if rates else COMPILE_ESTIMATE_S_PER_VARIABLE
    return rate * (n_variables or 0)


def _compile_into(folder: Path, key: str, nlp_key: str, fns: dict, cc: str, describe: dict | None,
                  say: Callable[[str], None] = lambda _m: None, estimate_s: float = 0.0) -> None:
    """Generate C for `fns`, compile it in a build folder of this process and put the library and its
    record into the cache: the record first, then the library by one rename, so a reader finds no library
    or a complete, recorded one. Progress (`say`) every PROGRESS_EVERY_S while the compiler runs."""
    import secrets  # only a compile needs these (a cache hit stays light)
    import subprocess
    import tempfile

    lib = folder / f"{key}{_SUFFIX}"
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=folder, prefix=_build_prefix()) as tmp:
        cg = ca.CodeGenerator(f"k{key}.c")
        for name in FUNCTIONS:
            cg.add(fns[name])
        cg.generate(tmp + os.sep)
        src = Path(tmp) / f"k{key}.c"
        out = Path(tmp) / f"k{key}{_SUFFIX}"
        with subprocess.Popen([cc, *CFLAGS, "-o", str(out), str(src), "-lm"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) as proc:
            while True:
                try:
                    _, err = proc.communicate(timeout=PROGRESS_EVERY_S)
                    break
                except subprocess.TimeoutExpired:
                    done = time.perf_counter() - t0
                    if done > COMPILE_TIMEOUT_S:
                        proc.kill()
                        raise RuntimeError(f"{Path(cc).name} took more than {COMPILE_TIMEOUT_S} s") from None
                    say(f"  compiling: {done:.0f} s of about {estimate_s:.0f} s")
        if proc.returncode != 0:
            raise RuntimeError(f"{Path(cc).name} exited {proc.returncode}: {(err or '').strip()[-300:]}")
        data = out.read_bytes()
        os.chmod(out, 0o700)
        compile_s = time.perf_counter() - t0
        record = {"format": LIBRARY_RECORD, "key": key, "nlp_key": nlp_key, "code_version": CODE_VERSION,
                  "casadi": ca.__version__, "compiler": Path(cc).name, "cflags": list(CFLAGS),
                  "compile_s": round(compile_s, 3), "created_unix_s": int(time.time()), "bytes": len(data),
                  "sha256": _sha256(data), "structure": describe or {}}
        atomic_write_text(folder / f"{key}.json", _record_text(record))
        # a unique name beside the target, then one rename: readers see no half-written library
        final_tmp = folder / f".{key}.{secrets.token_hex(6)}{_SUFFIX}"
        shutil.move(str(out), final_tmp)
        os.replace(final_tmp, lib)


# --- the detached compile ----------------------------------------------------------------------------------
def _lock_owner(path: Path) -> tuple[str, int] | None:
    """(host hash, pid) a compile lock names, or None (unreadable, not ours, not a lock)."""
    try:
        doc = json.loads(_read_entry(path, 4096).decode("utf-8"))
        return str(doc["host"]), int(doc["pid"])
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError):
        return None


def _lock_dead(path: Path, host: str) -> bool:
    """Whether the compile a lock names is gone: a process of this host that no longer runs."""
    owner = _lock_owner(path)
    return owner is None or (owner[0] == host and not _alive(owner[1]))


def _lock_live(path: Path) -> bool:
    """Whether a compile of this lock's key is under way (the lock exists, is recent and its process runs)."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    host = _build_prefix().split("-")[1]
    return time.time() - st.st_mtime <= STALE_AFTER_S and not _lock_dead(path, host)


def _lock_text() -> str:
    return json.dumps({"host": _build_prefix().split("-")[1], "pid": os.getpid(), "created_unix_s": int(time.time())})


def _take_lock(path: Path) -> bool:
    """Create the compile lock exclusively, naming this process; a stale one is replaced (once)."""
    doc = _lock_text()
    for _ in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            if _lock_live(path):
                return False
            with contextlib.suppress(OSError):
                os.unlink(path)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(doc)
        return True
    return False


def background_compiles(folder: Path | None = None) -> list[str]:
    """Keys of the compiles under way in the cache folder (their locks are live)."""
    folder = folder or trusted_dir(create=False)
    if folder is None:
        return []
    with contextlib.suppress(OSError):
        return sorted(m.group("key") for name in os.listdir(folder) if (m := _LOCK_RE.match(name))
                      and _lock_live(folder / name))
    return []


def _compile_detached(folder: Path, key: str, nlp_key: str, fns: dict, cc: str, describe: dict | None) -> None:
    """Fork a detached compiler of `fns` (double fork: it belongs to no one's session and is reaped by
    init) and return at once; the caller solves meanwhile."""
    pid = os.fork()
    if pid:  # this process: the first child exits as soon as it forked the compiler
        os.waitpid(pid, 0)
        return
    try:
        os.setsid()  # no controlling terminal: a Ctrl-C or hang-up of the caller's terminal is not its
        if os.fork() == 0:
            _detached_compile(folder, key, nlp_key, fns, cc, describe)
    finally:
        os._exit(0)  # never the caller's atexit handlers, buffers or teardown


def _detached_compile(folder: Path, key: str, nlp_key: str, fns: dict, cc: str, describe: dict | None) -> None:
    """The detached compiler's work: claim the key's lock (the caller took it), compile into the cache
    unless the library appeared meanwhile, drop the lock. Silent: stdio is /dev/null."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)  # the caller's handlers (graceful exits) are not this process's
    null = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(null, fd)
    os.closerange(3, 65536)  # nothing of the caller's stays open here (pipes its reader waits on, files)
    logging.disable(logging.CRITICAL)
    with contextlib.suppress(OSError):
        os.nice(19)  # the caller's solve comes first
    lock = folder / f".compiling-{key}"
    try:
        atomic_write_text(lock, _lock_text())  # the lock now names this process (a kill leaves it stale)
        if _verified_library(key, folder) is None:
            _compile_into(folder, key, nlp_key, fns, cc, describe)
    except Exception:  # the next plan compiles it (or runs uncompiled): nothing to tell anyone here
        pass
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)


# --- what it holds, and emptying it ------------------------------------------------------------------------
def _classify(folder: Path) -> tuple[list[Path], list[str]]:
    """(paths the cache made, names of everything else) in the folder."""
    ours, foreign = [], []
    for name in sorted(os.listdir(folder)):
        path = folder / name
        try:
            st = os.lstat(path)
        except OSError:
            continue
        regular, directory = stat.S_ISREG(st.st_mode), stat.S_ISDIR(st.st_mode)
        temp = _TEMP_RE.match(name)
        if regular and (any(r.match(name) for r in _ENTRY_RES) or _LIB_TEMP_RE.match(name)
                        or (temp and any(r.match(temp.group("name")) for r in _ENTRY_RES))):
            ours.append(path)
        elif directory and _BUILD_RE.match(name):
            ours.append(path)
        else:
            foreign.append(name + ("/" if directory else ""))
    return ours, foreign


def info() -> dict:
    """What the cache holds: its folder, whether it is used (and why not), per library its key, size, age
    and structure, the snapshots, and how many entries are not the cache's."""
    folder = cache_dir()
    entries, snaps, foreign, problem = [], [], [], None
    if os.path.lexists(folder):
        problem = folder_problem(folder)
        if problem is None:
            ours, foreign = _classify(folder)
            for lib in (p for p in ours if _LIB_RE.match(p.name)):
                record = {}
                with contextlib.suppress(OSError, ValueError):
                    record = _read_record(folder / f"{lib.name[:-len(_SUFFIX)]}.json", LIBRARY_RECORD)
                entries.append({"key": lib.name[:-len(_SUFFIX)], "bytes": lib.stat().st_size,
                                "structure": record.get("structure", {}), "compile_s": record.get("compile_s"),
                                "created_unix_s": record.get("created_unix_s"), "casadi": record.get("casadi"),
                                "current": record.get("code_version") == CODE_VERSION})
            snaps = [p.stat().st_size for p in ours if _SNAP_RE.match(p.name) or _LEGACY_SNAP_RE.match(p.name)]
    return {"folder": str(folder), "used": problem is None, "problem": problem, "compiler": compiler(),
            "compile_enabled": compile_enabled(), "libraries": entries, "transcriptions": len(snaps),
            "foreign": foreign, "bytes": sum(e["bytes"] for e in entries) + sum(snaps)}


def clear() -> tuple[int, int]:
    """Remove every entry the cache made (libraries and their records, snapshots, leftovers of
    interrupted writes and compiles); returns (libraries, snapshots) removed.

    Raises:
        CacheError: the folder holds anything whose name the cache does not make (nothing is removed then),
            or it cannot be trusted (not this user's, or writable by others).
    """
    folder = cache_dir()
    if not os.path.lexists(folder):
        return 0, 0
    problem = folder_problem(folder)
    if problem:
        raise CacheError(f"cache clear: {str(folder)!r} is not this user's cache ({problem}); nothing removed")
    ours, foreign = _classify(folder)
    if foreign:
        shown = ", ".join(repr(n) for n in foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise CacheError(f"cache clear: {str(folder)!r} holds {shown}, which the cache did not write; nothing "
                         f"removed (is GRASPGAIT_CACHE the folder you meant?)")
    libs = snaps = 0
    for path in ours:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        libs += bool(_LIB_RE.match(path.name))
        snaps += bool(_SNAP_RE.match(path.name) or _LEGACY_SNAP_RE.match(path.name))
    return libs, snaps
