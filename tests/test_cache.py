"""The planner's caches: one transcribed NLP per problem structure and process, reused for every task
of that structure; compiled kernels (a C compiler, the fall-back without one, two processes filling one
cache); transcription snapshots (restored, damaged, refused by another structure); `graspgait cache`.

The test session runs the planner uncompiled (conftest.py); the tests here that compile switch it on
explicitly, each in its own cache folder.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from graspgait.models.task import Task
from graspgait.planner import cache
from graspgait.planner.grasp import clear_solver_cache, plan_grasp_gait, transcribed
from graspgait.planner.ocp import Status
from graspgait.planner.planfile import to_json_dict

from conftest import SMALL

# Plans from different evaluation paths of the same NLP agree to round-off.
PATH_TOL = 1e-12


def _timeless(plan) -> dict:
    d = to_json_dict(plan)
    d["solver"] = {k: v for k, v in d["solver"].items() if not k.endswith("_time_s") and not k.startswith("t_proc")}
    return d


def _assert_same_plan(a, b, tol=PATH_TOL):
    for name in ("x", "u", "contact_force", "t", "switch_times"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=tol, err_msg=name)
    assert abs(a.cost - b.cost) <= tol
    assert a.solver["iterations"] == b.solver["iterations"]


def test_one_solver_serves_every_task_of_a_structure():
    """A reused solver gives the same plan as a freshly built one, and the switch rows are exact. (The
    tasks share the duration: the guarded landings' windows are resolved on a grid sized from it.)"""
    rng = np.random.default_rng(11)
    tasks = [Task(workspace_half_angle_rad=math.radians(rng.uniform(14, 20)),
                  rotation_rad=math.radians(rng.uniform(45, 65)),
                  disk_inertia_kgm2=rng.uniform(0.7, 1.5), friction_coefficient=rng.uniform(0.8, 1.2),
                  min_normal_force_N=rng.uniform(0.3, 0.7)) for _ in range(4)]
    plan_grasp_gait(Task(), SMALL)
    nlp, _ = transcribed(Task(), SMALL)
    reused = [plan_grasp_gait(t, SMALL) for t in tasks]
    assert transcribed(Task(), SMALL)[0] is nlp, "no new transcription for the same structure"
    assert all(p.solver["build_time_s"] == 0.0 for p in reused)
    for task, p in zip(tasks, reused):
        assert p.ok, p.message
        for j, ts in enumerate(p.switch_times):  # the two rows of a switch carry exactly its time
            k = np.flatnonzero(p.t == ts)
            assert len(k) == 2 and p.phase[k[0]] == j and p.phase[k[1]] == j + 1
        assert np.all(np.diff(p.t) >= 0)
    clear_solver_cache()
    _assert_same_plan(plan_grasp_gait(tasks[-1], SMALL), reused[-1])


@pytest.mark.slow
def test_compiled_uncompiled_and_cache_loaded_plans_are_identical(tmp_path, monkeypatch):
    """The three evaluation paths of the same NLP give the same plan (and the same plan.json)."""
    if cache.compiler() is None:
        pytest.skip("no C compiler here: the uncompiled path is tested by the fall-back test")
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")
    said = []
    clear_solver_cache()
    compiled = plan_grasp_gait(Task(), SMALL, progress=said.append)
    assert transcribed(Task(), SMALL)[0].cache_event == "compiled"
    assert any("compiling" in m for m in said), "the first compile says what it does"
    clear_solver_cache()
    loaded = plan_grasp_gait(Task(), SMALL, progress=said.append)
    nlp = transcribed(Task(), SMALL)[0]
    assert nlp.cache_event == "hit" and nlp.restored
    # restored from the snapshot with compiled functions: planning never needed a per-point kernel
    assert all(g.fn is None for g in nlp._groups), "kernels built though never used"
    clear_solver_cache()
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    plain = plan_grasp_gait(Task(), SMALL)
    assert not transcribed(Task(), SMALL)[0].compiled
    clear_solver_cache()
    for other in (loaded, plain):
        _assert_same_plan(compiled, other)
        assert json.dumps(_timeless(compiled)) == json.dumps(_timeless(other))


def test_a_transcription_snapshot_plans_the_same_and_a_damaged_one_is_rebuilt(tmp_path, monkeypatch):
    """A fresh process restores its NLP from the cache's snapshot instead of transcribing: the restored
    NLP gives the same plan.json (timings aside) as the built one; a damaged snapshot is built again and
    replaced. (Uncompiled kernels: the compiled path has its own test above.)"""
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    try:
        clear_solver_cache()
        built = plan_grasp_gait(Task(), SMALL)
        assert not transcribed(Task(), SMALL)[0].restored
        snaps = list(tmp_path.glob(f"*{cache.SNAPSHOT_SUFFIX}"))
        assert len(snaps) == 1
        clear_solver_cache()
        restored = plan_grasp_gait(Task(), SMALL)
        assert transcribed(Task(), SMALL)[0].restored
        snaps[0].write_bytes(b"not a snapshot")
        clear_solver_cache()
        rebuilt = plan_grasp_gait(Task(), SMALL)
        assert not transcribed(Task(), SMALL)[0].restored
    finally:
        clear_solver_cache()
    assert snaps[0].read_bytes() != b"not a snapshot", "the damaged snapshot is replaced"
    for other in (restored, rebuilt):
        assert json.dumps(_timeless(built)) == json.dumps(_timeless(other))


def test_a_snapshot_is_refused_by_a_problem_of_another_structure():
    """NLP.restore checks that the snapshot fits the problem (parameters, state size, elements)."""
    import casadi as ca

    from graspgait.planner import snapshot
    from graspgait.planner.ocp import Problem, transcribe

    def problem(elements):
        ocp = Problem(["p", "v"], ["u"], [], 0.0, 1.0)
        ocp.add_phase("A", lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2,
                      elements=elements)
        ocp.subject_to_initial(lambda pt: pt.x)
        ocp.subject_to_final(lambda pt: pt.x - ca.DM([1.0, 0.0]))
        return ocp

    blob = snapshot.snapshot(transcribe(problem(8), compile=False))
    again = snapshot.restore(problem(8), blob, compile=False)
    assert again.restored and again.solve().status is Status.SOLVED
    with pytest.raises(ValueError, match="does not fit"):
        snapshot.restore(problem(9), blob)
    with pytest.raises(ValueError, match="not an NLP snapshot"):
        snapshot.restore(problem(8), b"\x80junk")


@pytest.mark.parametrize("compiler", ["missing", "broken"])
def test_without_a_working_compiler_the_uncompiled_kernels_plan(tmp_path, monkeypatch, small_plan, compiler):
    """No compiler (or one that fails): the planner silently uses its uncompiled kernels."""
    if compiler == "missing":
        monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    else:
        cc = tmp_path / "cc"
        cc.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 1\n")
        cc.chmod(0o755)
        monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "1")
    clear_solver_cache()
    try:
        p = plan_grasp_gait(Task(), SMALL)
        nlp = transcribed(Task(), SMALL)[0]
    finally:
        clear_solver_cache()
    assert not nlp.compiled
    if compiler == "missing":
        assert nlp.cache_event == "no-compiler"
    else:
        assert nlp.cache_event.startswith("failed") and "exited 1" in nlp.cache_event
    assert p.ok
    _assert_same_plan(p, small_plan)
    assert not list((tmp_path / "cache").glob("*.so")), "nothing half-made is left in the cache"


_SMALL_PROBLEM = textwrap.dedent("""
    import sys
    import casadi as ca
    from graspgait.planner.ocp import Problem, Status, transcribe
    ocp = Problem(["p", "v"], ["u"], [], 0.0, 1.0)
    ocp.add_phase("A", lambda x, u, z: ca.vertcat(x[1], u[0]), lambda x, u, z: 0.5 * u[0] ** 2, elements=8)
    ocp.add_phase("B", lambda x, u, z: ca.vertcat(x[1], 2 * u[0]), lambda x, u, z: 0.5 * u[0] ** 2, elements=8)
    ocp.link_phases()
    ocp.subject_to_initial(lambda pt: pt.x)
    ocp.subject_to_final(lambda pt: pt.x - ca.DM([1.0, 0.0]))
    nlp = transcribe(ocp, compile=True)
    r = nlp.solve()
    print(nlp.cache_event, r.status.value, repr(r.cost))
    sys.exit(0 if r.status is Status.SOLVED and nlp.compiled else 1)
""")


@pytest.mark.slow
def test_two_processes_fill_the_cache_at_once(tmp_path):
    """Two planners compiling the same structure into one empty cache both succeed and leave one
    complete library (atomic renames), which a third process loads."""
    if cache.compiler() is None:
        pytest.skip("no C compiler here")
    env = {**os.environ, "GRASPGAIT_CACHE": str(tmp_path)}
    procs = [subprocess.Popen([sys.executable, "-c", _SMALL_PROBLEM], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    libs = [f for f in tmp_path.iterdir() if not f.name.startswith(".")]
    assert sorted(f.suffix for f in libs) == [".json", ".so"], libs
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")], "no temporary file is left"
    third = subprocess.run([sys.executable, "-c", _SMALL_PROBLEM], env=env, capture_output=True, text=True)
    assert third.returncode == 0 and third.stdout.split()[0] == "hit"
    assert len({o.split()[2] for o, _ in outs} | {third.stdout.split()[2]}) == 1, "the same cost every time"


@pytest.mark.slow
def test_cache_info_and_clear_from_the_command_line(tmp_path):
    if cache.compiler() is None:
        pytest.skip("no C compiler here")
    env = {**os.environ, "GRASPGAIT_CACHE": str(tmp_path)}
    subprocess.run([sys.executable, "-c", _SMALL_PROBLEM], env=env, check=True, capture_output=True)
    cli = [sys.executable, "-m", "graspgait.pipeline.cli", "cache"]
    info = subprocess.run(cli + ["info"], env=env, capture_output=True, text=True)
    assert info.returncode == 0 and str(tmp_path) in info.stdout and "1 library" in info.stdout
    assert "A-B hermite-simpson" in info.stdout
    clear = subprocess.run(cli + ["clear"], env=env, capture_output=True, text=True)
    assert clear.returncode == 0 and "removed 1 compiled kernel library" in clear.stdout
    assert not list(tmp_path.iterdir())


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path / "here"))
    assert cache.cache_dir() == tmp_path / "here"
    monkeypatch.delenv("GRASPGAIT_CACHE")
    if sys.platform.startswith("linux"):
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert cache.cache_dir() == tmp_path / "xdg" / "graspgait"
        monkeypatch.delenv("XDG_CACHE_HOME")
        assert cache.cache_dir() == Path.home() / ".cache" / "graspgait"
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    assert not cache.compile_enabled()
    assert cache.compile_enabled(True)


# --- the detached compile (the first plan of a structure does not wait for it) --------------------------------
def _settled(folder: Path) -> list[str]:
    """The folder's names once no compile is under way in it (polled up to the compile timeout)."""
    import time

    deadline = time.monotonic() + cache.COMPILE_TIMEOUT_S
    while cache.background_compiles(folder) and time.monotonic() < deadline:
        time.sleep(0.2)
    return sorted(os.listdir(folder))


@pytest.mark.slow
def test_first_plan_solves_uncompiled_while_a_detached_compile_fills_the_cache(tmp_path, monkeypatch):
    if cache.compiler() is None:
        pytest.skip("no C compiler here: nothing to compile in the background")
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path))
    monkeypatch.delenv("GRASPGAIT_COMPILE")  # the default: compile in the background
    said: list[str] = []
    clear_solver_cache()
    first = plan_grasp_gait(Task(), SMALL, progress=said.append)
    nlp = transcribed(Task(), SMALL)[0]
    assert nlp.cache_event == "background" and not nlp.compiled
    assert any("background" in m and "about" in m for m in said), said  # says what happens, with an estimate
    key = cache.library_key(nlp.key)
    names = _settled(tmp_path)
    # nothing partial is left: the library, its record and the snapshot's two files
    assert names == sorted([f"{key}.json", f"{key}.so"] + [p.name for p in tmp_path.glob("t*")]), names
    assert cache._verified_library(key, tmp_path) is not None  # its bytes match the recorded SHA-256
    clear_solver_cache()
    second = plan_grasp_gait(Task(), SMALL)
    assert transcribed(Task(), SMALL)[0].cache_event == "hit"
    assert json.dumps(_timeless(first)) == json.dumps(_timeless(second))  # the same plan, compiled or not
    clear_solver_cache()


@pytest.mark.slow
def test_a_structure_compiles_once_while_its_compile_is_under_way(tmp_path, monkeypatch):
    if cache.compiler() is None:
        pytest.skip("no C compiler here: nothing to compile in the background")
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    clear_solver_cache()
    nlp = transcribed(Task(), SMALL)[0]  # the NLP only (uncompiled)
    events = [cache.load_or_compile(nlp.key, nlp._assemble, describe=nlp.describe(), wait=False)[1]
              for _ in range(3)]
    assert events == ["background", "compiling", "compiling"]
    _settled(tmp_path)
    assert cache.load_or_compile(nlp.key, nlp._assemble, wait=False)[1] == "hit"
    records = [p for p in tmp_path.glob("*.json") if not p.name.startswith("t")]
    assert len(records) == 1  # one library of the key, compiled once
    clear_solver_cache()


@pytest.mark.slow
def test_a_killed_detached_compile_leaves_nothing_that_is_used(tmp_path, monkeypatch):
    import signal
    import time

    if cache.compiler() is None:
        pytest.skip("no C compiler here: nothing to compile in the background")
    monkeypatch.setenv("GRASPGAIT_CACHE", str(tmp_path))
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")
    clear_solver_cache()
    nlp = transcribed(Task(), SMALL)[0]
    key = cache.library_key(nlp.key)
    assert cache.load_or_compile(nlp.key, nlp._assemble, wait=False)[1] == "background"
    lock = tmp_path / f".compiling-{key}"
    deadline = time.monotonic() + 60
    while cache._lock_owner(lock) in (None, (cache._build_prefix().split("-")[1], os.getpid())):
        assert time.monotonic() < deadline, "the detached compiler never claimed its lock"
        time.sleep(0.01)
    os.kill(cache._lock_owner(lock)[1], signal.SIGKILL)  # mid-compile (its code generation or gcc)
    time.sleep(0.5)
    lib = tmp_path / f"{key}.so"
    assert not lib.exists() or cache._verified_library(key, tmp_path) is not None  # none, or a recorded one
    assert cache.background_compiles(tmp_path) == []  # its lock names a process that is gone
    assert cache.clean_stale(tmp_path) >= 1  # the lock (and its build folder) go
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]
    # and the next compile of the key starts afresh
    assert cache.load_or_compile(nlp.key, nlp._assemble, wait=False)[1] in ("background", "hit")
    _settled(tmp_path)
    assert cache._verified_library(key, tmp_path) is not None
    clear_solver_cache()
