"""Bad plan files, generated from a good one: every one is refused with one line naming what is wrong,
by the library and by `graspgait simulate` (exit 2, nothing written); acceptable variants are read."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from corpus import acceptable_plan_files, bad_plan_files, unreplayable_plans
from graspgait.models import limits
from graspgait.models.task import Task, field_names
from graspgait.planner.planfile import PlanFileError, from_json_dict, load_plan, to_json_dict
from graspgait.pipeline.cli import EXIT_BAD_INPUT, main

GRASPGAIT = Path(sys.executable).with_name("graspgait")


@pytest.fixture(scope="module")
def good_dict(default_plan):
    return to_json_dict(default_plan)


@pytest.fixture(scope="module")
def corpus(good_dict):
    return bad_plan_files(good_dict)


def _err_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error:")]


def test_corpus_is_large_and_named_uniquely(corpus):
    names = [n for n, _ in corpus]
    assert len(names) == len(set(names))
    assert len(names) >= 200  # the issue's corpus had 231 mutations; this one covers the same kinds


def test_every_bad_plan_file_is_refused_with_one_line(corpus, tmp_path):
    for name, data in corpus:
        path = tmp_path / "bad.json"
        path.write_bytes(data)
        with pytest.raises(PlanFileError) as e:
            load_plan(path)
        msg = str(e.value)
        assert msg and "\n" not in msg, name
        assert "Traceback" not in msg and len(msg) < 400, (name, msg)


@pytest.mark.parametrize("mutation, fragment", [
    ("status 'banana'", "'status' must be one of 'solved'"),
    ("switch time moved 1 s", "switch_times must equal the duplicated knots"),
    ("switch 1 knots differ", "exactly the same time"),
    ("task.finger_mass_kg = '12'", "finger_mass_kg must be a list of 2 numbers (kg), got a string '12'"),
    ("task.finger_mass_kg = {'a': 1.0}", "finger_mass_kg must be a list of 2 numbers"),
    ("task.finger_mass_kg is string", "finger_mass_kg must be a list of 2 numbers"),
    ("task.duration_s is string", "duration_s must be a number (s), got a string '12'"),
    ("task.duration_s is bool", "duration_s must be a number (s), got a bool"),
    ("task lacks clearance_m", "lacks required fields ['clearance_m']"),
    ("modes is int 3", "plan key 'modes' must be a list"),
    ("max_constraint_violation 'abc'", "'max_constraint_violation' must be a finite number >= 0, or null"),
    ("x cell string", "plan key 'x[7][1]' must be a number, got a string '0.5'"),
    ("x cell NaN", "plan key 'x[7][1]' is NaN"),
    ("u = 1e300 everywhere", "beyond ±1e+10"),
    ("all states zero", "inside the disk"),
    ("t decreasing", "plan key 't' decreases at knot 5"),
    ("UTF-16 with BOM", "is UTF-16 text; plan files are UTF-8 JSON"),
    ("UTF-16 BE without BOM", "UTF-16 or UTF-32"),
    ("invalid UTF-8 byte", "is not UTF-8 text (byte 0xff"),
    ("nested 20 000 deep", "nested deeper than 32 levels"),
    ("nested 500 deep", "nested deeper than 32 levels"),
    ("5000-digit integer", "not a plan"),
    ("duplicate key t", "has the key 't' twice"),
    ("missing x", "lacks required keys ['x']"),
    ("empty file", "is empty"),
])
def test_messages_name_the_key_and_what_is_valid(corpus, tmp_path, mutation, fragment):
    data = dict(corpus)[mutation]
    path = tmp_path / "bad.json"
    path.write_bytes(data)
    with pytest.raises(PlanFileError) as e:
        load_plan(path)
    assert fragment in str(e.value)


def test_every_task_field_is_required(good_dict):
    """Derived from the dataclass: a field added to Task is required in plan.json at once, except the
    fields older files lack (LEGACY_DEFAULTS), which read as what those files meant."""
    from graspgait.models.task import LEGACY_DEFAULTS

    for name in field_names():
        d = json.loads(json.dumps(good_dict))
        d["task"].pop(name)
        if name in LEGACY_DEFAULTS:
            assert getattr(Task.from_dict(d["task"]), name) == LEGACY_DEFAULTS[name]
            continue
        with pytest.raises(PlanFileError, match=f"lacks required fields \\['{name}'\\]"):
            from_json_dict(d)


def test_acceptable_variants_are_read(good_dict, default_plan, tmp_path):
    for name, data in acceptable_plan_files(good_dict):
        path = tmp_path / "ok.json"
        path.write_bytes(data)
        p = load_plan(path)
        np.testing.assert_array_equal(p.x, default_plan.x, err_msg=name)
        np.testing.assert_array_equal(p.t, default_plan.t, err_msg=name)
        assert p.task == default_plan.task, name


def test_special_files_as_the_plan_each_get_their_own_message(tmp_path):
    (tmp_path / "dir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    os.symlink("loop_b", tmp_path / "loop_a")
    os.symlink("loop_a", tmp_path / "loop_b")
    os.symlink("nowhere.json", tmp_path / "dangling")
    cases = {"dir": "is a directory", "fifo": "is a FIFO", "loop_a": "is a symlink loop",
             "dangling": "is a broken symlink", "absent.json": "does not exist"}
    for name, fragment in cases.items():
        with pytest.raises(PlanFileError, match=fragment):
            load_plan(tmp_path / name)
    with pytest.raises(PlanFileError, match="is a character device"):
        load_plan("/dev/null")


def test_size_limit_is_checked_before_reading(good_dict, tmp_path, monkeypatch):
    """A budget that admits ~3.5 MB of plan file refuses a 5 MB one up front, and reads a small one."""
    budget_gib = (limits.BASE_BYTES + 3.5e6 * limits.PLAN_FILE_BYTES_PER_BYTE) / limits.GIB
    monkeypatch.setenv(limits.BUDGET_ENV, repr(budget_gib))
    big = tmp_path / "big.json"
    big.write_text(json.dumps(dict(good_dict, padding="x" * 5_000_000)))
    with pytest.raises(PlanFileError, match="plan files are limited to 3.5 MB"):
        load_plan(big)
    small = tmp_path / "small.json"
    small.write_text(json.dumps(good_dict))
    load_plan(small)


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
    why = {"status failed": "only a solved plan can be replayed", "u = 1e9 everywhere": "plan.json contradicts itself",
           "duration 10.00005 s": "is not a whole number of 0.0001 s simulator steps"}
    for name, data in unreplayable_plans(good_dict):
        code, lines, _ = _simulate_in_process(tmp_path, capsys, data)
        assert code == EXIT_BAD_INPUT and why.get(name, "only a solved plan can be replayed") in lines[0], (name, lines)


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


PROGRESS = ("plan: ", "replaying ", "replay done")  # what simulate says while it replays (stderr)


@pytest.mark.slow
def test_console_script_refuses_the_whole_corpus(corpus, good_dict, tmp_path):
    """A tenth of the file corpus and every unreplayable plan through the real process. A plan that is
    read and then fails in the replay has said what it replays first; its last line is the one error."""
    for name, data in corpus[::10] + unreplayable_plans(good_dict):
        (tmp_path / "plan.json").write_bytes(data)
        r = _console(["simulate", "plan.json", "--out", "out"], tmp_path)
        assert r.returncode == EXIT_BAD_INPUT, (name, r.stderr)
        lines = r.stderr.splitlines()
        assert lines[-1].startswith("error: ") and all(ln.startswith(PROGRESS) for ln in lines[:-1]), (name, r.stderr)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"], name


def test_json_text_is_the_text_json_dumps_writes(good_dict):
    """The files' JSON writer gives json.dumps(indent=1)'s text to the byte (it is only faster), and
    refuses what json refuses: NaN and infinities anywhere, values json cannot encode."""
    from graspgait.models.files import json_text

    nested = {"z": [1, 2.5, True, None, "x\u00e9\n"], "a": {"c": [], "b": [[0.1, -0.0], [1e-05, 5e-324]],
              "d": {}}, 3: (1.0, 2.0), 2.5: [1.0, 2], None: [True, 1.0], "e": [[]]}
    # tables, and lists that start like one but are not (each must fall back to the general walk)
    tables = [[[1.0, 2.0], [3.5]], [(1.0, 2.0), [0.5]], [[1.0], []], [[1.0], "ab"], [[1.0], [None]],
              [[1, 2.0]], [[True]], [[[1.0]]], [[1.0], {"k": 1.0}], [["a"]], {"t": [[1e300, 2.0], [0.1]]}]
    for doc in (good_dict, nested, [], {}, 1e300, "s", None, *tables):
        for sort_keys in (False, True):
            if sort_keys and doc is nested:  # json cannot sort mixed key types either
                doc = {str(k): v for k, v in nested.items()}
            assert json_text(doc, sort_keys=sort_keys) == json.dumps(doc, indent=1, allow_nan=False,
                                                                      sort_keys=sort_keys) + "\n"
    for bad in (float("nan"), [1.0, float("inf")], {"a": [[float("-inf")]]}, [float("nan"), 1],
                [[1.0], [2.0, float("nan")]], [[1.0, 2.0], [float("inf")]]):
        with pytest.raises(ValueError):
            json_text(bad)
    with pytest.raises(TypeError):
        json_text({"a": object()})


def test_writing_a_plan_does_not_import_pydantic(tmp_path):
    """Only reading a plan validates its schema (pydantic): planning and saving one leave it unimported,
    which keeps a fresh `graspgait plan` process short."""
    path = tmp_path / "plan.json"
    code = ("import sys; from graspgait.planner.grasp import plan; from graspgait.planner.planfile import save_plan, "
            "load_plan; from graspgait.models.task import Task; "
            f"save_plan(plan(Task()), {str(path)!r}); "
            "print('pydantic' in sys.modules); load_plan(sys.argv[1]); print('pydantic' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True"]
