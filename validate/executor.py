"""The executor layer every batch command runs on: map one picklable function over many inputs.

Two engines, one contract (`Executor.map`):

- `LocalExecutor` — K worker processes on this machine (the default; no extra dependency).
- `RayExecutor` — Ray Core tasks on a Ray cluster (optional extra `graspgait[ray]`), for studies that
  outgrow one machine: `ray start --head` on one node, `ray start --address HEAD:6379` on the others,
  then `--executor ray --address auto` (or `ray://HOST:10001` through Ray Client).

The contract:
- Results come back in input order, whatever the engine or worker count, so a study's output does not
  depend on how it was run. A worker process serves many inputs, so per-process caches (the planner's
  built solvers) are reused from one input to the next.
- A function that raises is recorded with its error (`TaskResult.error`, the exception's last line), and
  the batch goes on.
- A worker that dies (killed, out of memory, a crash in native code) has its input retried once on a
  fresh worker (`TaskResult.retried`); dying twice is recorded as an error.
- An input that runs longer than `task_timeout_s` has its worker stopped and is recorded as timed out
  (on Ray from when the task reports that it started; through Ray Client, `ray://`, from its submission).
- `on_result(result)` is called in the calling process as each input finishes (so a study can save it
  at once), then `progress(done, total)`; the engines never print.
- Each worker runs its math libraries single-threaded (`WORKER_THREAD_CAPS`): the parallelism is the
  workers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import wait
from typing import Any, Callable, Sequence

from graspgait.models.limits import THREAD_CAPS, thread_caps

Progress = Callable[[int, int], None] | None
OnResult = Callable[["TaskResult"], None] | None

EXECUTORS = ("local", "ray")
POLL_S = 0.5
"""How often the local engine wakes to check timeouts when no worker reports (s)."""
CONNECT_TIMEOUT_S = 10.0
"""How long joining a Ray cluster at an address may take (`--connect-timeout`): a head on the same network
answers in well under a second, and Ray itself would retry for minutes."""
EXIT_MAIN_REIMPORTED = 97
"""A local worker's exit status when the caller's script, which every spawned worker imports again,
starts a batch itself as it is imported (its call is not under `if __name__ == "__main__":`)."""
LOCAL_START_TIMEOUT_S = 180.0
"""How long starting a private local Ray instance may take (15 s measured on a loaded 2-core machine)."""


WORKER_THREAD_CAPS = THREAD_CAPS
"""Thread-pool sizes every worker starts with (`models.limits.THREAD_CAPS`; a value the caller's environment
sets wins), set in the worker's environment before it starts: the libraries read them when they load."""


class ExecutorError(RuntimeError):
    """The engine cannot be used as asked (e.g. Ray is not installed or the cluster is unreachable)."""


class _Engine:
    """What both engines share: use as a context manager (`with make_executor(...) as ex:`), closed on exit."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:  # pragma: no cover - each engine has its own
        raise NotImplementedError


def _importing_main() -> bool:
    """This process is a spawned worker still importing the caller's main module (multiprocessing's
    bootstrap): a batch started now would start workers that import it again, without end."""
    return bool(getattr(mp.current_process(), "_inheriting", False))


def _main_script() -> str:
    """The caller's main module as a person knows it: its file name, or how Python was started."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    return os.path.basename(path) if path else "the main module"


def main_reimported_error() -> ExecutorError:
    """The one-line error of a script whose batch is not under `if __name__ == "__main__":`."""
    return ExecutorError(f"{_main_script()} starts a batch when it is imported, and every local worker process "
                         f"imports it again: put the call under `if __name__ == \"__main__\":` (or use "
                         f"executor=\"ray\")")


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """What one input gave.

    Attributes:
        index: position of the input in the batch.
        value: the function's return value (None when it failed).
        error: None, or one line saying why it failed (exception, timeout, worker death).
        retried: the input's first worker died and it ran again on a fresh one.
        seconds: wall time of the (last) attempt, s.
    """

    index: int
    value: Any
    error: str | None
    retried: bool
    seconds: float

    @property
    def ok(self) -> bool:
        return self.error is None


def _error_line(exc: BaseException) -> str:
    last = traceback.format_exception_only(type(exc), exc)[-1].strip()
    return last.replace("\n", " ")


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def worker_environment() -> dict[str, str]:
    """The thread caps a worker gets: WORKER_THREAD_CAPS, except those this process's environment sets."""
    return thread_caps()


_ENVIRON_LOCK = threading.Lock()


class _Collected:
    """The results of one `map` as they arrive: kept by index, handed to `on_result`, then counted
    for `progress` (both engines)."""

    def __init__(self, n: int, on_result: OnResult, progress: Progress):
        self.results: list[TaskResult | None] = [None] * n
        self.done, self.n, self.on_result, self.progress = 0, n, on_result, progress

    def finish(self, r: TaskResult) -> None:
        self.results[r.index] = r
        self.done += 1
        if self.on_result:
            self.on_result(r)
        if self.progress:
            self.progress(self.done, self.n)


# --- local processes -------------------------------------------------------------------------------
def _worker_main(conn) -> None:
    """A local worker: receive (index, fn, item), send back (index, ok, value-or-error, seconds)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the workers
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        index, fn, item = msg
        t0 = time.perf_counter()
        try:
            value = fn(item)
            out = (index, True, value, time.perf_counter() - t0)
        except Exception as e:  # the function's failure is data for the batch, not the worker's end
            out = (index, False, _error_line(e), time.perf_counter() - t0)
        try:
            conn.send(out)
        except Exception as e:  # an unpicklable result
            conn.send((index, False, f"result could not be sent back: {_error_line(e)}", out[3]))


@dataclasses.dataclass
class _Worker:
    process: Any
    conn: Any
    index: int | None = None  # the input it runs
    started: float = 0.0


class LocalExecutor(_Engine):
    """K worker processes on this machine (spawned, so nothing of the parent's threads is inherited)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = default_workers() if workers is None else int(workers)
        if self.workers < 1:
            raise ExecutorError(f"--workers must be >= 1, got {workers}")
        self._ctx = mp.get_context("spawn")

    def describe(self) -> str:
        return f"local, {self.workers} worker process{'es' if self.workers != 1 else ''}"

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker_main, args=(child,), daemon=True)
        # a spawned worker inherits the environment at start (multiprocessing takes no env argument):
        # set the thread caps for the start only, so this process's own environment is left as it was
        caps = worker_environment()
        with _ENVIRON_LOCK:
            saved = {k: os.environ.get(k) for k in caps}
            os.environ.update(caps)
            try:
                p.start()
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        child.close()
        return _Worker(p, parent)

    @staticmethod
    def _stop(w: _Worker, kill: bool = False) -> None:
        try:
            if kill:
                w.process.kill()
            else:
                w.conn.send(None)
        except (OSError, BrokenPipeError):
            pass
        w.process.join(timeout=5)
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
        w.conn.close()

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], *, on_result: OnResult = None,
            progress: Progress = None, task_timeout_s: float | None = None) -> list[TaskResult]:
        """Run fn(item) for every item; results in input order (see the module docstring).

        Raises:
            ExecutorError: the workers cannot start: the caller's script starts this batch as it is imported
                (`main_reimported_error`).
        """
        if _importing_main():  # a worker importing the caller's script: end it with a status the parent reads
            raise SystemExit(EXIT_MAIN_REIMPORTED)
        n = len(items)
        retried = [False] * n
        pending = deque(range(n))
        workers = [self._start() for _ in range(min(self.workers, n))]
        collected = _Collected(n, on_result, progress)
        finish = collected.finish

        try:
            while collected.done < n:
                for k, w in enumerate(workers):
                    if w.index is None and pending:
                        if not w.process.is_alive():  # died while idle: nothing of the batch was lost
                            self._stop(w, kill=True)
                            if w.process.exitcode == EXIT_MAIN_REIMPORTED:
                                raise main_reimported_error()
                            w = workers[k] = self._start()
                        i = pending.popleft()
                        try:
                            w.conn.send((i, fn, items[i]))
                        except (BrokenPipeError, OSError):  # died just now: the loop below retries it
                            pass
                        w.index, w.started = i, time.perf_counter()
                busy = [w for w in workers if w.index is not None]
                ready = wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=POLL_S)
                now = time.perf_counter()
                for w in list(busy):
                    i = w.index
                    if w.conn in ready or w.conn.poll():
                        try:
                            idx, ok, val, secs = w.conn.recv()
                        except (EOFError, OSError):
                            ok = None  # died while sending: handled as a death below
                        else:
                            w.index = None
                            finish(TaskResult(idx, val if ok else None, None if ok else val, retried[idx], secs))
                            continue
                    if w.process.sentinel in ready or not w.process.is_alive():
                        self._stop(w, kill=True)
                        code = w.process.exitcode  # known once the process is joined
                        if code == EXIT_MAIN_REIMPORTED:
                            raise main_reimported_error()
                        workers[workers.index(w)] = self._start()
                        if retried[i]:
                            finish(TaskResult(i, None, f"worker died twice (exit code {code})", True, now - w.started))
                        else:
                            retried[i] = True
                            pending.appendleft(i)
                    elif task_timeout_s is not None and now - w.started > task_timeout_s:
                        self._stop(w, kill=True)
                        workers[workers.index(w)] = self._start()
                        finish(TaskResult(i, None, f"timed out after {task_timeout_s:g} s", retried[i],
                                          now - w.started))
        finally:
            for w in workers:
                self._stop(w, kill=w.index is not None)
        return collected.results  # type: ignore[return-value]

    def close(self) -> None:
        """Nothing persists between `map` calls."""


# --- Ray -------------------------------------------------------------------------------------------
def _ray_call(fn: Callable[[Any], Any], item: Any):
    """One input as a Ray task in two messages: None as soon as it runs (the caller's timeout clock
    starts then, so waiting for a worker process to start is not counted as the input's time), then
    (ok, value or error line, seconds)."""
    yield None
    t0 = time.perf_counter()
    try:
        yield True, fn(item), time.perf_counter() - t0
    except Exception as e:
        yield False, _error_line(e), time.perf_counter() - t0


def _ray_call_once(fn: Callable[[Any], Any], item: Any) -> tuple[bool, Any, float]:
    """`_ray_call` as one message, for Ray Client (which has no streaming tasks)."""
    return list(_ray_call(fn, item))[-1]


class RayExecutor(_Engine):
    """Ray Core tasks: each input is one task on the cluster (a worker process serves many tasks).

    Args:
        address: None starts a private local Ray instance with `workers` CPUs; "auto" joins the cluster
            this node belongs to (`ray start`); "ray://HOST:PORT" connects through Ray Client.
        workers: CPUs of a private local instance (ignored when joining a cluster).
        runtime_env: Ray's runtime environment for the workers (e.g. {"env_vars": {"PYTHONPATH": ...}}
            when the mapped function lives outside the installed packages). Its env_vars start from the
            thread caps (`worker_environment`); it applies when this executor starts or joins Ray, not
            when Ray was already initialised in this process. The code itself is not shipped: every
            node needs graspgait installed.
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None, runtime_env: dict | None = None,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S):
        if not (isinstance(connect_timeout_s, (int, float)) and connect_timeout_s > 0):
            raise ExecutorError(f"--connect-timeout must be > 0 s, got {connect_timeout_s!r}")
        where = ray_endpoint(address)  # a malformed address is refused before Ray is imported
        try:
            import ray
        except ImportError:
            raise ExecutorError("--executor ray needs Ray: pip install 'graspgait[ray]'") from None
        self._ray = ray
        self.address = address
        if not ray.is_initialized():
            if where is not None:
                _probe(address, *where, connect_timeout_s)
            env = dict(runtime_env or {})
            env["env_vars"] = {**worker_environment(), **(env.get("env_vars") or {})}
            kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                                          configure_logging=False, runtime_env=env)
            if address is None:
                kwargs["num_cpus"] = default_workers() if workers is None else int(workers)
            else:
                kwargs["address"] = address
            _init_ray(ray, kwargs, address, LOCAL_START_TIMEOUT_S if address is None else connect_timeout_s)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        from ray.util.client import ray as client

        # through Ray Client (ray://) a task cannot report that it started: its timeout counts from submission
        self._streaming = not client.is_connected()
        self._remote = (ray.remote(num_returns="streaming", max_retries=0)(_ray_call) if self._streaming
                        else ray.remote(max_retries=0)(_ray_call_once))

    def describe(self) -> str:
        where = self.address or "a private local instance"
        return f"ray at {where}, {self.workers} CPUs"

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], *, on_result: OnResult = None,
            progress: Progress = None, task_timeout_s: float | None = None) -> list[TaskResult]:
        """Run fn(item) for every item as Ray tasks; results in input order (see the module docstring)."""
        ray = self._ray
        from ray.exceptions import RayTaskError, TaskCancelledError, WorkerCrashedError

        n = len(items)
        retried = [False] * n
        pending = deque(range(n))
        inflight: dict[Any, list] = {}  # task -> [index, submitted or (once it runs) started, running]
        fn_ref = ray.put(fn)
        collected = _Collected(n, on_result, progress)
        finish = collected.finish

        def died(i: int, t0: float, now: float) -> None:
            if retried[i]:
                finish(TaskResult(i, None, "worker died twice", True, now - t0))
            else:
                retried[i] = True
                pending.appendleft(i)

        try:
            while collected.done < n:
                while pending and len(inflight) < self.workers:
                    i = pending.popleft()
                    inflight[self._remote.remote(fn_ref, items[i])] = [i, time.perf_counter(), not self._streaming]
                ready, _ = ray.wait(list(inflight), num_returns=1, timeout=POLL_S)
                now = time.perf_counter()
                for task in ready:
                    i, t0, _running = inflight[task]
                    try:
                        msg = ray.get(next(task) if self._streaming else task)
                    except StopIteration:  # ended without a result: its worker went away
                        inflight.pop(task)
                        died(i, t0, now)
                        continue
                    except WorkerCrashedError:
                        inflight.pop(task)
                        died(i, t0, now)
                        continue
                    except (RayTaskError, TaskCancelledError) as e:
                        inflight.pop(task)
                        finish(TaskResult(i, None, _error_line(e), retried[i], now - t0))
                        continue
                    if msg is None:  # it runs now: its timeout counts from here
                        inflight[task] = [i, now, True]
                        continue
                    inflight.pop(task)
                    ok, val, secs = msg
                    finish(TaskResult(i, val if ok else None, None if ok else val, retried[i], secs))
                if task_timeout_s is not None:
                    for task, (i, t0, running) in list(inflight.items()):
                        if running and now - t0 > task_timeout_s:
                            ray.cancel(task, force=True)
                            inflight.pop(task)
                            finish(TaskResult(i, None, f"timed out after {task_timeout_s:g} s", retried[i], now - t0))
        except BaseException:
            for task in inflight:
                ray.cancel(task, force=True)
            raise
        return collected.results  # type: ignore[return-value]

    def close(self) -> None:
        """Leave a cluster we joined running; shut down a private instance we started."""
        if self.address is None and self._ray.is_initialized():
            self._ray.shutdown()


def ray_endpoint(address: str | None) -> tuple[str, int] | None:
    """(host, port) of a Ray address to probe, None for none to probe (a private local instance, "auto").

    Raises:
        ExecutorError: an address that is not "auto", HOST:PORT or ray://HOST:PORT with a port 1..65535.
    """
    if address is None or address == "auto":
        return None
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host  # [::1]:6379
    if not sep or not host or not port.isascii() or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ExecutorError(f"--address {address!r}: give auto, HOST:PORT or ray://HOST:PORT with a port 1..65535 "
                            f"(e.g. ray://head:10001)")
    return host, int(port)


def _probe(address: str, host: str, port: int, timeout_s: float) -> None:
    """A TCP connection to the address (Ray itself would retry a refused one for minutes)."""
    import socket

    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except socket.timeout:
        raise ExecutorError(f"cannot reach Ray at {address}: no answer within {timeout_s:g} s (--connect-timeout); "
                            f"is a Ray head running there?") from None
    except OSError as e:
        raise ExecutorError(f"cannot reach Ray at {address}: {e.strerror or e} (is a Ray head running there? "
                            f"`ray start --head`)") from None


_PARKED = threading.Event()
"""Never set: the thread that started Ray waits on it for the rest of the process (`_init_ray`)."""


class _DropMessage:
    """A logging filter that drops records whose message starts with `prefix`."""

    def __init__(self, prefix: str):
        self.prefix = prefix

    def filter(self, record) -> bool:
        return not str(record.msg).startswith(self.prefix)


def _init_ray(ray, kwargs: dict, address: str | None, timeout_s: float) -> None:
    """ray.init in a thread of its own, waited for in short steps: Ray's own waits (minutes for an address
    that is not a Ray head) neither end nor let SIGINT/SIGTERM through; this one ends after `timeout_s`,
    and an interrupt stops the wait at once (the thread is left to the process's end)."""
    import logging

    done = threading.Event()
    outcome: dict[str, BaseException] = {}

    def init() -> None:
        try:
            ray.init(**kwargs)
        except BaseException as e:  # handed to the waiting thread
            outcome["error"] = e
            done.set()
            return
        done.set()
        # The node processes a private instance starts die with the thread that started them (Ray gives
        # them PR_SET_PDEATHSIG, which Linux sends when that thread ends): this thread stays, parked
        _PARKED.wait()

    # In the main thread ray.init would replace the command's SIGTERM handler with its own; in this thread
    # it says that it does not, in a warning that is no news here
    worker_log = logging.getLogger("ray._private.worker")
    quiet = _DropMessage("SIGTERM handler is not set")
    worker_log.addFilter(quiet)
    # Ray's core writes every failed attempt to reach an address to the process's stderr (not through
    # Python): while joining an address it goes to /dev/null, so that a failure is the one line said here
    saved_fd = None
    if address is not None:
        with contextlib.suppress(OSError):
            saved_fd = os.dup(2)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 2)
            os.close(null)
    try:
        threading.Thread(target=init, name="graspgait-ray-init", daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while not done.wait(0.1):
            if time.monotonic() > deadline:
                what = "start a local Ray instance" if address is None else f"join Ray at {address}"
                raise ExecutorError(f"could not {what} within {timeout_s:g} s"
                                    + (" (--connect-timeout)" if address is not None else ""))
    finally:
        worker_log.removeFilter(quiet)
        if saved_fd is not None:
            os.dup2(saved_fd, 2)
            os.close(saved_fd)
    if "error" in outcome:
        e = outcome["error"]
        if isinstance(e, KeyboardInterrupt):
            raise e
        raise ExecutorError(f"cannot start or reach Ray at {address or 'a local instance'}: {_error_line(e)}") from None


def make_executor(kind: str = "local", *, workers: int | None = None, address: str | None = None,
                  connect_timeout_s: float = CONNECT_TIMEOUT_S):
    """The engine called `kind` ("local" or "ray"); `connect_timeout_s` bounds joining a Ray cluster.

    An engine is a context manager: `with make_executor("local", workers=2) as ex: ex.map(...)` closes it.
    """
    if _importing_main():  # a local worker importing the caller's script (`LocalExecutor.map`)
        raise SystemExit(EXIT_MAIN_REIMPORTED)
    if kind == "local":
        if address is not None:
            raise ExecutorError("--address is for --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, workers, connect_timeout_s=connect_timeout_s)
    raise ExecutorError(f"unknown executor {kind!r}; use one of {EXECUTORS}")
