"""The installed package: one top-level name, a face a script can use, coexistence with other packages."""

from __future__ import annotations

import base64
import hashlib
import importlib.metadata
import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import graspgait

REPO = Path(__file__).resolve().parents[1]


def _run(code: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_tests_use_the_installed_distribution(tmp_path):
    """The graspgait under test is the distribution pip installed: from the environment's site-packages
    (the very files its RECORD lists), or for an editable install from the project folder pip recorded;
    never another copy of the source that happens to be on sys.path. Where the environment lives (inside
    the checkout, as README's command puts it, or anywhere else) does not matter. (pip is asked from an
    empty folder, and the distribution read from where pip found it: `python -m pytest` puts the checkout
    on sys.path, and a build leaves graspgait.egg-info there.)"""
    show = subprocess.run([sys.executable, "-m", "pip", "show", "graspgait"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120).stdout
    fields = dict(line.split(": ", 1) for line in show.splitlines() if ": " in line)
    (dist,) = importlib.metadata.distributions(name="graspgait", path=[fields["Location"]])
    assert fields["Version"] == dist.version == graspgait.__version__
    here = Path(graspgait.__file__).resolve()
    direct_url = json.loads(dist.read_text("direct_url.json") or "{}")
    if "Editable project location" in fields:
        assert direct_url["dir_info"]["editable"], direct_url
        assert here == Path(fields["Editable project location"]).resolve() / "__init__.py"
    else:
        assert not direct_url.get("dir_info", {}).get("editable", False), direct_url
        (init,) = [f for f in dist.files if f.as_posix() == "graspgait/__init__.py"]
        assert here == Path(dist.locate_file(init)).resolve() == Path(fields["Location"]).resolve() / init
        # the very file pip wrote (RECORD's hash), not one copied or edited there since
        digest = hashlib.new(init.hash.mode, here.read_bytes()).digest()
        assert base64.urlsafe_b64encode(digest).rstrip(b"=").decode() == init.hash.value
    # and every graspgait module imported so far comes from that same tree
    for name, module in list(sys.modules.items()):
        if (name == "graspgait" or name.startswith("graspgait.")) and getattr(module, "__file__", None):
            assert here.parent in Path(module.__file__).resolve().parents, (name, module.__file__)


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
    assert "graspgait/py.typed" in names  # type checkers read the package's annotations (PEP 561)
    assert "graspgait/__main__.py" in names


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
    r = subprocess.run([sys.executable, "-m", "graspgait", "--version"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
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
