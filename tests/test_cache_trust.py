"""The planner's disk cache uses only what this user wrote: data-only snapshots, every entry hashed before
use (a library before it is loaded), untrusted folders not used at all, `cache clear` removing only the
cache's own names, and interrupted compiles cleaned up."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from graspgait.models.files import npz_bytes
from graspgait.models.task import Task
from graspgait.planner import cache, reuse, snapshot
from graspgait.planner.grasp import PlannerOptions, plan_grasp_gait, structure_key, transcribed

GRASPGAIT = Path(sys.executable).with_name("graspgait")


@pytest.fixture(scope="module")
def compiled_cache(tmp_path_factory) -> Path:
    """A cache folder holding the default structure's snapshot and compiled library: these tests are
    about the cache's entries, so they compile (once; the rest of the suite plans uncompiled)."""
    folder = tmp_path_factory.mktemp("compiled") / "cache"
    saved = {k: os.environ.get(k) for k in ("GRASPGAIT_CACHE", "GRASPGAIT_COMPILE")}
    os.environ.update(GRASPGAIT_CACHE=str(folder), GRASPGAIT_COMPILE="1")
    try:
        reuse.clear()
        assert plan_grasp_gait(Task()).ok
    finally:
        reuse.clear()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return folder


@pytest.fixture(autouse=True)
def _fresh_process_state(default_plan):
    """Each test starts as a fresh process would: no NLP in memory, no warning said yet (after the session's
    default plan, which fills the session cache these tests copy from)."""
    reuse.clear()
    cache._SAID.clear()
    cache._CLEANED.clear()
    yield
    reuse.clear()
    cache._SAID.clear()
    cache._CLEANED.clear()


def _keys(task=Task(), options=PlannerOptions()) -> tuple[str, str]:
    """(snapshot key, library key) of a task's structure (in the session cache, transcribed once)."""
    nlp, _ = transcribed(task, options)
    reuse.clear()  # as a fresh process: the NLP is not in memory
    return cache.snapshot_key(repr(structure_key(task, options) + ("kernels",))), cache.library_key(nlp.key)


def _filled(tmp_path: Path, compiled: Path) -> tuple[Path, str, str]:
    """A cache folder of this user holding the default structure's snapshot and library (copied from the
    `compiled_cache` folder)."""
    folder = tmp_path / "cache"
    os.mkdir(folder, 0o700)
    snap, lib = _keys()
    for name in (f"{snap}.npz", f"{snap}.json", f"{lib}.so", f"{lib}.json"):
        if (compiled / name).exists():
            shutil.copy(compiled / name, folder / name)
    return folder, snap, lib


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def _same_plan(a, b) -> None:
    assert a.ok and b.ok
    assert np.array_equal(a.switch_times, b.switch_times), (a.switch_times, b.switch_times)
    assert a.cost == b.cost


# --- snapshots are data --------------------------------------------------------------------------------------
def test_a_snapshot_is_arrays_and_json_with_no_pickle_or_code(default_plan):
    nlp, _ = transcribed(Task(), PlannerOptions())
    blob = snapshot.snapshot(nlp)
    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        names = z.namelist()
    assert all(n.endswith(".npy") for n in names)
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:  # refuses any object array
        kinds = {z[n].dtype.kind for n in z.files}
    assert kinds <= {"i", "f", "b", "u"}, kinds
    assert snapshot.snapshot(nlp) == blob, "the same NLP gives the same bytes (processes store it at once)"
    assert b"casadi" not in blob.lower() and b"external" not in blob.lower()


def test_a_pickle_is_not_a_snapshot(tmp_path):
    marker = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    from graspgait.planner.grasp import build_problem

    with pytest.raises(ValueError, match="not an NLP snapshot"):
        snapshot.restore(build_problem(Task(), PlannerOptions()), pickle.dumps(Evil()))
    assert not marker.exists()


# --- damaged or foreign entries: rebuilt, one warning, the right plan ---------------------------------------------
def _flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= 0x01
    path.write_bytes(bytes(data))


def _rewrite_npz(path: Path, change) -> None:
    """Change a snapshot's arrays (its record keeps the old hash)."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {n: z[n].copy() for n in z.files}
    change(arrays)
    path.write_bytes(npz_bytes(arrays))


def _widen_bounds(folder, snap, lib):
    # every equality row of the snapshot an inequality: its bounds go from [0, 0] to (-inf, 0]
    _rewrite_npz(folder / f"{snap}.npz", lambda a: a.__setitem__("eq", np.zeros_like(a["eq"])))


def _drop_rows(folder, snap, lib):
    _rewrite_npz(folder / f"{snap}.npz", lambda a: a.__setitem__("keep", np.zeros_like(a["keep"])))


def _flip_snapshot(folder, snap, lib):
    _flip(folder / f"{snap}.npz", (folder / f"{snap}.npz").stat().st_size // 2)


def _truncate_snapshot(folder, snap, lib):
    p = folder / f"{snap}.npz"
    p.write_bytes(p.read_bytes()[:1000])


def _flip_library(folder, snap, lib):
    _flip(folder / f"{lib}.so", (folder / f"{lib}.so").stat().st_size // 2)


def _truncate_library(folder, snap, lib):
    p = folder / f"{lib}.so"
    p.write_bytes(p.read_bytes()[:4096])


def _foreign_library(folder, snap, lib):
    # another library (with its own record) under this key: a small one compiled here is not needed, any
    # valid library and record of another key will do
    other = "0" * 32
    shutil.copy(folder / f"{lib}.so", folder / f"{other}.so")
    (folder / f"{lib}.so").write_bytes(b"\x7fELF" + os.urandom(5000))
    rec = json.loads((folder / f"{lib}.json").read_text())
    rec["key"] = other
    (folder / f"{lib}.json").write_text(cache._record_text(rec))


def _library_without_record(folder, snap, lib):
    (folder / f"{lib}.json").unlink()


def _foreign_snapshot(folder, snap, lib):
    # a snapshot of another structure (trapezoid) with its own record, under this structure's key
    nlp, _ = transcribed(Task(), PlannerOptions(transcription="trapezoid"))
    reuse.clear()
    data = snapshot.snapshot(nlp)
    (folder / f"{snap}.npz").write_bytes(data)
    other = cache.snapshot_key("another structure")
    (folder / f"{snap}.json").write_text(cache._record_text(
        {"format": cache.SNAPSHOT_RECORD, "key": other, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}))


def _record_damaged(folder, snap, lib):
    p = folder / f"{lib}.json"
    p.write_text(p.read_text().replace('"compile_s"', '"compile_S"'))


DAMAGE = {"snapshot bounds widened": _widen_bounds, "snapshot rows dropped": _drop_rows,
          "snapshot bit flipped": _flip_snapshot, "snapshot truncated": _truncate_snapshot,
          "foreign snapshot": _foreign_snapshot, "library bit flipped": _flip_library,
          "library truncated": _truncate_library, "foreign library": _foreign_library,
          "library without its record": _library_without_record, "library record damaged": _record_damaged}


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_or_foreign_entry_is_rebuilt_with_one_warning_and_the_plan_is_right(damage, tmp_path, monkeypatch,
                                                                                       caplog, default_plan, compiled_cache):
    if cache.compiler() is None:
        pytest.skip("no C compiler: no library in the session cache")
    folder, snap, lib = _filled(tmp_path, compiled_cache)
    DAMAGE[damage](folder, snap, lib)
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))  # no recompile here: uncompiled kernels
    loaded = []
    real_external = cache.ca.external
    monkeypatch.setattr(cache.ca, "external", lambda name, path: loaded.append(path) or real_external(name, path))
    with caplog.at_level(logging.WARNING):
        p = plan_grasp_gait(Task())
    said = _warnings(caplog)
    assert len(said) == 1, said
    assert "not used" in said[0] or "not loaded" in said[0] or "unusable" in said[0], said
    _same_plan(p, default_plan)
    if "library" in damage:
        assert loaded == [], "a library that does not match its record is never loaded"


@pytest.mark.slow
def test_an_intact_cache_is_used_silently(tmp_path, monkeypatch, caplog, default_plan, compiled_cache):
    if cache.compiler() is None:
        pytest.skip("no C compiler")
    folder, _, _ = _filled(tmp_path, compiled_cache)
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    with caplog.at_level(logging.WARNING):
        p = plan_grasp_gait(Task())
    nlp, _ = transcribed(Task(), PlannerOptions())
    assert not _warnings(caplog) and nlp.restored and nlp.cache_event == "hit"
    assert all(g.fn is None for g in nlp._groups), "no kernel built: the library does the work"
    _same_plan(p, default_plan)


def test_a_restored_nlp_builds_its_kernels_when_it_compiles_and_checks_them(tmp_path, monkeypatch, default_plan, compiled_cache):
    """Without a library the restored NLP builds its kernels from the problem; they must give the stored
    tables and key (here they do: the plan is the same)."""
    folder, snap, lib = _filled(tmp_path, compiled_cache)
    (folder / f"{lib}.so").unlink()
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    p = plan_grasp_gait(Task())
    nlp, _ = transcribed(Task(), PlannerOptions())
    assert nlp.restored and all(g.fn is not None for g in nlp._groups)
    _same_plan(p, default_plan)


def test_tables_the_problem_does_not_reproduce_are_transcribed_again(tmp_path, monkeypatch, caplog, default_plan, compiled_cache):
    """A snapshot whose hash holds but whose content is not the problem's (only a bug could write one)
    is caught when its kernels are built: the NLP is transcribed again, with one warning."""
    folder, snap, lib = _filled(tmp_path, compiled_cache)
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    path = folder / f"{snap}.npz"
    _rewrite_npz(path, lambda a: a.__setitem__("c", a["c"] * 1.5))
    data = path.read_bytes()
    rec = json.loads((folder / f"{snap}.json").read_text())
    rec.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (folder / f"{snap}.json").write_text(cache._record_text(rec))
    with caplog.at_level(logging.WARNING):
        p = plan_grasp_gait(Task())
    said = _warnings(caplog)
    assert len(said) == 1 and "does not match its problem" in said[0], said
    _same_plan(p, default_plan)


# --- folders that are not this user's ---------------------------------------------------------------------------
def _plant(folder: Path, snap: str, lib: str, marker: Path) -> None:
    """A pickle that would write the marker, as a snapshot (old and new names), and a library whose
    constructor writes it, each with a record whose hash matches."""
    folder.mkdir(parents=True, exist_ok=True)

    class Evil:
        def __reduce__(self):
            return (os.system, (f"echo pickle > {marker}",))

    blob = pickle.dumps(Evil())
    for name in (f"{snap}.nlp", f"{snap}.npz"):
        (folder / name).write_bytes(blob)
    (folder / f"{snap}.json").write_text(cache._record_text(
        {"format": cache.SNAPSHOT_RECORD, "key": snap, "bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}))
    src = folder.parent / "planted.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void planted(void) {\n'
                   f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("library", f); fclose(f); }}\n}}\n'
                   "int gg_nlp(void) { return 0; }\n")
    subprocess.run([cache.compiler(), "-shared", "-fPIC", "-o", str(folder / f"{lib}.so"), str(src)], check=True)
    so = (folder / f"{lib}.so").read_bytes()
    (folder / f"{lib}.json").write_text(cache._record_text(
        {"format": cache.LIBRARY_RECORD, "key": lib, "bytes": len(so), "sha256": hashlib.sha256(so).hexdigest()}))


def _plan_in(folder: Path, tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "GRASPGAIT_CACHE": str(folder), "GRASPGAIT_COMPILE": "1"}  # the suite's 0 would hide the library
    return subprocess.run([str(GRASPGAIT), "plan", "--out", str(tmp_path / "plan.json"), *args], env=env,
                          capture_output=True, text=True, timeout=600)


def _switch_times(stdout: str) -> str:
    return stdout.split("switch times ")[1].split(";")[0]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["mode 0777", "owned by another uid", "parent writable by others"])
def test_planted_code_in_a_folder_not_this_users_never_runs(how, tmp_path, default_plan):
    if cache.compiler() is None:
        pytest.skip("no C compiler to build the planted library")
    if how == "owned by another uid" and os.geteuid() != 0:
        pytest.skip("only root can give a folder to another uid")
    snap, lib = _keys()
    marker = tmp_path / "MARKER"
    folder = tmp_path / "shared" / "cache" if how == "parent writable by others" else tmp_path / "cache"
    _plant(folder, snap, lib, marker)
    if how == "mode 0777":
        os.chmod(folder, 0o777)
    elif how == "owned by another uid":
        os.chmod(folder, 0o700)
        for p in [folder, *folder.iterdir()]:
            os.chown(p, 12345, 12345)
    else:
        os.chmod(folder, 0o700)
        os.chmod(folder.parent, 0o777)
    r = _plan_in(folder, tmp_path)
    assert r.returncode == 0, r.stderr
    assert not marker.exists(), "code planted in the cache ran"
    said = [ln for ln in r.stderr.splitlines() if "cache" in ln]
    assert len(said) == 1 and "is not used" in said[0], r.stderr
    assert _switch_times(r.stdout) == ", ".join(f"{v:.3f} s" for v in default_plan.switch_times)


@pytest.mark.slow
def test_planted_entries_in_this_users_folder_are_refused_before_they_run(tmp_path, default_plan):
    """In a folder of this user: a pickle under the snapshot's name is not an .npz archive (never
    unpickled); a library without a record of ours is never loaded. (A library with a record that matches,
    written by this user, is this user's own: the folder's owner is the one trusted.)"""
    if cache.compiler() is None:
        pytest.skip("no C compiler")
    snap, lib = _keys()
    marker = tmp_path / "MARKER"
    folder = tmp_path / "cache"
    _plant(folder, snap, lib, marker)
    os.chmod(folder, 0o700)
    (folder / f"{lib}.json").unlink()
    r = _plan_in(folder, tmp_path)
    assert r.returncode == 0, r.stderr
    assert not marker.exists()
    said = [ln for ln in r.stderr.splitlines() if "snapshot" in ln or "library" in ln]
    assert len(said) == 2, r.stderr  # one line for each refused entry


def test_the_cache_folder_is_created_0700(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path / "a" / "cache"))
    folder = cache.trusted_dir()
    assert folder is not None and (os.stat(folder).st_mode & 0o777) == 0o700


def test_an_untrusted_folder_is_named_once_and_not_used(tmp_path, monkeypatch, caplog):
    folder = tmp_path / "open"
    folder.mkdir()
    os.chmod(folder, 0o777)
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    with caplog.at_level(logging.WARNING):
        assert cache.trusted_dir() is None and cache.trusted_dir() is None
        assert cache.load_snapshot("t" + "0" * 31) is None
        assert cache.load_or_compile("k", lambda: {})[1] == "no-cache"
    said = _warnings(caplog)
    assert len(said) == 1 and "writable by others (mode 0777)" in said[0], said
    assert list(folder.iterdir()) == []


def test_an_empty_cache_variable_is_an_error(tmp_path):
    env = {**os.environ, "GRASPGAIT_CACHE": ""}
    for args in (["plan", "--out", str(tmp_path / "p.json")], ["cache", "clear"], ["cache"]):
        r = subprocess.run([str(GRASPGAIT), *args], env=env, capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, (args, r.stderr)
        assert "GRASPGAIT_CACHE is set but empty" in r.stderr
    assert not (tmp_path / "p.json").exists()


# --- cache clear -------------------------------------------------------------------------------------------------
def _cache_cli(folder: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(GRASPGAIT), "cache", *args], env={**os.environ, "GRASPGAIT_CACHE": str(folder)},
                          capture_output=True, text=True, cwd=cwd, timeout=120)


def test_clear_refuses_a_folder_with_anything_else_and_removes_nothing(tmp_path, default_plan, compiled_cache):
    folder, snap, lib = _filled(tmp_path, compiled_cache)
    (folder / ".git").mkdir()
    (folder / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (folder / ".env").write_text("SECRET=1\n")
    (folder / "notes.json").write_text("{}\n")
    before = sorted(p.name for p in folder.iterdir())
    r = _cache_cli(folder, "clear")
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "did not write" in r.stderr and "nothing removed" in r.stderr
    assert sorted(p.name for p in folder.iterdir()) == before
    assert (folder / ".git" / "HEAD").read_text() == "ref: refs/heads/main\n"
    info = _cache_cli(folder)
    assert info.returncode == 0 and "3 other entries the cache did not write" in info.stdout


def test_clear_in_the_current_folder_keeps_the_users_plan(tmp_path):
    (tmp_path / "plan.json").write_text("{}")
    os.chmod(tmp_path, 0o700)
    r = _cache_cli(Path("."), "clear", cwd=tmp_path)
    assert r.returncode == 2 and (tmp_path / "plan.json").read_text() == "{}"


def test_clear_removes_every_name_the_cache_makes(tmp_path, default_plan, compiled_cache):
    folder, snap, lib = _filled(tmp_path, compiled_cache)
    (folder / f"{snap}.nlp").write_bytes(b"an old snapshot")
    (folder / f".{lib}.json.0123456789ab.tmp").write_text("")
    (folder / f".{lib}.0123456789ab.so").write_bytes(b"")
    (folder / ".build-deadbeef-12345-abcdefgh").mkdir()
    (folder / ".build-deadbeef-12345-abcdefgh" / "k.c").write_text("")
    r = _cache_cli(folder, "clear")
    assert r.returncode == 0, r.stderr
    assert list(folder.iterdir()) == []


def test_clear_refuses_a_folder_of_another_user(tmp_path):
    folder = tmp_path / "c"
    folder.mkdir()
    os.chmod(folder, 0o777)
    (folder / ("a" * 32 + ".so")).write_bytes(b"")
    r = _cache_cli(folder, "clear")
    assert r.returncode == 2 and "not this user's cache" in r.stderr and len(list(folder.iterdir())) == 1


# --- interrupted compiles ----------------------------------------------------------------------------------------
def test_build_folders_of_dead_processes_are_removed(tmp_path, monkeypatch):
    folder = tmp_path / "c"
    os.mkdir(folder, 0o700)
    host = cache._build_prefix().split("-")[1]
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    gone = folder / f".build-{host}-{dead.pid}-abcdefgh"
    live = folder / f".build-{host}-{os.getpid()}-abcdefgh"
    other_host = folder / ".build-00000000-1-abcdefgh"
    old_style = folder / ".build-abcdefgh"
    for d in (gone, live, other_host, old_style):
        d.mkdir()
        (d / "k.c").write_text("int x;\n")
    stale = time.time() - cache.STALE_AFTER_S - 10
    os.utime(old_style, (stale, stale))
    monkeypatch.setenv("GRASPGAIT_CACHE", str(folder))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")  # the library is what these tests are about
    assert cache.trusted_dir() == folder
    assert sorted(p.name for p in folder.iterdir()) == sorted([live.name, other_host.name])


@pytest.mark.slow
def test_a_compile_killed_with_sigkill_leaves_nothing_after_the_next_run(tmp_path):
    if cache.compiler() is None:
        pytest.skip("no C compiler")
    folder = tmp_path / "c"
    env = {**os.environ, "GRASPGAIT_CACHE": str(folder), "GRASPGAIT_COMPILE": "1"}  # a compile is what is killed
    args = [str(GRASPGAIT), "plan", "--elements", "12", "--landing-speed", "0"]  # 1050 variables: compiled
    p = subprocess.Popen([*args, "--out", str(tmp_path / "a.json")], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    while not any(d.name.startswith(".build-") and list(d.glob("*.c")) for d in folder.glob(".*")):
        assert p.poll() is None and time.monotonic() - t0 < 300, "no compile started"
        time.sleep(0.05)
    time.sleep(0.5)  # gcc is running
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert [d for d in folder.iterdir() if d.name.startswith(".build-")], "the kill left its build folder"
    r = subprocess.run([str(GRASPGAIT), "cache"], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0
    r = subprocess.run([*args, "--out", str(tmp_path / "b.json")], env={**env, "GRASPGAIT_COMPILE": "0"},
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not [d for d in folder.iterdir() if d.name.startswith(".")], list(folder.iterdir())
