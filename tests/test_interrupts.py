"""Interrupts inside one process: a signal that lands in a weakref callback still stops the command
without a traceback; Ctrl-C inside IPOPT is an interrupt, not a failed solve, for the planner (and
`switches="auto"` stops) and for the command line. (Interrupts of whole `graspgait run` processes at
random moments: test_end_to_end.py.)"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import weakref

import pytest

from graspgait.models.task import Task
from graspgait.pipeline.cli import main
from graspgait.pipeline.signals import EXIT_INTERRUPTED, SIGNALS
from graspgait.planner import grasp, solvers
from graspgait.planner.grasp import PlannerOptions


def test_an_interrupt_landing_in_a_weakref_callback_still_stops_the_command_without_a_traceback(capfd):
    """A signal can land while Python runs a weakref callback (the import system's module-lock clean-up
    is one: a CI run met it), where a raised KeyboardInterrupt cannot propagate and Python prints it as
    "Exception ignored ... Traceback". The handler sends the signal again instead, and it stops the code
    that runs next."""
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
    assert code == EXIT_INTERRUPTED[signal.SIGINT] == 130 and err.splitlines()[-1] == "interrupted", err
    assert "no plan" not in err and "KeyboardInterruptException" not in err and "chose" not in err
    assert list(tmp_path.iterdir()) == []
