"""The installed package: one top-level name, a face a script can use, coexistence with other packages."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import graspgait
from graspgait.models.task import MAX_SWITCHES, Task
from graspgait.planner import grasp

REPO = Path(__file__).resolve().parents[1]


def _run(code: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_tests_use_the_installed_distribution(tmp_path):
    """The graspgait under test is the one pip installed: from its install location, or (an editable
    install) from this repository's root, never a stray copy."""
    show = subprocess.run([sys.executable, "-m", "pip", "show", "graspgait"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120).stdout
    fields = dict(line.split(": ", 1) for line in show.splitlines() if ": " in line)
    assert fields["Version"] == graspgait.__version__
    here = Path(graspgait.__file__).resolve()
    if "Editable project location" in fields:
        assert here == Path(fields["Editable project location"]).resolve() / "__init__.py"
    else:
        assert here == Path(fields["Location"]).resolve() / "graspgait" / "__init__.py"
        assert REPO not in here.parents


@pytest.mark.slow
def test_wheel_holds_only_graspgait(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path), str(REPO)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (wheel,) = tmp_path.glob("graspgait-*.whl")
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"graspgait", f"graspgait-{graspgait.__version__}.dist-info"}, tops
    names = zipfile.ZipFile(wheel).namelist()
    for sub in ("models", "planner", "validate", "pipeline"):
        assert f"graspgait/{sub}/__init__.py" in names
    assert "graspgait/models/two_finger_disk.xml" in names


@pytest.mark.slow
def test_beside_configobj_and_a_users_models_package(tmp_path):
    """configobj ships a top-level `validate`; a user's folder has its own `models`: all keep working,
    and the face plans and replays the default task."""
    user = tmp_path / "models"
    user.mkdir()
    (user / "__init__.py").write_text("")
    (user / "task.py").write_text("OWNER = 'user'\n")
    code = ("from validate import Validator\n"
            "import models.task\n"
            "from graspgait import Task, plan, simulate\n"
            "import graspgait.validate.replay, graspgait.models.task, sys\n"
            "assert models.task.OWNER == 'user'\n"
            "assert Validator().check('integer', '3') == 3\n"
            "assert graspgait.models.task.Task is Task\n"
            "leaked = [m for m in ('planner', 'pipeline') if m in sys.modules]\n"
            "assert not leaked, leaked\n"
            "report = simulate(plan(Task()))\n"
            "assert report.passed, report.failed\n"
            "print('ok')\n")
    r = _run(code, tmp_path, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_version_from_python_and_command_line(tmp_path):
    r = _run("import graspgait; print(graspgait.__version__)", tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == graspgait.__version__
    r = _run("import importlib.metadata as m; print(m.version('graspgait'))", tmp_path)
    assert r.stdout.strip() == graspgait.__version__  # one source: pyproject reads it from __init__.py
    exe = Path(sys.executable).with_name("graspgait")
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == f"graspgait {graspgait.__version__}"


def test_face_exports_resolve():
    for name in graspgait.__all__:
        assert getattr(graspgait, name) is not None, name
    with pytest.raises(AttributeError):
        graspgait.no_such_name  # noqa: B018
    # completion offers the face and not the module's own helpers (its lazy loader, typing switches)
    shown = set(dir(graspgait))
    assert set(graspgait.__all__) <= shown
    assert not {"annotations", "TYPE_CHECKING", "_EXPORTS"} & shown


@pytest.mark.slow
def test_readme_python_example_runs(tmp_path):
    """The ten-line script in README.md plans, replays and logs the default task, and it passes."""
    text = (REPO / "README.md").read_text()
    block = re.search(r"## Python API.*?```python\n(.*?)```", text, re.S).group(1)
    assert len(block.strip().splitlines()) <= 10
    r = _run(block, tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "passed: True" in r.stdout
    for name in ("report.json", "sim.mcap", "session.rrd", "figure5.png"):
        assert (tmp_path / "out_api" / name).is_file(), name


# --- switches="auto" and the one reach test ---------------------------------------------------------
def _boundary_alphas_rad(rotation_rad: float, task: Task) -> list[float]:
    """Workspace half-angles at which n switches just reach the rotation, and a hair either side."""
    k = task.disk_radius_m / task.contact_radius_m
    out = []
    for n in range(1, 5):
        a = rotation_rad / (1 + 2 * n) * k
        out += [a * (1 - 1e-12), a, a * (1 + 1e-12), a * (1 - 2e-9), a * (1 + 2e-9)]
    return out


@pytest.mark.parametrize("rotation_deg", [60.0, 100.0])
def test_auto_switches_only_solves_counts_the_reach_test_admits(monkeypatch, rotation_deg):
    """At and around every reach boundary, `plan(switches="auto")` hands the solver only counts that
    `check_reachable` accepts, starting at Task.min_switches() (the three copies of this test used to
    disagree: alpha = 11.881188118811881 died with a traceback)."""
    solved: list[int] = []

    def fake_solve(task, options, **_kw):
        grasp.check_reachable(grasp.planning_task(task, options))  # must not raise
        solved.append(task.n_switches)
        return dataclass_plan_stub(task)

    def dataclass_plan_stub(task):
        from graspgait.planner.ocp import Status
        from graspgait.planner.planfile import Plan
        import numpy as np

        return Plan(status=Status.FAILED, message="stub", task=task, switch_times=np.zeros(task.n_switches),
                    t=np.zeros(2), phase=np.zeros(2, int), x=np.zeros((2, 10)), u=np.zeros((2, 4)),
                    contact_force=np.zeros((2, 4)), cost=0.0, solver={})

    monkeypatch.setattr(grasp, "plan_grasp_gait", fake_solve)
    base = Task(rotation_rad=math.radians(rotation_deg))
    for alpha in _boundary_alphas_rad(base.rotation_rad, base):
        try:
            task = base.replace(workspace_half_angle_rad=alpha)
        except Exception as e:  # a task the validator refuses is fine, a crash in the planner is not
            assert type(e).__name__ == "TaskError"
            continue
        solved.clear()
        p = grasp.plan(task, switches="auto")
        first = task.min_switches()
        assert solved == list(range(first, min(first + grasp.AUTO_EXTRA_COUNTS, MAX_SWITCHES) + 1))
        assert not p.ok and "no switch count gave a plan" in p.message
        assert all(task.reaches(n) for n in solved) and not any(task.reaches(n) for n in range(first))


@pytest.mark.slow
def test_cli_auto_at_the_reported_boundary(tmp_path):
    exe = Path(sys.executable).with_name("graspgait")
    out = tmp_path / "p.json"
    r = subprocess.run([str(exe), "plan", "--alpha", "11.881188118811881", "--switches", "auto", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr
    assert r.returncode in (0, 3), r.stderr
    if r.returncode == 0:
        assert json.loads(out.read_text())["status"] == "solved"
    else:
        assert len([ln for ln in r.stderr.splitlines() if ln.startswith("error:")]) == 1
