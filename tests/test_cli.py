"""The command line: exit statuses and one-line messages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from graspgait.pipeline.cli import EXIT_BAD_INPUT, EXIT_NO_PLAN, EXIT_OK, main


def _err_lines(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]


def test_plan_default_writes_plan(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--out", str(out)]) == EXIT_OK
    d = json.loads(out.read_text())
    assert d["format"] == "graspgait.plan/1" and d["modes"] == ["D1", "D2", "D1"]
    assert "switch times" in capsys.readouterr().out


def test_one_switch_at_15_deg_exits_3_with_reason(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--switches", "1", "--out", str(out)]) == EXIT_NO_PLAN
    lines = _err_lines(capsys)
    assert len(lines) == 1
    assert "2·alpha" in lines[0] and "try --switches 2" in lines[0]
    assert not out.exists()


def test_auto_switches_chooses_two(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--switches", "auto", "--out", str(out)]) == EXIT_OK
    err = capsys.readouterr().err
    assert "tried 1 switches: out of reach" in err and "chose 2 switches" in err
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
    (["bench", "--trials", "-1"], "--trials"),
    (["bench", "--only", "sweep,nope"], "unknown part nope"),
])
def test_bad_options_exit_2_with_one_line(argv, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == EXIT_BAD_INPUT
    lines = _err_lines(capsys)
    assert len(lines) == 1 and fragment in lines[0]
    assert not (tmp_path / "plan.json").exists()


def test_console_script_help_documents_options():
    exe = Path(sys.executable).with_name("graspgait")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "pipeline.cli"]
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
    lines = _err_lines(capsys)
    assert len(lines) == 1 and fragment in lines[0]
    assert not out.exists()
