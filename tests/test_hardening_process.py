"""Real processes: interrupts at random moments, a Ctrl-C inside IPOPT, two runs into one folder, random
valid tasks, and byte-identical repeated runs."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from corpus import random_valid_tasks
from rrd_content import content_differences, read_rrd_content
from graspgait.models.task import Task
from graspgait.pipeline.cli import EXIT_NO_PLAN, EXIT_OK, EXIT_VALIDATION_FAILED, OUTPUT_NAMES, main
from graspgait.pipeline.signals import EXIT_INTERRUPTED, SIGNALS
from graspgait.planner import grasp, ocp
from graspgait.planner.grasp import PlannerOptions
from graspgait.planner.planfile import load_plan

GRASPGAIT = Path(sys.executable).with_name("graspgait")
RERUN = Path(sys.executable).with_name("rerun")
STARTUP_S = 0.05
"""The interpreter's own start-up (reading the console script, site) before graspgait's entry point installs
its handlers: 10-30 ms measured on this 2-core machine; a signal there meets Python's default handling, so
random moments start after it (README, "Interrupts"). On a loaded machine it takes longer: `_startup_s`
measures it where the test runs."""


def _startup_s(runs: int = 3) -> float:
    """The longest of `runs` starts of what precedes the entry point's handlers (the interpreter, site and
    the graspgait package's face), twice over, and at least STARTUP_S, s."""
    took = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import graspgait"], check=True)
        took.append(time.perf_counter() - t0)
    return max(STARTUP_S, 2 * max(took))


def _check_outputs(out: Path) -> list[str]:
    """Every file present in a run's folder is complete and valid; no temporary file is left."""
    if not out.exists():
        return []
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".")], names  # no .NAME.<hex>.tmp, no probe file
    assert set(names) <= set(OUTPUT_NAMES), names
    if "plan.json" in names:
        assert load_plan(out / "plan.json").ok
    if "report.json" in names:
        assert json.loads((out / "report.json").read_text())["format"] == "graspgait.report/1"
    if "sim.mcap" in names:
        from mcap.reader import make_reader

        with open(out / "sim.mcap", "rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) > 100
    if "session.rrd" in names:
        r = subprocess.run([str(RERUN), "rrd", "verify", str(out / "session.rrd")], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
    if "figure5.png" in names:
        import matplotlib.image

        assert matplotlib.image.imread(out / "figure5.png").shape[0] > 100
    if "foxglove_layout.json" in names:
        assert "configById" in json.loads((out / "foxglove_layout.json").read_text())
    for xml in ("model.xml", "scene.xml"):
        if xml in names:
            import mujoco

            mujoco.MjModel.from_xml_path(str(out / xml))
    return names


def _interrupt_runs(tmp_path: Path, n: int, seed: int, signals: list[int]) -> list[tuple[float, int, str, list]]:
    """Start `graspgait run` and send a signal at a random moment of it, until n signals have met a running
    process: moments are uniform between the interpreter's start-up (`_startup_s`) and 95 % of the shortest
    run seen (two uninterrupted runs first, then any run that finished before its moment came)."""
    length = math.inf
    for k in range(2):  # the first may compile the kernels (a session's first plan): the second is a run's length
        t0 = time.perf_counter()
        full = subprocess.run([str(GRASPGAIT), "run", "--out", str(tmp_path / f"full{k}")], capture_output=True,
                              text=True, timeout=600)
        length = min(length, time.perf_counter() - t0)
        assert full.returncode == EXIT_OK, full.stderr
    rng = np.random.default_rng(seed)
    startup = _startup_s()
    results, outran = [], 0
    while len(results) < n:
        k = len(results) + outran
        out = tmp_path / f"o{k}"
        sig = signals[len(results) % len(signals)]
        moment = float(rng.uniform(startup, 0.95 * length))
        start = time.perf_counter()
        p = subprocess.Popen([str(GRASPGAIT), "run", "--out", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        time.sleep(moment)
        alive = p.poll() is None
        p.send_signal(sig)
        stdout, err = p.communicate(timeout=600)
        # A process already exiting (os._exit called, the kernel tearing it down) still counts as alive but
        # acts on no signal: it finished, its output complete, every file written. Such a run, like one
        # that ended before its moment, ran faster than the window: shorten it and draw again.
        finished = p.returncode in (EXIT_OK, EXIT_VALIDATION_FAILED) and "report: " in stdout and \
            "interrupted" not in err and len(_check_outputs(out)) == 5
        if not alive or finished:
            outran += 1
            length = min(length, time.perf_counter() - start)
            assert outran <= n, "runs keep finishing before their moment"
            continue
        assert p.returncode == EXIT_INTERRUPTED[sig], (moment, p.returncode, err)
        assert err.splitlines()[-1] == "interrupted" and "Traceback" not in err, (moment, err)
        assert "no plan" not in err and "error:" not in err, (moment, err)
        results.append((moment, sig, err, _check_outputs(out)))
    return results


def test_interrupts_at_random_moments_of_run(tmp_path):
    results = _interrupt_runs(tmp_path, 3, seed=7, signals=[signal.SIGINT, signal.SIGTERM])
    assert {sig for _, sig, _, _ in results} == {signal.SIGINT, signal.SIGTERM}


@pytest.mark.slow
def test_twenty_interrupts_at_random_moments_of_run(tmp_path):
    """The issue's acceptance: 20 interrupts of `graspgait run` exit 130 with one line, files valid."""
    results = _interrupt_runs(tmp_path, 20, seed=2024, signals=[signal.SIGINT])
    assert len(results) == 20


def test_an_interrupt_landing_in_a_weakref_callback_still_stops_the_command_without_a_traceback(capfd):
    """A signal can land while Python runs a weakref callback (the import system's module-lock clean-up
    is one: a CI run met it), where a raised KeyboardInterrupt cannot propagate and Python prints it as
    "Exception ignored ... Traceback". The handler sends the signal again instead, and it stops the code
    that runs next."""
    import weakref

    class Owner:
        pass

    reached_end = []

    def callback(_ref):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10_000):  # the handler runs here, inside the callback
            pass

    hook_before = sys.unraisablehook
    SIGNALS.reset()
    SIGNALS.install()
    try:
        owner = Owner()
        ref = weakref.ref(owner, callback)
        with pytest.raises(KeyboardInterrupt):
            del owner  # the callback runs now; its KeyboardInterrupt is unraisable
            for _ in range(10_000_000):  # the signal sent again raises here, long before the loop ends
                pass
            reached_end.append(True)
    finally:
        SIGNALS.restore()
        SIGNALS.reset()
    assert ref() is None and not reached_end
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert sys.unraisablehook is hook_before  # the previous hook is back


def _kick_ipopt(monkeypatch, delay_s: float) -> list[threading.Timer]:
    """Send this process SIGINT `delay_s` into every IPOPT solve (the solver object is wrapped)."""
    from graspgait.planner import solvers

    timers: list[threading.Timer] = []
    original = solvers.ipopt_solver

    def ipopt_solver(nlp, options=None):
        solver = original(nlp, options)

        class Kicked:
            def __call__(self, **kw):
                t = threading.Timer(delay_s, os.kill, (os.getpid(), signal.SIGINT))
                timers.append(t)
                t.start()
                return solver(**kw)

            def stats(self):
                return solver.stats()
        return Kicked()

    monkeypatch.setattr(solvers, "ipopt_solver", ipopt_solver)
    return timers


def test_ctrl_c_inside_ipopt_is_an_interrupt_not_a_failed_solve(monkeypatch, capfd):
    """CasADi turns the KeyboardInterrupt into NonIpopt_Exception_Thrown; the planner raises it again,
    and `--switches auto` stops instead of trying the next count."""
    options = PlannerOptions(elements=60)  # a solve of ~0.5 s: the signal lands well inside it
    timers = _kick_ipopt(monkeypatch, 0.1)
    # the mechanism, shown without the planner's guard: IPOPT reports a failed solve
    import contextlib

    from graspgait.planner import solvers

    monkeypatch.setattr(solvers, "solver_interrupts", contextlib.nullcontext)
    p = grasp.plan_grasp_gait(Task(), options)
    timers[-1].join()
    assert not p.ok and "NonIpopt_Exception_Thrown" in p.message
    assert "KeyboardInterruptException" in capfd.readouterr().err  # CasADi's warning
    monkeypatch.undo()
    timers = _kick_ipopt(monkeypatch, 0.1)
    tried: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        grasp.plan(Task(), options, switches="auto", progress=tried.append)
    timers[-1].join()
    # one solve, interrupted; the counts before it were ruled out without solving, none after it was tried
    assert len(timers) == 1 and len(tried) == 2 and all("out of reach" in t for t in tried), tried
    assert "KeyboardInterruptException" not in capfd.readouterr().err  # kept off stderr


def test_cli_ctrl_c_inside_ipopt_says_interrupted(monkeypatch, capsys, tmp_path):
    timers = _kick_ipopt(monkeypatch, 0.1)
    code = main(["plan", "--elements", "60", "--switches", "auto", "--out", str(tmp_path / "p.json")])
    timers[-1].join()
    err = capsys.readouterr().err
    assert code == 130 and err.splitlines()[-1] == "interrupted", err
    assert "no plan" not in err and "KeyboardInterruptException" not in err and "chose" not in err
    assert list(tmp_path.iterdir()) == []


# --- two runs, one folder -------------------------------------------------------------------------------------
def _planned_and_printed(stdout: str) -> tuple[list[float], list[float]]:
    """(switch times of the plan line, planned times of the switch events in the summary table), s."""
    line = next(ln for ln in stdout.splitlines() if ln.startswith("plan: "))
    switches = [float(v) for v in re.findall(r"([0-9.]+) s", line.split("switch times")[1].split(";")[0])]
    events = [float(m.group(1)) for m in re.finditer(r"^finger \d (?:make|break)\s+([0-9.]+)", stdout, re.M)]
    return switches, events


PAIRS = [(["--alpha", "15"], ["--alpha", "20", "--rotation", "50"]),
         (["--alpha", "25", "--switches", "1"], ["--alpha", "15", "--duration", "8"]),
         (["--inertia", "2"], ["--friction", "0.8", "--alpha", "18"])]


def _concurrent_pair(tmp_path: Path, a: list[str], b: list[str]) -> None:
    out = tmp_path / "shared"
    procs = [subprocess.Popen([str(GRASPGAIT), "run", *args, "--out", str(out)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for args in (a, b)]
    results = [p.communicate(timeout=600) + (p.returncode,) for p in procs]
    seen = []
    for (stdout, stderr, code), args in zip(results, (a, b)):
        assert code in (EXIT_OK, EXIT_VALIDATION_FAILED), (args, stderr)
        switches, events = _planned_and_printed(stdout)
        seen.append(switches)
        # the table's planned events are at 0, at each switch of the printed plan, and at the end; the plan
        # line prints 3 decimals, the table 4: equal within their rounding (0.5 ms + 0.05 ms)
        interior = sorted({e for e in events if 0 < e < max(events)})
        assert len(interior) == len(switches), (args, switches, events)
        assert all(abs(a - b) <= 6e-4 for a, b in zip(switches, interior)), (args, switches, events)
    assert seen[0] != seen[1]  # different plans, so a cross-over would show
    _check_outputs(out)


def test_two_concurrent_runs_into_one_folder_replay_their_own_plans(tmp_path):
    _concurrent_pair(tmp_path, *PAIRS[0])


@pytest.mark.slow
@pytest.mark.parametrize("pair", PAIRS[1:])
def test_more_concurrent_pairs(tmp_path, pair):
    _concurrent_pair(tmp_path, *pair)


# --- random valid tasks ---------------------------------------------------------------------------------------
def _task_argv(task: Task) -> list[str]:
    return ["--alpha", repr(math.degrees(task.workspace_half_angle_rad)), "--switches", str(task.n_switches),
            "--rotation", repr(math.degrees(task.rotation_rad)), "--inertia", repr(task.disk_inertia_kgm2),
            "--friction", repr(task.friction_coefficient), "--duration", repr(task.duration_s)]


def _run_random(tmp_path, capsys, tasks) -> None:
    for k, task in enumerate(tasks):
        out = tmp_path / f"r{k}"
        code = main(["run", *_task_argv(task), "--out", str(out)])
        err = capsys.readouterr().err
        errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert code in (EXIT_OK, EXIT_VALIDATION_FAILED, EXIT_NO_PLAN), (task, err)
        assert "Traceback" not in err and "Warning" not in err, (task, err)
        assert len(errors) == (1 if code == EXIT_NO_PLAN else 0), (task, err)
        names = _check_outputs(out)
        assert names == ([] if code == EXIT_NO_PLAN else sorted(OUTPUT_NAMES))


def test_random_valid_tasks_do_not_crash(tmp_path, capsys):
    _run_random(tmp_path, capsys, random_valid_tasks(np.random.default_rng(11), 1))


@pytest.mark.slow
def test_more_random_valid_tasks_do_not_crash(tmp_path, capsys):
    _run_random(tmp_path, capsys, random_valid_tasks(np.random.default_rng(12), 5))


# --- determinism ----------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_two_default_runs_write_identical_outputs(tmp_path, capsys):
    """plan.json apart from the solver's wall-clock figures; report.json, sim.mcap and figure5.png byte for
    byte; session.rrd by its content read back with Rerun's reader (its bytes are Rerun's and differ)."""
    for name in ("a", "b"):
        assert main(["run", "--out", str(tmp_path / name)]) == EXIT_OK
    capsys.readouterr()
    for f in ("report.json", "sim.mcap", "figure5.png"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert content_differences(*(read_rrd_content(tmp_path / name / "session.rrd") for name in ("a", "b"))) == []
    plans = []
    for name in ("a", "b"):
        d = json.loads((tmp_path / name / "plan.json").read_text())
        d["solver"] = {k: v for k, v in d["solver"].items() if not k.endswith("_time_s") and not k.startswith("t_proc")}
        plans.append(d)
    assert plans[0] == plans[1]
