"""Strict input: ASCII decimal numbers only, options spelled out and given once, what `simulate` would
refuse refused by `plan` too, forces the solver cannot resolve refused before any solve; a Ray address
that does not answer is refused within its timeout, and an interrupt while connecting is honoured."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from graspgait.models import limits
from graspgait.models.literals import parse_decimal, parse_integer
from graspgait.pipeline.cli import EXIT_BAD_INPUT, main

GRASPGAIT = Path(sys.executable).with_name("graspgait")


@pytest.mark.parametrize("text, value", [("15", 15.0), ("-2.5", -2.5), ("+1e-3", 1e-3), (".5", 0.5), ("5.", 5.0),
                                         ("0", 0.0), ("1E3", 1000.0)])
def test_decimal_literals(text, value):
    assert parse_decimal(text) == value


@pytest.mark.parametrize("text", ["1_5", "١٥", "１５", " 15", "15 ", "nan", "inf", "-Infinity", "1e999", "-0", "-0.0",
                                  "0x10", "1,5", "", "15deg", "1e", "e3", "--1"])
def test_not_decimal_literals(text):
    with pytest.raises(ValueError):
        parse_decimal(text)


def test_integer_literals():
    assert parse_integer("30") == 30 and parse_integer("-2") == -2
    for text in ("3_0", "٣", "30.0", "3e1", " 30", "1" * 19):
        with pytest.raises(ValueError):
            parse_integer(text)


def _error_of(capsys, *argv: str) -> tuple[int, list[str]]:
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("argv, fragment", [
    (["plan", "--alpha", "1_5"], "not a number"),
    (["plan", "--alpha", "١٥"], "not a number"),
    (["plan", "--min-normal-force", "-0"], "negative zero"),
    (["plan", "--elements", "3_0"], "not an integer"),
    (["plan", "--switches", "٢"], "integer"),
    (["plan", "--alp", "15"], "unrecognized arguments: --alp"),
    (["plan", "--min", "1"], "unrecognized arguments: --min"),
    (["run", "--time", "0.001"], "unrecognized arguments: --time"),
    (["plan", "--alpha", "15", "--alpha", "20"], "--alpha is given twice"),
    (["plan", "--alpha=15", "--alpha=15"], "--alpha is given twice"),
    (["run", "--spawn", "--spawn"], "--spawn is given twice"),
    (["simulate", "p.json", "--timestep", "1_0"], "not a number"),
    (["robustness", "p.json", "--trials", "1e3"], "not an integer"),
    (["sweep", "--grid", "alpha=15", "--workers", "1", "--workers", "2"], "--workers is given twice"),
    (["bench", "--runs", "5", "--runs", "6"], "--runs is given twice"),
])
def test_lenient_input_is_refused(capsys, tmp_path, argv, fragment):
    os.chdir(tmp_path)
    code, lines = _error_of(capsys, *argv)
    assert code == EXIT_BAD_INPUT and len(lines) == 1 and fragment in lines[0], lines
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, fragment", [
    (["--duration", "10.00005"], "is not a whole number of 0.0001 s simulator steps"),
    (["--duration", "1e6"], "at most 399"),
    (["--min-normal-force", "1e6"], "beyond the 1.13e+04 N"),
    (["--duration", "0.01"], "at least 0.0249 s"),
    (["--inertia", "1e6"], "--duration 10 (the default) is too short"),
    (["--rotation", "80", "--alpha", "85", "--duration", "0.02", "--switches", "0"], "too short"),
])
def test_plan_refuses_before_any_solve_what_cannot_plan_or_replay(capsys, tmp_path, argv, fragment):
    out = tmp_path / "plan.json"
    t0 = time.perf_counter()
    code, lines = _error_of(capsys, "plan", *argv, "--out", str(out))
    assert code == EXIT_BAD_INPUT and len(lines) == 1 and fragment in lines[0], lines
    assert not out.exists() and time.perf_counter() - t0 < 30, "refused before any solve"


def test_the_force_limit_follows_from_the_solver_tolerance():
    from graspgait.planner.solvers import IPOPT_DEFAULTS

    assert IPOPT_DEFAULTS["ipopt.constr_viol_tol"] == limits.SOLVER_CONSTRAINT_TOL
    assert math.isclose(limits.MAX_FORCE_N, limits.SOLVER_CONSTRAINT_TOL /
                        (limits.FORCE_ROW_OPERATIONS * sys.float_info.epsilon))
    ft, fn = limits.least_peak_force_N(10.0, 1.0, math.radians(60), 1.0, 0.6)
    assert math.isclose(ft, 4 * math.radians(60) / 100) and math.isclose(fn, ft / 0.6)


def test_a_sweep_point_beyond_the_force_limit_is_an_error_row(tmp_path):
    from graspgait.validate.executor import LocalExecutor
    from graspgait.validate.grid import Grid, SweepSpec, parse_axis
    from graspgait.validate.sweep import read_rows, run_sweep
    from graspgait.planner.grasp import plan

    spec = SweepSpec(Grid((parse_axis("min-normal-force=1e6"),)))
    res = run_sweep(spec, tmp_path / "s", LocalExecutor(1), planner=plan)
    row = read_rows(res.table)[0]
    assert row["status"] == "error" and "beyond" in row["error"]


# --- Ray -----------------------------------------------------------------------------------------------------------
def _silent_server() -> tuple[socket.socket, int]:
    """A TCP server that accepts connections and never answers (not a Ray head): Ray would wait for ever."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    held = []

    def serve():
        while True:
            try:
                held.append(srv.accept()[0])
            except OSError:
                return
    threading.Thread(target=serve, daemon=True).start()
    return srv, srv.getsockname()[1]


def _robustness(plan_path: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([str(GRASPGAIT), "robustness", str(plan_path), "--trials", "2", "--executor", "ray",
                             "--out", str(out), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory, default_plan):
    from graspgait.planner.planfile import save_plan

    path = tmp_path_factory.mktemp("p") / "plan.json"
    save_plan(default_plan, path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("address, fragment", [("127.0.0.1:1", "Connection refused"),
                                               ("localhost:99999", "a port 1..65535"),
                                               ("ray://127.0.0.1:1", "Connection refused"), ("bogus", "HOST:PORT")])
def test_an_unreachable_ray_address_is_exit_2_at_once(plan_file, tmp_path, address, fragment):
    pytest.importorskip("ray")
    t0 = time.perf_counter()
    p = _robustness(plan_file, tmp_path / "r", "--address", address)
    _, err = p.communicate(timeout=120)
    assert p.returncode == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and fragment in err, err
    assert time.perf_counter() - t0 < 30 and not (tmp_path / "r").exists()


@pytest.mark.slow
def test_a_ray_address_that_never_answers_times_out(plan_file, tmp_path):
    pytest.importorskip("ray")
    srv, port = _silent_server()
    try:
        t0 = time.perf_counter()
        p = _robustness(plan_file, tmp_path / "r", "--address", f"127.0.0.1:{port}", "--connect-timeout", "3")
        _, err = p.communicate(timeout=120)
        took = time.perf_counter() - t0
    finally:
        srv.close()
    assert p.returncode == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and "within 3 s (--connect-timeout)" in err, err
    assert took < 60


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_while_connecting_to_ray_is_honoured(plan_file, tmp_path, sig):
    pytest.importorskip("ray")
    srv, port = _silent_server()
    try:
        p = subprocess.Popen([str(GRASPGAIT), "sweep", "--grid", "alpha=15", "--executor", "ray", "--address",
                              f"127.0.0.1:{port}", "--connect-timeout", "120", "--out", str(tmp_path / "s")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(6)  # Ray imported, waiting for the head
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        srv.close()
    assert p.returncode == {signal.SIGINT: 130, signal.SIGTERM: 143}[sig], err
    assert err.strip().splitlines() == ["interrupted"], err
    assert not (tmp_path / "s").exists()
