"""A plan file must agree with itself: x follows from u for its task (the transcription's own defects),
the contact forces are the ones x and u imply, a finger in contact sits on the rim, and the recorded
cost and violation are the ones the numbers give. Every plan the planner writes reads back."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspgait.models.dynamics import finger_disk_rhs, sticking_contact_force
from graspgait.models.task import Task
from graspgait.pipeline.cli import EXIT_BAD_INPUT, main
from graspgait.planner.grasp import PlannerOptions, plan
from graspgait.planner.plancheck import check_plan
from graspgait.planner.planfile import PlanFileError, from_json_dict, to_json_dict

GRASPGAIT = Path(sys.executable).with_name("graspgait")


@pytest.fixture(scope="module")
def plans(default_plan):
    """The default plan and a trapezoid one, as plan.json objects."""
    trap = plan(Task(), PlannerOptions(transcription="trapezoid"))
    assert trap.ok
    return {"hermite-simpson": to_json_dict(default_plan), "trapezoid": to_json_dict(trap)}


def _contact_knot(d: dict, phase: int = 0) -> int:
    return d["phase"].index(phase) + 3


def _scale_column(d, key, names_key, name, k):
    i = d[names_key].index(name)
    for row in d[key]:
        row[i] *= k


MUTATIONS = {
    "r = 1 km while the modes say contact": lambda d: d["x"][_contact_knot(d)].__setitem__(
        d["state_names"].index("r2"), 1000.0),
    "inputs x1e6": lambda d: d.__setitem__("u", [[v * 1e6 for v in r] for r in d["u"]]),
    "u columns relabelled (x and y of finger 1)": lambda d: d.__setitem__("input_names", ["u1y", "u1x", "u2x", "u2y"]),
    "u columns relabelled (finger 1 and 2)": lambda d: d.__setitem__("input_names", ["u2x", "u2y", "u1x", "u1y"]),
    "inertia doubled under the same x and u": lambda d: d["task"].__setitem__("disk_inertia_kgm2", 2.0),
    "inertia 1 % more": lambda d: d["task"].__setitem__("disk_inertia_kgm2", 1.01),
    "finger 1 mass changed": lambda d: d["task"].__setitem__("finger_mass_kg", [2.0, 1.0]),
    "finger 2 mass changed": lambda d: d["task"].__setitem__("finger_mass_kg", [1.0, 0.5]),
    "solved with violation 1e308": lambda d: d.__setitem__("max_constraint_violation", 1e308),
    "solved with cost 1e308": lambda d: d.__setitem__("cost", 1e308),
    "cost 0.1 % off": lambda d: d.__setitem__("cost", d["cost"] * 1.001),
    "contact forces doubled": lambda d: d.__setitem__("contact_force", [[2 * v for v in r] for r in d["contact_force"]]),
    "one input 1 N off": lambda d: d["u"][len(d["u"]) // 5].__setitem__(1, d["u"][len(d["u"]) // 5][1] + 1.0),
    "disk angle shifted from a knot on": lambda d: [r.__setitem__(0, r[0] + 0.05) for r in d["x"][len(d["x"]) // 3:]],
    "state columns relabelled (r1 and r2)": lambda d: d.__setitem__(
        "state_names", [{"r1": "r2", "r2": "r1"}.get(n, n) for n in d["state_names"]]),
    "u held (zoh) in a solved plan": lambda d: d.__setitem__("u_interpolation", "zoh"),
    "another transcription recorded": lambda d: d["planner"].__setitem__(
        "transcription", "trapezoid" if d["planner"]["transcription"] == "hermite-simpson" else "hermite-simpson"),
}


@pytest.mark.parametrize("transcription", ["hermite-simpson", "trapezoid"])
@pytest.mark.parametrize("name", list(MUTATIONS))
def test_a_plan_that_contradicts_itself_is_refused(plans, transcription, name):
    d = copy.deepcopy(plans[transcription])
    MUTATIONS[name](d)
    with pytest.raises(PlanFileError) as e:
        from_json_dict(json.loads(json.dumps(d)))
    line = str(e.value)
    assert "\n" not in line
    assert "contradicts itself" in line or "plan key" in line, line
    if "contradicts itself" in line and re.search(r"knot \d", line):
        assert "t = " in line, "the worst knot is named with its time"


@pytest.mark.parametrize("name", ["r = 1 km while the modes say contact", "inputs x1e6",
                                  "u columns relabelled (x and y of finger 1)", "inertia doubled under the same x and u",
                                  "finger 1 mass changed", "solved with violation 1e308", "solved with cost 1e308"])
def test_simulate_calls_a_self_contradicting_plan_a_bad_file(plans, tmp_path, capsys, name):
    d = copy.deepcopy(plans["hermite-simpson"])
    MUTATIONS[name](d)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(d))
    code = main(["simulate", str(path), "--out", str(tmp_path / "out")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")]
    assert code == EXIT_BAD_INPUT and len(err) == 1, err
    assert not (tmp_path / "out").exists()


def test_a_failed_plan_is_not_held_to_the_dynamics(plans):
    """The last iterate of a failed solve need not satisfy anything: it reads (simulate refuses it)."""
    d = copy.deepcopy(plans["hermite-simpson"])
    d["status"] = d["solver"]["status"] = "max_iterations"
    d["u"] = [[v * 3 for v in r] for r in d["u"]]
    assert not from_json_dict(d).ok


def test_the_numpy_dynamics_are_the_planners(default_plan):
    """models.dynamics on numpy arrays gives what its CasADi function gives."""
    from graspgait.models.dynamics import dynamics_function

    x, u = default_plan.x.T, default_plan.u.T
    F = sticking_contact_force(default_plan.task, x, u, 2)
    got = finger_disk_rhs(default_plan.task, x, u, F)
    want = np.asarray(dynamics_function(default_plan.task).map(x.shape[1])(x, u, F))
    assert np.allclose(got, want, rtol=1e-14, atol=1e-14)


def test_reading_a_plan_loads_no_casadi():
    r = subprocess.run([sys.executable, "-c", "import sys, graspgait.planner.planfile as pf; "
                        "assert 'casadi' not in sys.modules; print('ok')"], capture_output=True, text=True)
    assert r.stdout.strip() == "ok", r.stderr


# --- every plan the planner writes reads back, well inside the tolerances ------------------------------------------
VARIED = {
    "trapezoid, no-impact landings": (Task(landing_speed_m_s=0.0), PlannerOptions(transcription="trapezoid"), None),
    "no-impact landings": (Task(landing_speed_m_s=0.0), PlannerOptions(), None),
    "paper constraint set": (Task(landing_speed_m_s=0.0), PlannerOptions(constraints="paper"), None),
    "paper set, trapezoid": (Task(landing_speed_m_s=0.0), PlannerOptions(constraints="paper", transcription="trapezoid"),
                             None),
    "one switch, alpha 25": (Task(workspace_half_angle_rad=math.radians(25), n_switches=1), PlannerOptions(), None),
    "heavy disk, less friction": (Task(disk_inertia_kgm2=3.0, friction_coefficient=0.6), PlannerOptions(), None),
    "unequal fingers": (Task(finger_mass_kg=(2.0, 0.5)), PlannerOptions(), None),
    "auto switches, 100 degrees": (Task(rotation_rad=math.radians(100)), PlannerOptions(), "auto"),
    "12 elements": (Task(), PlannerOptions(elements=12), None),
}


def _margins(p) -> dict:
    back = from_json_dict(json.loads(json.dumps(to_json_dict(p))))
    m: dict = {}
    assert check_plan(back.task, back.planner.transcription, back.planner.export_points_per_element, back.t,
                      back.phase, back.x, back.u, back.contact_force, back.cost, back.max_violation, margins=m) is None
    return m


def test_the_default_plans_read_well_inside_the_tolerances(plans, default_plan):
    for d in plans.values():
        assert from_json_dict(json.loads(json.dumps(d))).ok
    m = _margins(default_plan)
    defects = [v for k, v in m.items() if "defect" in k or k in ("contact", "contact_force", "sub-point on element")]
    assert max(defects) < 0.01, m


@pytest.mark.slow
@pytest.mark.parametrize("case", list(VARIED))
def test_varied_plans_read_back(case, monkeypatch):
    monkeypatch.setenv("GRASPGAIT_COMPILE", "0")  # new structures: no compile (the same plans)
    task, options, switches = VARIED[case]
    p = plan(task, options, switches=switches)
    assert p.ok, p.message
    m = _margins(p)
    assert max(v for k, v in m.items() if k != "cone") < 0.01, m
