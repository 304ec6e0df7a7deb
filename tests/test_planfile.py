"""plan.json, read and written: the format's keys, a plan read back equal, the planner's record and
sensitivities, the switch-knot rule, and a corpus of bad files generated from a good one (corpus.py),
each refused with one line naming what is wrong; acceptable variants are read; special files, the size
limit, the JSON writer; and what reading and writing a plan leave unimported."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from corpus import acceptable_plan_files
from graspgait.models import limits
from graspgait.models.state import CONTACT_FORCE_NAMES, INPUT_NAMES, STATE_NAMES
from graspgait.models.task import LEGACY_DEFAULTS, Task, field_names
from graspgait.planner.grasp import SENSITIVITY_FIELDS, PlannerOptions
from graspgait.planner.planfile import PlanFileError, from_json_dict, load_plan, save_plan, to_json_dict


def _in_a_fresh_interpreter(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)


# --- the format ---------------------------------------------------------------------------------------------
def test_plan_json_has_the_formats_keys_and_reads_back_equal(default_plan, tmp_path):
    path = tmp_path / "plan.json"
    save_plan(default_plan, path)
    d = json.loads(path.read_text())
    for key in ("format", "task", "modes", "switch_times", "t", "phase", "state_names", "x", "input_names", "u",
                "u_interpolation", "contact_force_names", "contact_force", "cost", "solver"):
        assert key in d
    assert d["format"] == "graspgait.plan/1"
    assert d["state_names"] == list(STATE_NAMES) and d["input_names"] == list(INPUT_NAMES)
    assert d["contact_force_names"] == list(CONTACT_FORCE_NAMES)
    assert d["modes"] == ["D1", "D2", "D1"] and len(d["switch_times"]) == 2
    for key in ("disk_radius_m", "disk_inertia_kgm2", "finger_mass_kg", "tip_radius_m", "workspace_half_angle_rad",
                "friction_coefficient", "min_normal_force_N", "rotation_rad", "duration_s"):
        assert key in d["task"]
    assert len(d["task"]["finger_mass_kg"]) == 2
    for key in ("name", "status", "iterations", "solve_time_s", "transcription", "elements_per_phase"):
        assert key in d["solver"]
    assert len(d["x"]) == len(d["t"]) == len(d["u"]) == len(d["contact_force"]) == len(d["phase"])
    back = load_plan(path)
    assert back == default_plan
    np.testing.assert_array_equal(back.x, default_plan.x)
    assert back.sample("phi", 5.0) == pytest.approx(default_plan.sample("phi", 5.0))


def test_plan_json_records_the_planner_options_and_sensitivities(default_plan):
    d = to_json_dict(default_plan)
    opts = PlannerOptions()
    for name in ("transcription", "elements", "solver", "constraints", "liftoff_normal_force_N",
                 "unload_fraction", "contact_hold_factor", "friction_margin"):
        assert d["planner"][name] == getattr(opts, name)
    assert d["planner"]["export_points_per_element"] == 8
    assert set(d["sensitivity"]) == set(SENSITIVITY_FIELDS)
    back = from_json_dict(json.loads(json.dumps(d)))
    assert back.sensitivity == default_plan.sensitivity
    # the record read back is the planner's (a typed PlannerRecord), and it writes the same block again
    assert back.planner == default_plan.planner and back.planner.options == opts
    assert back.planner.to_dict() == d["planner"]


def test_switch_knot_rule_of_plan_files(default_plan, tmp_path):
    d = to_json_dict(default_plan)
    assert from_json_dict(d) == default_plan
    # the landing finger's radial speed may jump (−v_n → 0); any other jump is refused, by name
    t = np.asarray(d["t"])
    k = int(np.flatnonzero(np.diff(np.asarray(d["phase"])) == 1)[0])
    bad = json.loads(json.dumps(d))
    bad["x"][k + 1][STATE_NAMES.index("phi_dot")] += 1e-3
    with pytest.raises(PlanFileError, match="phi_dot jumps"):
        from_json_dict(bad)
    bad = json.loads(json.dumps(d))
    bad["task"]["landing_speed_m_s"] = 0.004  # the knots say 0.003
    with pytest.raises(PlanFileError, match="radial speed before the switch"):
        from_json_dict(bad)
    assert t[k] == t[k + 1]


@pytest.mark.parametrize("mutate, fragment", [
    (lambda d: d.pop("x"), "lacks required keys"),
    (lambda d: d.update(format="graspgait.plan/99"), "unknown plan format"),
    (lambda d: d["x"][3].__setitem__(0, float("nan")), "NaN"),
    (lambda d: d["u"].pop(), "rows, expected"),
    (lambda d: d["task"].update(disk_radius_m=-1.0), "disk_radius_m"),
])
def test_bad_plan_files_are_rejected(small_plan, tmp_path, mutate, fragment):
    d = to_json_dict(small_plan)
    mutate(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(PlanFileError, match=fragment) as e:
        load_plan(path)
    assert "\n" not in str(e.value)


# --- the corpus of bad files --------------------------------------------------------------------------------
def test_corpus_is_large_and_named_uniquely(corpus):
    names = [n for n, _ in corpus]
    assert len(names) == len(set(names))
    assert len(names) >= 200  # every kind of defect, for every key, column and task field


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
    for name in field_names():
        d = json.loads(json.dumps(good_dict))
        d["task"].pop(name)
        if name in LEGACY_DEFAULTS:
            assert getattr(Task.from_dict(d["task"]), name) == LEGACY_DEFAULTS[name]
            continue
        with pytest.raises(PlanFileError, match=f"lacks required fields \\['{name}'\\]"):
            from_json_dict(d)


def test_acceptable_variants_are_read(good_dict, small_plan, tmp_path):
    for name, data in acceptable_plan_files(good_dict):
        path = tmp_path / "ok.json"
        path.write_bytes(data)
        p = load_plan(path)
        np.testing.assert_array_equal(p.x, small_plan.x, err_msg=name)
        np.testing.assert_array_equal(p.t, small_plan.t, err_msg=name)
        assert p.task == small_plan.task, name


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


# --- what reading and writing import ---------------------------------------------------------------------------
def test_writing_a_plan_does_not_import_pydantic(tmp_path):
    """Only reading a plan validates its schema (pydantic): planning and saving one leave it unimported,
    which keeps a fresh `graspgait plan` process short."""
    path = tmp_path / "plan.json"
    code = ("import sys; from graspgait.planner.grasp import PlannerOptions, plan; "
            "from graspgait.planner.planfile import save_plan, load_plan; from graspgait.models.task import Task; "
            f"save_plan(plan(Task(), PlannerOptions(elements=6)), {str(path)!r}); "
            "print('pydantic' in sys.modules); load_plan(sys.argv[1]); print('pydantic' in sys.modules)")
    r = _in_a_fresh_interpreter(code, str(path))
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True"]


def test_the_plan_file_module_and_reading_a_plan_do_not_import_casadi(small_plan, tmp_path):
    """plan.json's reader and writer stand apart from the solver: importing graspgait.planner.planfile,
    and reading a plan with load_plan, leave CasADi unimported (`simulate` and the loggers start
    without it)."""
    path = tmp_path / "plan.json"
    save_plan(small_plan, path)
    r = _in_a_fresh_interpreter("import graspgait.planner.planfile, sys; assert 'casadi' not in sys.modules")
    assert r.returncode == 0, r.stderr
    r = _in_a_fresh_interpreter("import sys; from graspgait.planner.planfile import load_plan; "
                                "p = load_plan(sys.argv[1]); assert p.ok and p.t.size > 10; "
                                "assert 'casadi' not in sys.modules, 'casadi was imported'", str(path))
    assert r.returncode == 0, r.stderr
