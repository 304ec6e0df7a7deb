"""The executor layer: ordered results, errors recorded, a dead worker's task retried once, timeouts."""

from __future__ import annotations

import os

import pytest

from batch_fns import always_die, pid_of_worker, square_or_fail
from graspgait.validate.executor import WORKER_THREAD_CAPS, ExecutorError, LocalExecutor, make_executor

TIMEOUT_S = 3.0  # the hanging input sleeps 60 s; everything else returns in milliseconds


def _check_contract(results, n):
    assert [r.index for r in results] == list(range(n))
    by = {r.index: r for r in results}
    for x in range(n):
        r = by[x]
        if x == 3:
            assert r.value is None and "three is refused" in r.error and not r.retried
        elif x == 5:
            assert r.ok and r.value == 25 and r.retried, r
        elif x == 7:
            assert r.value is None and "timed out" in r.error
        else:
            assert r.ok and r.value == x * x and not r.retried


@pytest.mark.parametrize("workers", [1, 2])
def test_local_contract(tmp_path, workers):
    seen = []
    results = LocalExecutor(workers).map(square_or_fail, [(x, str(tmp_path)) for x in range(10)],
                                         on_result=seen.append, progress=None, task_timeout_s=TIMEOUT_S)
    _check_contract(results, 10)
    assert sorted(r.index for r in seen) == list(range(10))  # every result was handed over as it came


def test_local_worker_dying_twice_is_an_error():
    (r,) = LocalExecutor(1).map(always_die, [0])
    assert not r.ok and "died twice" in r.error and r.retried


def test_local_workers_serve_many_inputs():
    pids = [r.value for r in LocalExecutor(2).map(pid_of_worker, list(range(12)))]
    assert len(set(pids)) == 2  # two processes, each reused for several inputs (solver caches persist)


def test_local_workers_start_with_single_threaded_math(monkeypatch):
    for name in WORKER_THREAD_CAPS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # a value the caller sets is kept
    names = list(WORKER_THREAD_CAPS)
    seen = dict(zip(names, (r.value for r in LocalExecutor(2).map(os.getenv, names))))
    assert seen == {**WORKER_THREAD_CAPS, "MKL_NUM_THREADS": "3"}
    assert all(os.environ.get(n) is None for n in names if n != "MKL_NUM_THREADS")  # ours is left as it was


def test_bad_executor_arguments():
    with pytest.raises(ExecutorError):
        make_executor("dask")
    with pytest.raises(ExecutorError):
        make_executor("local", address="auto")
    with pytest.raises(ExecutorError):
        LocalExecutor(0)


@pytest.mark.slow
def test_ray_contract(tmp_path, monkeypatch):
    # Ray is installed by .ci/run: without it this test fails (ExecutorError), it is never skipped
    from pathlib import Path

    from graspgait.validate.executor import RayExecutor

    for name in WORKER_THREAD_CAPS:
        monkeypatch.delenv(name, raising=False)
    ex = RayExecutor(workers=2, runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    try:
        results = ex.map(square_or_fail, [(x, str(tmp_path)) for x in range(10)], task_timeout_s=TIMEOUT_S)
        caps = [r.value for r in ex.map(os.getenv, list(WORKER_THREAD_CAPS))]
    finally:
        ex.close()
    _check_contract(results, 10)
    assert caps == list(WORKER_THREAD_CAPS.values())  # the caps reach Ray's workers beside the caller's env_vars


_THREADS_AFTER_NUMPY = """
import os, sys
import graspgait.pipeline.cli as cli
from graspgait.pipeline import console
def run(argv):
    import numpy
    numpy.ones((64, 64)) @ numpy.ones((64, 64))  # OpenBLAS has started its pool by now
    status = open("/proc/self/status").read()
    print(os.environ.get("OPENBLAS_NUM_THREADS"), [l.split()[1] for l in status.splitlines() if l.startswith("Threads:")][0])
    return 0
cli.run = run
sys.exit(console.console())
"""


def test_the_console_process_runs_its_math_single_threaded_unless_told_otherwise():
    """The command's own process caps numpy's OpenBLAS pool as the workers do (console.THREAD_CAPS): one
    thread in all, where an uncapped OpenBLAS starts one per core (a cap the caller sets is kept). Linux:
    the process's threads are counted in /proc."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in WORKER_THREAD_CAPS}
    out = subprocess.run([sys.executable, "-c", _THREADS_AFTER_NUMPY], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["1", "1"], out
    cores = os.cpu_count() or 1
    out = subprocess.run([sys.executable, "-c", _THREADS_AFTER_NUMPY], env={**env, "OPENBLAS_NUM_THREADS": "2"},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "2" and int(out[1]) == (2 if cores >= 2 else 1), out
