"""The executor layer: ordered results, errors recorded, a dead worker's task retried once, timeouts."""

from __future__ import annotations

import pytest

from batch_fns import always_die, pid_of_worker, square_or_fail
from graspgait.pipeline.executor import ExecutorError, LocalExecutor, make_executor

TIMEOUT_S = 3.0  # the hanging input sleeps 60 s; everything else returns in milliseconds
RAY_TIMEOUT_S = 20.0
"""On Ray a task's time runs from its submission, so it includes starting a worker process (importing
numpy and graspgait: seconds on a loaded 2-core machine); still far below the hanging input's 60 s."""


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


def test_bad_executor_arguments():
    with pytest.raises(ExecutorError):
        make_executor("dask")
    with pytest.raises(ExecutorError):
        make_executor("local", address="auto")
    with pytest.raises(ExecutorError):
        LocalExecutor(0)


@pytest.mark.slow
def test_ray_contract(tmp_path):
    # Ray is installed by .ci/run: without it this test fails (ExecutorError), it is never skipped
    from pathlib import Path

    from graspgait.pipeline.executor import RayExecutor

    ex = RayExecutor(workers=2, runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    try:
        results = ex.map(square_or_fail, [(x, str(tmp_path)) for x in range(10)], task_timeout_s=RAY_TIMEOUT_S)
    finally:
        ex.close()
    _check_contract(results, 10)
