"""The command line: exit statuses and one-line messages; every bad option value refused before any
work in the option's own units; --out kinds that are refused and left as they were; bad and unreplayable
plan files through `simulate`; the console process itself (one stderr line, no warning, capped math
threads)."""

from __future__ import annotations

import json
import math
import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from corpus import unreplayable_plans
from graspgait.models import limits
from graspgait.models.limits import THREAD_CAPS
from graspgait.models.task import MAX_SWITCHES
from graspgait.pipeline.cli import EXIT_BAD_INPUT, EXIT_NO_PLAN, EXIT_OK, main

GRASPGAIT = Path(sys.executable).with_name("graspgait")


def _err_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error:")]


# --- exit statuses ----------------------------------------------------------------------------------------
def test_plan_default_writes_plan(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--out", str(out)]) == EXIT_OK
    d = json.loads(out.read_text())
    assert d["format"] == "graspgait.plan/1" and d["modes"] == ["D1", "D2", "D1"]
    assert "switch times" in capsys.readouterr().out


def test_one_switch_at_15_deg_exits_3_with_reason(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--switches", "1", "--out", str(out)]) == EXIT_NO_PLAN
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1
    assert "2·alpha" in lines[0] and "try --switches 2" in lines[0]
    assert not out.exists()


def test_auto_switches_chooses_two(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--switches", "auto", "--out", str(out)]) == EXIT_OK
    err = capsys.readouterr().err
    assert "tried 1 switch: out of reach" in err and "chose 2 switches" in err
    assert len(json.loads(out.read_text())["switch_times"]) == 2


def test_one_switch_at_25_deg_solves(tmp_path):
    out = tmp_path / "p.json"
    assert main(["plan", "--switches", "1", "--alpha", "25", "--out", str(out)]) == EXIT_OK
    assert json.loads(out.read_text())["modes"] == ["D1", "D2"]


@pytest.mark.parametrize("argv, fragment", [
    (["plan", "--alpha", "95"], "--alpha must be > 0 and < 90 degrees"),
    (["plan", "--alpha", "-3"], "--alpha must be > 0 and < 90 degrees"),
    (["plan", "--switches", "two"], "--switches"),
    (["plan", "--solver", "snopt"], "invalid choice"),
    (["plan", "--elements", "1"], "--elements"),
    (["plan", "--duration", "0"], "--duration must be"),
    (["plan", "--bogus"], "unrecognized arguments"),
    (["simulate", "does-not-exist.json"], "does not exist"),
    (["run", "--constraints", "paper"], "point fingers"),
    (["plan", "--out", "."], "is a directory"),
    (["run", "--timestep", "0"], "--timestep 0.0 is invalid"),
    (["run", "--control", "pid"], "invalid choice"),
    (["run", "--landing-speed", "-1"], "--landing-speed must be >= 0 and <= 0.05 m/s"),
    (["robustness", "missing.json"], "does not exist"),
    (["robustness", "missing.json", "--trials", "0"], "--trials"),
    (["robustness", "missing.json", "--distribution", "lab"], "invalid choice"),
    (["robustness", "missing.json", "--envelope", "gravity=1"], "unknown envelope factor 'gravity'"),
    (["robustness", "missing.json", "--envelope", "loop_delay_s"], "FACTOR=V1,V2"),
    (["robustness", "missing.json", "--envelope", "loop_delay_s=1e-3,x"], "finite number, got 'x'"),
    (["robustness", "missing.json", "--envelope", "friction_factor=0"], "friction_factor must be > 0"),
    (["robustness", "missing.json", "--envelope", "loop_delay_s=1", "--envelope", "loop_delay_s=2"], "given twice"),
    (["run", "--control", "tracking", "--timestep", "0.0004"], "whole number of --timestep"),
    (["bench", "--trials", "-1"], "--trials"),
    (["bench", "--only", "sweep,nope"], "unknown part nope"),
])
def test_bad_options_exit_2_with_one_line(argv, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == EXIT_BAD_INPUT
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1 and fragment in lines[0]
    assert not (tmp_path / "plan.json").exists()


def test_console_script_help_documents_options():
    cmd = [str(GRASPGAIT)] if GRASPGAIT.exists() else [sys.executable, "-m", "graspgait.pipeline.cli"]
    out = subprocess.run(cmd + ["plan", "--help"], capture_output=True, text=True, check=True).stdout
    for opt in ("--alpha", "--switches", "--solver", "--transcription", "--elements", "--constraints", "--out",
                "--landing-speed", "--control", "--timestep", "--contact-timeconst", "--contact-dampratio"):
        assert opt in out.replace("\n", " ") or opt in subprocess.run(
            cmd + ["run", "--help"], capture_output=True, text=True, check=True).stdout


@pytest.mark.parametrize("content, fragment", [
    ("not json", "is not JSON"),
    ('{"format": "graspgait.plan/99"}', "unknown plan format"),
    ('{"format": "graspgait.plan/1", "task": {}}', "lacks required keys"),
])
def test_simulate_bad_plan_exits_2_and_writes_nothing(tmp_path, capsys, content, fragment):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    out = tmp_path / "out"
    assert main(["simulate", str(bad), "--out", str(out)]) == EXIT_BAD_INPUT
    lines = _err_lines(capsys.readouterr().err)
    assert len(lines) == 1 and fragment in lines[0]
    assert not out.exists()


# --- bad option values, refused before any work ----------------------------------------------------
# value -> why it is bad, per option; each must be refused by plan and run alike
NOT_NUMBERS = ["nan", "NaN", "inf", "-inf", "1e999", "-1e999", "abc", "", "1,5", "0x10", "--"]
BAD_VALUES = {
    "--alpha": NOT_NUMBERS + ["0", "-3", "90", "95", "1e308", "-1e308", "1e-400", "360"],
    "--rotation": NOT_NUMBERS + ["0", "-60", "1e308", "400", "1e6"],
    "--duration": NOT_NUMBERS + ["0", "-1", "1e-400", "1e308", "1e11"],
    "--inertia": NOT_NUMBERS + ["0", "-1", "1e-300", "1e308", "1e11"],
    "--friction": NOT_NUMBERS + ["-0.1", "-1e308", "1e308", "1e11"],
    "--min-normal-force": NOT_NUMBERS + ["-0.5", "-1e308", "1e308"],
    "--switches": ["-1", "1.5", "two", "", str(MAX_SWITCHES + 1), "1e3", "nan", "AUTO"],
    "--elements": ["1", "0", "-5", "1.5", "1e3", "abc", "", "100000", "10000000000"],
    "--solver": ["snopt", "", "IPOPT"],
    "--transcription": ["collocation", "", "Trapezoid"],
    "--constraints": ["none", "", "Paper"],
}
RUN_ONLY = {"--duration": ["10.00005", "4999.9", "0.00005"], "--constraints": ["paper"]}


def _cases():
    for option, values in BAD_VALUES.items():
        for v in values:
            yield option, v
    for option, values in RUN_ONLY.items():
        for v in values:
            yield option, v


CASES = list(_cases())


def test_the_bad_option_values_cover_every_option():
    assert len(CASES) >= 100  # for plan and run each


@pytest.mark.parametrize("command", ["plan", "run"])
def test_bad_option_values_exit_2_naming_the_option(command, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for option, value in CASES:
        if command == "plan" and option in RUN_ONLY and value in RUN_ONLY[option]:
            continue  # plan has no simulator step and may plan the paper's point fingers
        code = main([command, f"{option}={value}"])
        err = capsys.readouterr().err
        lines = _err_lines(err)
        assert code == EXIT_BAD_INPUT, (command, option, value, err)
        assert len(lines) == 1 and "Traceback" not in err and "Warning" not in err, (option, value, err)
        assert option in lines[0] or "point fingers" in lines[0], (option, value, lines[0])
        assert "internal error" not in lines[0]
        assert list(tmp_path.iterdir()) == [], (option, value)


@pytest.mark.parametrize("argv, fragment", [
    (["plan", "--alpha", "1e308"], "--alpha must be > 0 and < 90 degrees, got 1e+308"),
    (["plan", "--rotation", "400"], "--rotation must be > 0 and <= 378.75 degrees (the most 12 switches can turn the disk with alpha = 15°), got 400.0"),
    (["plan", "--duration", "1e11"], "--duration must be >= 1e-15 and <= 1e+10 s"),
    (["plan", "--inertia", "1e-300"], "--inertia must be >= 1e-15"),
    (["plan", "--elements", "100000"], "--elements 100000 per phase × 3 phases would need about"),
    (["run", "--duration", "4999.9"], "--duration 4999.9 needs 5e+07 simulator steps"),
    (["run", "--duration", "10.00005"], "--duration 10.00005 is not a whole number of 0.0001 s simulator steps; "
                                        "use e.g. 10 or 10.0001"),
    (["plan", "--switches", "13"], "--switches: must be an integer 0..12 or 'auto', got 13"),
])
def test_messages_use_the_options_units(argv, fragment, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == EXIT_BAD_INPUT
    (line,) = _err_lines(capsys.readouterr().err)
    assert fragment in line
    assert "_rad" not in line  # never the internal radian fields


def test_a_bad_worker_count_is_named_before_any_file_is_looked_at(tmp_path, capsys, monkeypatch):
    """`--workers 0` with an --out that already exists: the count is what is wrong, and it is said first
    (as the command line is read), whatever the command."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("not a sweep")
    for argv in (["sweep", "--grid", "rotation=30,60", "--workers", "0", "--out", "taken"],
                 ["robustness", "--workers", "-1"], ["bench", "--workers", "0"]):
        assert main(argv) == EXIT_BAD_INPUT, argv
        (line,) = _err_lines(capsys.readouterr().err)
        assert "--workers: must be an integer >= 1" in line, (argv, line)
    assert [p.name for p in (tmp_path / "taken").iterdir()] == ["keep.txt"]


def test_limits_come_from_the_budget(tmp_path, capsys, monkeypatch):
    """The element and duration limits scale with the budget (and a bad budget is one line too)."""
    monkeypatch.chdir(tmp_path)
    big = limits.max_elements_per_phase(3, "hermite-simpson")
    monkeypatch.setenv(limits.BUDGET_ENV, "8")
    assert limits.max_elements_per_phase(3, "hermite-simpson") > 2 * big - 1
    assert limits.max_replay_steps() * 1e-4 > 800
    monkeypatch.setenv(limits.BUDGET_ENV, "0.5")
    assert main(["run", "--duration", "300"]) == EXIT_BAD_INPUT
    assert "at most" in _err_lines(capsys.readouterr().err)[0]
    monkeypatch.setenv(limits.BUDGET_ENV, "lots")
    assert main(["plan"]) == EXIT_BAD_INPUT
    (line,) = _err_lines(capsys.readouterr().err)
    assert limits.BUDGET_ENV in line and "positive number of GiB" in line
    assert list(tmp_path.iterdir()) == []


# --- --out kinds ---------------------------------------------------------------------------------------------
def _special_outs(tmp_path: Path) -> dict[str, Path]:
    """Every kind of thing an --out can name that graspgait must not replace or write through."""
    made = {}
    os.mkfifo(tmp_path / "fifo")
    made["fifo"] = tmp_path / "fifo"
    sock = tmp_path / "sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sock))
    s.close()
    made["socket"] = sock
    (tmp_path / "target.json").write_text("{}")
    os.symlink("target.json", tmp_path / "link_to_file")
    made["symlink to a file"] = tmp_path / "link_to_file"
    os.symlink("nowhere", tmp_path / "dangling")
    made["dangling symlink"] = tmp_path / "dangling"
    os.symlink("loop_b", tmp_path / "loop_a")
    os.symlink("loop_a", tmp_path / "loop_b")
    made["symlink loop"] = tmp_path / "loop_a"
    made["character device"] = Path("/dev/null")
    made["under a regular file"] = tmp_path / "target.json" / "plan.json"
    made["under /proc"] = Path("/proc/graspgait-test/plan.json")
    return made


def _snapshot(paths) -> dict:
    out = {}
    for p in paths:
        try:
            st = os.lstat(p)
            out[p] = (stat.S_IFMT(st.st_mode), st.st_ino, st.st_size)
        except OSError as e:
            out[p] = e.errno
    return out


def test_plan_out_refuses_every_non_regular_file(tmp_path, capsys):
    specials = _special_outs(tmp_path)
    specials["directory"] = tmp_path
    before = _snapshot(specials.values())
    listing = sorted(os.listdir(tmp_path))
    for kind, path in specials.items():
        assert main(["plan", "--out", str(path)]) == EXIT_BAD_INPUT, kind
        (line,) = _err_lines(capsys.readouterr().err)
        assert repr(str(path)) in line, (kind, line)  # names the user's path, not a temporary file
    assert _snapshot(specials.values()) == before  # nothing replaced
    assert sorted(os.listdir(tmp_path)) == listing  # and nothing new


def test_run_and_simulate_out_refuse_non_directories(tmp_path, capsys, small_plan):
    from graspgait.planner.planfile import save_plan

    plan = tmp_path / "good.json"
    save_plan(small_plan, plan)
    specials = _special_outs(tmp_path)
    specials["regular file"] = plan
    (tmp_path / "busy").mkdir()
    os.mkfifo(tmp_path / "busy" / "report.json")
    specials["folder holding a FIFO report.json"] = tmp_path / "busy"
    (tmp_path / "linked").mkdir()
    os.symlink("/dev/null", tmp_path / "linked" / "sim.mcap")
    specials["folder holding a symlink sim.mcap"] = tmp_path / "linked"
    before = _snapshot(list(specials.values()) + [tmp_path / "busy" / "report.json", tmp_path / "linked" / "sim.mcap"])
    listing = sorted(os.listdir(tmp_path))
    for kind, path in specials.items():
        for argv in (["run", "--out", str(path)], ["simulate", str(plan), "--out", str(path)]):
            assert main(argv) == EXIT_BAD_INPUT, (kind, argv)
            (line,) = _err_lines(capsys.readouterr().err)
            assert repr(str(path)) in line, (kind, line)
    assert _snapshot(list(specials.values()) + [tmp_path / "busy" / "report.json",
                                                 tmp_path / "linked" / "sim.mcap"]) == before
    assert sorted(os.listdir(tmp_path)) == listing
    assert sorted(os.listdir(tmp_path / "busy")) == ["report.json"]


def test_symlink_to_a_directory_is_a_valid_out_folder(tmp_path):
    """Files are created inside the link's target; the link itself is never replaced."""
    from graspgait.pipeline.cli import OUTPUT_NAMES, _check_out_dir

    (tmp_path / "real").mkdir()
    os.symlink("real", tmp_path / "out")
    _check_out_dir(tmp_path / "out", OUTPUT_NAMES)  # accepted: no exception
    assert sorted(os.listdir(tmp_path)) == ["out", "real"] and os.listdir(tmp_path / "real") == []


# --- bad plan files through simulate ------------------------------------------------------------------
def _simulate_in_process(tmp_path, capsys, data: bytes) -> tuple[int, list[str], str]:
    path = tmp_path / "plan.json"
    path.write_bytes(data)
    out = tmp_path / "out"
    code = main(["simulate", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert not out.exists()
    return code, _err_lines(err), err


def test_simulate_refuses_every_bad_plan_with_exit_2_and_writes_nothing(corpus, good_dict, tmp_path, capsys):
    for name, data in corpus + unreplayable_plans(good_dict):
        code, lines, err = _simulate_in_process(tmp_path, capsys, data)
        assert code == EXIT_BAD_INPUT, (name, err)
        assert len(lines) == 1 and "Traceback" not in err and "Warning" not in err, (name, err)
        assert "internal error" not in lines[0], (name, lines)


def test_unreplayable_plans_say_why(good_dict, tmp_path, capsys):
    why = {"status failed": "only a solved plan can be replayed", "u = 1e9 everywhere": "plan.json contradicts itself", "duration 10.00005 s": "is not a whole number of 0.0001 s simulator "
           "steps"}
    for name, data in unreplayable_plans(good_dict):
        code, lines, _ = _simulate_in_process(tmp_path, capsys, data)
        assert code == EXIT_BAD_INPUT and why.get(name, "only a solved plan can be replayed") in lines[0], (name, lines)


# --- the console process -----------------------------------------------------------------------------
def _console(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(GRASPGAIT), *args], cwd=cwd, capture_output=True, text=True, timeout=300)


SAMPLE = ["UTF-16 with BOM", "nested 20 000 deep", "task.finger_mass_kg = '12'", "all states zero"]


@pytest.mark.parametrize("name", SAMPLE)
def test_console_script_refuses_bad_plans_in_one_line(corpus, tmp_path, name):
    """The real process: no traceback, no warning, exactly one stderr line, nothing written."""
    (tmp_path / "plan.json").write_bytes(dict(corpus)[name])
    r = _console(["simulate", "plan.json", "--out", "out"], tmp_path)
    assert r.returncode == EXIT_BAD_INPUT, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


def test_console_script_unwritable_out_fails_before_planning(tmp_path):
    """Root passes permission checks, so a read-only place is /proc; the message names the user's path."""
    r = subprocess.run([str(GRASPGAIT), "plan", "--out", "/proc/graspgait/plan.json"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert r.returncode == EXIT_BAD_INPUT
    assert r.stderr.count("\n") == 1 and "'/proc/graspgait/plan.json'" in r.stderr
    assert "planning" not in r.stderr and ".tmp" not in r.stderr


def test_console_script_option_errors_in_one_line(tmp_path):
    """The real process for a few values: one stderr line, no RuntimeWarning (checked before any math)."""
    for argv in (["plan", "--alpha", "1e308"], ["plan", "--inertia", "1e308"], ["run", "--duration", "10.00005"],
                 ["plan", "--elements", "100000"], ["run", "--friction", "nan"]):
        r = subprocess.run([str(GRASPGAIT), *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert r.returncode == EXIT_BAD_INPUT, (argv, r.stderr)
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), (argv, r.stderr)
        assert list(tmp_path.iterdir()) == []
    assert math.isfinite(limits.max_replay_steps())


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
    """The command's own process caps numpy's OpenBLAS pool as the workers do (models.limits.THREAD_CAPS):
    one thread in all, where an uncapped OpenBLAS starts one per core (a cap the caller sets is kept).
    Linux: the process's threads are counted in /proc."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_CAPS}
    out = subprocess.run([sys.executable, "-c", _THREADS_AFTER_NUMPY], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["1", "1"], out
    cores = os.cpu_count() or 1
    out = subprocess.run([sys.executable, "-c", _THREADS_AFTER_NUMPY], env={**env, "OPENBLAS_NUM_THREADS": "2"},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "2" and int(out[1]) == (2 if cores >= 2 else 1), out
