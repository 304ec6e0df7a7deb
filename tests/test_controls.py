"""The replay recipe (`Plan.controls`, `graspgait controls`): a plan executed in a simulator graspgait did
not build, from the written file alone; the recipe is what graspgait's own replay applies; the file
formats agree with each other and refuse what they cannot be. And the simulator settings a plan meets:
point fingers on sphere tips of a given radius, each friction cone with its own impratio."""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from graspgait.models.sim_settings import CONE_IMPRATIO, PYRAMIDAL_IMPRATIO, SimSettings
from graspgait.models.state import R_COLS
from graspgait.planner.controls import ACTUATOR_NAMES, sphere_tip_plan
from graspgait.planner.planfile import save_plan
from graspgait.validate.metrics import planned_events
from graspgait.validate.replay import ReplayInputError, replay

GRASPGAIT = Path(sys.executable).with_name("graspgait")
OWN_TIMESTEP_S = 0.001
LANDING_TOLERANCE_S = 0.010
"""Each observed make/break within 10 ms (ten of the user's steps) of its planned switch: what a plan's
open-loop execution is judged on, tight enough that a landing missing the recipe's lift-off step or
step averages (off by about 100 ms in such a model) fails."""
FINAL_ANGLE_TOLERANCE_DEG = 0.05
"""The disk's final angle within 0.05° of the plan's, the replay's own threshold (report.json)."""


def _own_mjcf(R: float, rho: float, inertia: float, mass: tuple[float, float], mu: float) -> str:
    """A user's own model of the task, written from the task's numbers only: Euler, a 1 ms step, soft
    critically damped contact, pyramidal cone, impratio 1; finger bodies at the origin so each slide's
    qpos is its tip's world coordinate."""
    fingers = "".join(f"""
    <body name="finger{i}">
      <joint name="finger{i}_x" type="slide" axis="1 0 0"/><joint name="finger{i}_y" type="slide" axis="0 1 0"/>
      <geom name="tip{i}" type="sphere" size="{rho}" mass="{mass[i - 1]}" contype="0" conaffinity="0"/>
    </body>""" for i in (1, 2))
    pairs = "".join(f'<pair geom1="tip{i}" geom2="disk" condim="3" friction="{mu} {mu} 0 0 0" solref="0.002 1"/>'
                    for i in (1, 2))
    motors = "".join(f'<motor name="finger{i}_{a}_act" joint="finger{i}_{a}"/>' for i in (1, 2) for a in "xy")
    return f"""<mujoco>
  <option timestep="{OWN_TIMESTEP_S}" integrator="Euler" cone="pyramidal" impratio="1" gravity="0 0 0"/>
  <worldbody>
    <body name="disk">
      <joint name="disk_hinge" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="{inertia / 2} {inertia / 2} {inertia}"/>
      <geom name="disk" type="cylinder" size="{R} {2 * rho}" contype="0" conaffinity="0"/>
    </body>{fingers}
  </worldbody>
  <contact>{pairs}</contact>
  <actuator>{motors}</actuator>
</mujoco>"""


def _read_csv(path: Path) -> tuple[dict, list[str], np.ndarray]:
    """(metadata {key: {name: text}}, column names, rows) of a controls CSV, with the csv module only."""
    meta, body = {}, []
    for line in path.read_text().splitlines():
        if line.startswith("# "):
            key, *pairs = line[2:].split()
            meta[key] = dict(p.split("=", 1) for p in pairs)
        else:
            body.append(line)
    rows = list(csv.reader(body))
    return meta, rows[0], np.array(rows[1:], float)


@pytest.fixture(scope="module")
def plan_file(default_plan, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("controls") / "plan.json"
    save_plan(default_plan, path)
    return path


def test_own_simulator_executes_the_plan_from_the_file_alone(default_plan, plan_file, tmp_path):
    out = tmp_path / "controls.csv"
    subprocess.run([str(GRASPGAIT), "controls", str(plan_file), "--timestep", str(OWN_TIMESTEP_S), "--out", str(out),
                    "--contact-timeconst", "0.002", "--contact-dampratio", "1"], check=True, capture_output=True,
                   timeout=300)
    meta, names, rows = _read_csv(out)
    task = default_plan.task
    model = mujoco.MjModel.from_xml_string(_own_mjcf(task.disk_radius_m, task.tip_radius_m, task.disk_inertia_kgm2,
                                                     task.finger_mass_kg, task.friction_coefficient))
    data = mujoco.MjData(model)
    for joint, q in meta["initial_qpos"].items():
        data.qpos[model.joint(joint).qposadr[0]] = float(q)
        data.qvel[model.joint(joint).dofadr[0]] = float(meta["initial_qvel"][joint])
    cols = [names.index(model.actuator(a).name) for a in range(model.nu)]
    tip = {model.geom(f"tip{i}").id: i for i in (1, 2)}
    disk = model.geom("disk").id
    t = rows[:, 0]
    assert float(meta["recipe"]["timestep_s"]) == OWN_TIMESTEP_S
    touching_before = {1, 2}  # the plan's grasp before t = 0: both fingers on the rim
    events, phi_end = [], None
    for k in range(len(t)):
        mujoco.mj_forward(model, data)  # the contacts of the state at t_k (sample k)
        touching = {tip[g] for c in data.contact[:data.ncon] if c.dist < 0 and disk in (c.geom1, c.geom2)
                    for g in (c.geom1, c.geom2) if g in tip}
        events += [(float(t[k]), i, "make" if i in touching else "break") for i in (1, 2)
                   if (i in touching) != (i in touching_before)]
        touching_before = touching
        if math.isclose(t[k], task.duration_s, abs_tol=OWN_TIMESTEP_S / 2):
            phi_end = float(data.qpos[model.joint("disk_hinge").qposadr[0]])
        data.ctrl[:] = rows[k, cols]
        mujoco.mj_step(model, data)
    planned = sorted(((e.time_s, e.finger, e.kind) for e in planned_events(default_plan)), key=lambda e: e[1:])
    observed = sorted(events, key=lambda e: e[1:])  # per finger and kind, in time order
    assert [e[1:] for e in observed] == [e[1:] for e in planned], observed  # no spurious or missing event
    for (t_obs, f, kind), (t_plan, _, _) in zip(observed, planned):
        assert abs(t_obs - t_plan) <= LANDING_TOLERANCE_S, (f, kind, t_obs, t_plan)
    assert math.degrees(abs(phi_end - default_plan.x[-1, 0])) <= FINAL_ANGLE_TOLERANCE_DEG


def test_recipe_is_what_the_replay_applies(small_plan):
    dt = 0.001
    c = small_plan.controls(dt)
    rep = replay(small_plan, settings=SimSettings(timestep_s=dt))
    n = len(rep.t)
    assert np.array_equal(c.inputs[:n], rep.u)  # the same numbers, not close ones
    assert np.array_equal(c.time_s[:n], rep.t)
    # the recipe's initial state is where the replay started (the sensors' first row)
    for j, name in enumerate(("finger1_x", "finger1_y", "finger2_x", "finger2_y")):
        assert c.initial(name)[0] == rep.finger_pos_sim[0, j // 2, j % 2]
    pushing = c.initial_penetration_m > 0
    assert pushing.sum() == 1  # only the finger that holds the disk at t = 0 starts pressed in
    assert np.all(rep.penetration_m[0][pushing] > 0)


def test_liftoff_steps_hold_each_planned_liftoff(small_plan):
    dt = 0.001
    c = small_plan.controls(dt)
    lift = np.flatnonzero(c.liftoff_finger)
    assert len(lift) == len(small_plan.switch_times)
    for k, ts in zip(lift, small_plan.switch_times):
        assert c.time_s[k] < ts < c.time_s[k] + dt


def test_csv_and_npz_hold_the_same_recipe(small_plan, tmp_path):
    save_plan(small_plan, tmp_path / "plan.json")
    for name in ("c.csv", "c.npz"):
        subprocess.run([str(GRASPGAIT), "controls", str(tmp_path / "plan.json"), "--timestep", "0.001", "--out",
                        str(tmp_path / name)], check=True, capture_output=True, timeout=300)
    meta, names, rows = _read_csv(tmp_path / "c.csv")
    with np.load(tmp_path / "c.npz", allow_pickle=False) as z:
        assert tuple(z["actuator_names"]) == ACTUATOR_NAMES == tuple(names[1:5])
        assert np.array_equal(z["time_s"], rows[:, 0])
        assert np.array_equal(z["inputs"], rows[:, 1:5])  # the CSV's text reads back to the same doubles
        assert np.array_equal(z["liftoff_finger"], rows[:, 5])
        for j, joint in enumerate(z["joint_names"]):
            assert z["initial_qpos"][j] == float(meta["initial_qpos"][str(joint)])
    # the same inputs give the same bytes
    first = (tmp_path / "c.npz").read_bytes()
    subprocess.run([str(GRASPGAIT), "controls", str(tmp_path / "plan.json"), "--timestep", "0.001", "--out",
                    str(tmp_path / "c.npz")], check=True, capture_output=True, timeout=300)
    assert (tmp_path / "c.npz").read_bytes() == first


@pytest.mark.parametrize("args, words", [
    (["--timestep", "0.001", "--out", "c.txt"], ".csv or .npz"),
    (["--timestep", "0.0003", "--out", "c.csv"], "whole number"),
])
def test_controls_refuses_bad_input_in_one_line(small_plan, tmp_path, args, words):
    save_plan(small_plan, tmp_path / "plan.json")
    r = subprocess.run([str(GRASPGAIT), "controls", "plan.json", *args], cwd=tmp_path, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and words in r.stderr
    assert not (tmp_path / args[-1]).exists()


def test_point_finger_plan_replays_on_sphere_tips_of_the_given_radius(small_plan):
    rho = small_plan.task.tip_radius_m
    x = np.array(small_plan.x)
    x[:, R_COLS] -= rho  # the same motion planned for point fingers: touching at r = R
    point = dataclasses.replace(small_plan, task=small_plan.task.replace(tip_radius_m=0.0), x=x)
    assert sphere_tip_plan(point, SimSettings()) is point  # no radius given: the replay refuses it (below)
    back = sphere_tip_plan(point, SimSettings(point_tip_radius_m=rho))
    assert back.task == small_plan.task and np.array_equal(back.x, small_plan.x)
    assert sphere_tip_plan(small_plan, SimSettings(point_tip_radius_m=0.001)) is small_plan  # real tips stay
    with pytest.raises(ReplayInputError, match="--tip-radius"):
        replay(point)
    assert SimSettings(point_tip_radius_m=rho).to_dict()["point_tip_radius_m"] == rho  # recorded in report.json
    assert "point_tip_radius_m" not in SimSettings().to_dict()


def test_each_cone_gets_its_own_impratio():
    assert SimSettings().impratio == CONE_IMPRATIO["elliptic"] > 1  # friction stiffer than the normal: no creep
    assert SimSettings(cone="pyramidal").impratio == PYRAMIDAL_IMPRATIO == 1.0
    assert SimSettings().replace(cone="pyramidal").impratio == PYRAMIDAL_IMPRATIO
    assert SimSettings(impratio=3.0).replace(cone="elliptic").impratio == 3.0  # a given ratio is kept
    with pytest.raises(ValueError, match="impratio=10.*pyramidal"):
        SimSettings(cone="pyramidal", impratio=10.0)
