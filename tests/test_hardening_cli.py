"""Bad option values, --out kinds and size limits: exit 2 with one `error:` line naming the option, before
any work, and nothing written (special files left as they were)."""

from __future__ import annotations

import math
import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from graspgait.models import limits
from graspgait.models.task import MAX_SWITCHES
from graspgait.pipeline.cli import EXIT_BAD_INPUT, main

GRASPGAIT = Path(sys.executable).with_name("graspgait")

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


def _err_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error:")]


def test_corpus_size():
    assert len(CASES) >= 100  # the issue tried 173 bad option values: these, for plan and run each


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


def test_run_and_simulate_out_refuse_non_directories(tmp_path, capsys, default_plan):
    from graspgait.planner.planfile import save_plan

    plan = tmp_path / "good.json"
    save_plan(default_plan, plan)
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
