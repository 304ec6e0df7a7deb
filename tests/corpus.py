"""Test scaffolding: a corpus of bad (and of acceptable) plan files, generated from one good plan.

Nothing is checked in: every entry is built from `to_json_dict` of a solved plan, so the corpus follows
the format (and the Task's fields, whatever fields Task has). `bad_plan_files(d)` gives (name, bytes)
pairs that a reader must refuse with one line; `acceptable_plan_files(d)` gives variants it must read.
Statuses other than "solved" are readable plan files that `simulate` must refuse: `unreplayable_plans`.
"""

from __future__ import annotations

import codecs
import copy
import dataclasses
import json
import math
import pickle
from typing import Any, Callable, Iterator

from graspgait.models.state import FINGER, STATE_NAMES
from graspgait.models.task import Task, field_kinds, field_names

WRONG_KINDS = {"int 3": 3, "string": "abc", "bool": True, "null": None, "object": {"a": 1}, "list": [1.0, 2.0],
               "empty list": []}


def _dump(d: Any) -> bytes:
    return json.dumps(d).encode()  # Python writes NaN and Infinity as bare tokens: not JSON, readers refuse


def _copy(d: dict) -> dict:
    """A deep copy of a plan's JSON dictionary (through pickle: a few times faster than copy.deepcopy)."""
    return pickle.loads(pickle.dumps(d, pickle.HIGHEST_PROTOCOL))


def _mutated(d: dict, fn: Callable[[dict], Any]) -> bytes:
    c = _copy(d)
    fn(c)
    return _dump(c)


def _switch_start(d: dict, j: int) -> int:
    """Index of the first knot of phase j."""
    return d["phase"].index(j)


def _dict_mutations(d: dict) -> Iterator[tuple[str, Callable[[dict], Any]]]:
    required = ["format", "status", "task", "modes", "switch_times", "t", "phase", "state_names", "x", "input_names",
                "u", "u_interpolation", "contact_force_names", "contact_force", "cost", "solver"]
    for key in required:
        yield f"missing {key}", lambda c, k=key: c.pop(k)
    for key in required + ["message", "max_constraint_violation"]:
        for kind, value in WRONG_KINDS.items():
            if key == "solver" and isinstance(value, dict):
                continue  # any object is a valid solver record
            if key == "max_constraint_violation" and value is None:
                continue  # null: unknown, allowed
            if key in ("cost", "max_constraint_violation") and kind == "int 3":
                continue  # a number
            if key == "message" and kind == "string":
                continue
            yield f"{key} is {kind}", lambda c, k=key, v=value: c.__setitem__(k, copy.deepcopy(v))
    # format and status
    for fmt in ("graspgait.plan/2", "graspgait.plan", "", "GRASPGAIT.PLAN/1"):
        yield f"format {fmt!r}", lambda c, f=fmt: c.__setitem__("format", f)
    for status in ("banana", "SOLVED", "", "Solve_Succeeded"):
        yield f"status {status!r}", lambda c, s=status: c.__setitem__("status", s)
    yield "solver.status disagrees", lambda c: c["solver"].__setitem__("status", "failed")
    # knot times
    yield "t decreasing", lambda c: c["t"].__setitem__(5, c["t"][4] - 0.01)
    yield "t ends early", lambda c: c["t"].__setitem__(-1, c["t"][-1] - 0.5)
    yield "t starts late", lambda c: c["t"].__setitem__(0, 0.5)
    yield "t one short", lambda c: c["t"].pop()
    yield "t cell string", lambda c: c["t"].__setitem__(3, "1.5")
    yield "t cell bool", lambda c: c["t"].__setitem__(3, True)
    yield "t cell NaN", lambda c: c["t"].__setitem__(3, math.nan)
    yield "t cell Infinity", lambda c: c["t"].__setitem__(3, math.inf)
    yield "t single knot", lambda c: c.__setitem__("t", [0.0])
    for j in (1, 2):
        def move_knot(c, j=j):
            i = _switch_start(c, j)
            c["t"][i] += 1e-5  # the two rows of a switch no longer carry the same t (still before the next knot)

        yield f"switch {j} knots differ", move_knot
    # switch times
    yield "switch time moved 1 s", lambda c: c["switch_times"].__setitem__(0, c["switch_times"][0] + 1.0)
    yield "switch times swapped", lambda c: c["switch_times"].reverse()
    yield "switch times one short", lambda c: c["switch_times"].pop()
    yield "switch times one extra", lambda c: c["switch_times"].append(9.0)
    yield "switch time at 0", lambda c: c["switch_times"].__setitem__(0, 0.0)
    yield "switch time string", lambda c: c["switch_times"].__setitem__(0, "3.2")
    # phases
    yield "phase one short", lambda c: c["phase"].pop()
    yield "phase skips", lambda c: c.__setitem__("phase", [0 if p == 0 else 2 for p in c["phase"]])
    yield "phase decreasing", lambda c: c["phase"].__setitem__(-1, 0)
    yield "phase 1.5", lambda c: c["phase"].__setitem__(3, 1.5)
    yield "phase string", lambda c: c["phase"].__setitem__(3, "0")
    yield "phase bool", lambda c: c["phase"].__setitem__(0, False)
    yield "phase ends at 1", lambda c: c.__setitem__("phase", [min(p, 1) for p in c["phase"]])
    # modes
    for modes in (["D1", "D2"], ["D1", "D1", "D1"], "D1-D2-D1", ["D1", "D2", "D1", "D2"], [1, 2, 1]):
        yield f"modes {modes!r}", lambda c, m=modes: c.__setitem__("modes", m)
    # tables
    for key, names_key in (("x", "state_names"), ("u", "input_names"), ("contact_force", "contact_force_names")):
        yield f"{key} row short", lambda c, k=key: c[k][7].pop()
        yield f"{key} row long", lambda c, k=key: c[k][7].append(0.0)
        yield f"{key} one row short", lambda c, k=key: c[k].pop()
        yield f"{key} cell string", lambda c, k=key: c[k][7].__setitem__(1, "0.5")
        yield f"{key} cell bool", lambda c, k=key: c[k][7].__setitem__(1, False)
        yield f"{key} cell null", lambda c, k=key: c[k][7].__setitem__(1, None)
        yield f"{key} cell list", lambda c, k=key: c[k][7].__setitem__(1, [0.5])
        yield f"{key} cell NaN", lambda c, k=key: c[k][7].__setitem__(1, math.nan)
        yield f"{key} cell -Infinity", lambda c, k=key: c[k][7].__setitem__(1, -math.inf)
        yield f"{key} cell 1e300", lambda c, k=key: c[k][7].__setitem__(1, 1e300)
        yield f"{key} flat", lambda c, k=key: c.__setitem__(k, [v for row in c[k] for v in row])
        yield f"{names_key} lacks a column", lambda c, nk=names_key: c[nk].pop(0)
        yield f"{names_key} duplicate", lambda c, nk=names_key: c[nk].__setitem__(1, c[nk][0])
        yield f"{names_key} not strings", lambda c, nk=names_key: c.__setitem__(nk, list(range(len(c[nk]))))
    yield "u = 1e300 everywhere", lambda c: c.__setitem__("u", [[1e300] * 4 for _ in c["u"]])
    yield "all states zero", lambda c: c.__setitem__("x", [[0.0] * len(STATE_NAMES) for _ in c["x"]])
    r1, th2 = FINGER[1].r, FINGER[2].theta
    yield "finger 1 inside the disk", lambda c: c["x"][10].__setitem__(r1, 0.5)
    yield "theta2 not pi at t = 0", lambda c: c["x"][0].__setitem__(th2, 0.0)
    # scalars
    for v in ("cubic", "LINEAR", 1):
        yield f"u_interpolation {v!r}", lambda c, v=v: c.__setitem__("u_interpolation", v)
    for v in ("1.3", math.nan, math.inf):
        yield f"cost {v!r}", lambda c, v=v: c.__setitem__("cost", v)
    for v in ("abc", -1.0, math.nan):
        yield f"max_constraint_violation {v!r}", lambda c, v=v: c.__setitem__("max_constraint_violation", v)
    # the task: every field of Task, whatever fields it has
    for name in field_names():
        yield f"task lacks {name}", lambda c, k=name: c["task"].pop(k)
    for name, kind in field_kinds().items():
        wrong = {"string": "12", "bool": True, "null": None, "object": {"a": 1}, "list of one": [1.0]}
        if kind is float:
            wrong.update({"NaN": math.nan, "Infinity": math.inf})
        if kind is int:
            wrong.update({"2.5": 2.5, "string 2": "2"})
        for kind_name, value in wrong.items():
            yield f"task.{name} is {kind_name}", lambda c, k=name, v=value: c["task"].__setitem__(k, v)
    for value in ("12", "ab", {"a": 1.0}, [1.0], [1.0, 2.0, 3.0], ["1", "2"], [True, 1.0], 3.0, [1.0, 0.0],
                  [1.0, -1.0], [1e300, 1.0]):
        yield f"task.finger_mass_kg = {value!r}", lambda c, v=value: c["task"].__setitem__("finger_mass_kg", v)
    out_of_range = [("disk_radius_m", -1.0), ("disk_radius_m", 0.0), ("disk_radius_m", 1e11),
                    ("disk_inertia_kgm2", 1e-300), ("disk_inertia_kgm2", 0.0), ("workspace_half_angle_rad", 0.0),
                    ("workspace_half_angle_rad", 2.0), ("workspace_half_angle_rad", 1.745e306),
                    ("tip_radius_m", 2.0), ("tip_radius_m", -0.01), ("rotation_rad", 100.0), ("rotation_rad", 0.0),
                    ("duration_s", 0.0), ("duration_s", -10.0), ("friction_coefficient", -0.5),
                    ("min_normal_force_N", -1.0), ("clearance_m", 5.0), ("n_switches", 3), ("n_switches", -1),
                    ("n_switches", 13)]
    for name, value in out_of_range:
        yield f"task.{name} = {value!r}", lambda c, k=name, v=value: c["task"].__setitem__(k, v)
    yield "task modes disagree", lambda c: c["task"].__setitem__("modes", ["D1", "D2"])
    yield "task is a list", lambda c: c.__setitem__("task", [1, 2])


def bad_plan_files(d: dict) -> list[tuple[str, bytes]]:
    """(name, file bytes) of plan files a reader must refuse; `d` is a good plan's `to_json_dict`."""
    out = [(name, _mutated(d, fn)) for name, fn in _dict_mutations(d)]
    good = json.dumps(d, indent=1).encode()
    text = good.decode()
    out += [
        ("UTF-16 with BOM", codecs.BOM_UTF16_LE + text.encode("utf-16-le")),
        ("UTF-16 BE without BOM", text.encode("utf-16-be")),
        ("UTF-32 with BOM", codecs.BOM_UTF32_LE + text.encode("utf-32-le")),
        ("invalid UTF-8 byte", good.replace(b'"message": "', b'"message": "\xff', 1)),
        ("Latin-1 text", text.replace('"message": "', '"message": "caf\u00e9 ', 1).encode("latin-1")),
        ("empty file", b""),
        ("whitespace only", b"  \n\t \n"),
        ("not JSON", b"this is not a plan\n"),
        ("truncated", good[: len(good) // 2]),
        ("trailing garbage", good + b"}\n"),
        ("nested 20 000 deep", b"[" * 20000 + b"]" * 20000),
        ("nested 500 deep", b'{"a": ' * 500 + b"1" + b"}" * 500),
        ("deep inside solver", _dump(dict(d, solver=dict(d["solver"], deep=json.loads("[" * 100 + "]" * 100))))),
        ("5000-digit integer", good.replace(b'"cost": ', b'"cost": ' + b"9" * 5000 + b", \"cost_was\": ", 1)),
        ("1e400 overflows", good.replace(b'"cost": ', b'"cost": 1e400, "cost_was": ', 1)),
        ("NaN token in solver", _dump(dict(d, solver=dict(d["solver"], extra=math.nan)))),
        ("duplicate key t", good.replace(b'"t": ', b'"t": [0.0, 10.0], "t": ', 1)),
        ("top-level list", b"[1, 2, 3]"),
        ("top-level string", b'"plan"'),
        ("top-level null", b"null"),
    ]
    return out


def acceptable_plan_files(d: dict) -> list[tuple[str, bytes]]:
    """Variants that are still valid plan files (readers go by name; JSON has one number type)."""
    reordered = copy.deepcopy(d)
    order = list(reversed(range(len(STATE_NAMES))))
    reordered["state_names"] = [STATE_NAMES[i] for i in order] + ["extra_column"]
    reordered["x"] = [[row[i] for i in order] + [0.0] for row in d["x"]]
    floats = copy.deepcopy(d)
    floats["phase"] = [float(p) for p in d["phase"]]
    floats["task"]["n_switches"] = float(d["task"]["n_switches"])
    bare = copy.deepcopy(d)
    for key in ("message", "max_constraint_violation"):
        bare.pop(key)
    bare["solver"] = {}
    bare["task"].pop("modes")
    return [
        ("as written", json.dumps(d, indent=1).encode()),
        ("UTF-8 BOM", codecs.BOM_UTF8 + json.dumps(d).encode()),
        ("extra top-level keys", _dump(dict(d, comment="from a third party", extra={"a": [1, 2]}))),
        ("columns reordered, one extra", _dump(reordered)),
        ("integral floats for integers", _dump(floats)),
        ("optional keys absent", _dump(bare)),
        ("max_constraint_violation null", _dump(dict(d, max_constraint_violation=None))),
        ("unknown task key", _dump(dict(d, task=dict(d["task"], colour="blue")))),
    ]


def unreplayable_plans(d: dict) -> list[tuple[str, bytes]]:
    """Readable plan files that `simulate` must refuse (exit 2): not solved, or beyond what the
    simulator runs (a duration that is not whole steps)."""
    out = [(f"status {s}", _dump(dict(d, status=s, solver=dict(d["solver"], status=s))))
           for s in ("failed", "infeasible", "max_iterations")]
    # forces within the file format's bounds that drive a finger off at ~1e9 m/s: x no longer follows from u
    out.append(("u = 1e9 everywhere", _dump(dict(d, u=[[1e9] * len(row) for row in d["u"]]))))
    # a consistent plan whose duration is not a whole number of 0.1 ms steps
    k = 10.00005 / d["task"]["duration_s"]
    stretched = dict(d, t=[v * k for v in d["t"]], switch_times=[v * k for v in d["switch_times"]],
                     task=dict(d["task"], duration_s=d["task"]["duration_s"] * k), cost=d["cost"] * k)
    out.append(("duration 10.00005 s", _dump(stretched)))
    return out


def random_valid_tasks(rng, n: int) -> list[Task]:
    """`n` random tasks the validator accepts (angles, inertia, friction, duration and switches varied)."""
    tasks = []
    while len(tasks) < n:
        alpha = math.radians(rng.uniform(8, 40))
        switches = int(rng.integers(1, 4))
        task = Task(workspace_half_angle_rad=alpha, n_switches=switches, disk_inertia_kgm2=float(rng.uniform(0.3, 3)),
                    friction_coefficient=float(rng.uniform(0.4, 1.5)), duration_s=float(rng.integers(4, 16)),
                    rotation_rad=1e-3)
        reach = task.max_rotation_rad()
        task = dataclasses.replace(task, rotation_rad=float(rng.uniform(0.3, 0.95)) * reach)
        tasks.append(task)
    return tasks
