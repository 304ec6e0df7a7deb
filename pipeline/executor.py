"""A small local executor: map a picklable function over items with K processes, results in order.

This is the one place graspgait runs work in parallel (the robustness study, the task sweeps). It is a
thin layer on `concurrent.futures.ProcessPoolExecutor` so that another backend (e.g. Ray) can replace it
behind the same call:

    outcomes = map_ordered(fn, items, workers=K, progress=callback)

- results come back in the order of `items`, whatever finished first;
- an item whose call raises is recorded as an `Outcome` with `error` set (its type and message), and the
  other items go on;
- `progress(done, total, elapsed_s)` is called in the parent after each item (library code never draws);
- workers are started with the "spawn" method: a worker holds no state from the parent, so any
  randomness must come from the item itself (the robustness study passes each trial its own seed).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing
import os
import time
import traceback
from typing import Any, Callable, Iterable, Sequence

Progress = Callable[[int, int, float], None] | None


@dataclasses.dataclass(frozen=True)
class Outcome:
    """One item's result: `value` when the call returned, else `error` ("TypeName: message")."""

    index: int
    value: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def default_workers() -> int:
    """The number of cores this process may use (at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _call(fn: Callable[[Any], Any], index: int, item: Any) -> Outcome:
    try:
        return Outcome(index, fn(item))
    except Exception as e:  # noqa: BLE001 - every failure of an item is recorded, not raised
        last = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ else None
        where = f" ({os.path.basename(last.filename)}:{last.lineno})" if last else ""
        return Outcome(index, error=f"{type(e).__name__}: {e}{where}")


def map_ordered(fn: Callable[[Any], Any], items: Iterable[Any], *, workers: int | None = None,
                progress: Progress = None) -> list[Outcome]:
    """Call `fn(item)` for every item on `workers` processes; the outcomes in item order.

    Args:
        fn: a picklable (module-level) function of one argument.
        items: picklable arguments.
        workers: number of processes (default: the core count); 1 runs in this process, no pool.
        progress: called as progress(done, total, elapsed_s) after each item finishes.

    Returns:
        One Outcome per item, in the order of `items`.
    """
    items = list(items)
    total = len(items)
    k = default_workers() if workers is None else int(workers)
    if k < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    t0 = time.perf_counter()
    out: list[Outcome | None] = [None] * total

    def done(o: Outcome) -> None:
        out[o.index] = o
        if progress is not None:
            progress(sum(x is not None for x in out), total, time.perf_counter() - t0)

    if k == 1 or total <= 1:
        for i, item in enumerate(items):
            done(_call(fn, i, item))
        return out  # type: ignore[return-value]
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(k, total), mp_context=ctx) as pool:
        futures = [pool.submit(_call, fn, i, item) for i, item in enumerate(items)]
        try:
            for fut in cf.as_completed(futures):
                try:
                    done(fut.result())
                except Exception as e:  # noqa: BLE001 - a worker that died (e.g. killed) fails its item only
                    i = futures.index(fut)
                    done(Outcome(i, error=f"{type(e).__name__}: {e}"))
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return out  # type: ignore[return-value]


def run_all(fn: Callable[[Any], Any], items: Sequence[Any], workers: int | None = None) -> list[Any]:
    """`map_ordered` for callers that want values and an exception on the first failure."""
    res = map_ordered(fn, items, workers=workers)
    bad = [o for o in res if not o.ok]
    if bad:
        raise RuntimeError(f"item {bad[0].index} failed: {bad[0].error}")
    return [o.value for o in res]
