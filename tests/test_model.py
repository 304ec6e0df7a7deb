"""The generated MuJoCo model: compiles cleanly, named, matches the Task and the simulator settings,
its four force motors by name, and it agrees with the planner's dynamics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from graspgait.models import mjcf
from graspgait.models.sim_settings import SimSettings
from graspgait.models.state import CONE_AXIS_RAD, FINGER, FINGERS, PHI, PHI_DOT, STATE_NAMES
from graspgait.models.task import Task
from graspgait.models.dynamics import finger_disk_rhs

OTHER_TASK = Task(disk_radius_m=0.5, disk_inertia_kgm2=0.3, finger_mass_kg=(2.0, 3.0), tip_radius_m=0.02,
                  friction_coefficient=0.7)

# Both MuJoCo (free finger: qacc = u/m) and the planner evaluate Newton's law exactly; they differ only by
# round-off and by the polar<->cartesian conversion.
FREE_ATOL = 1e-10  # m/s², rad/s²
# In contact MuJoCo applies the force at the middle of the penetration, R - depth/2 from the axis, the
# planner at the rim R: a relative torque-arm difference depth/(2R) (~1e-6 at the depths used), plus the
# solver's tolerance on the contact force.
CONTACT_RTOL = 1e-5


def _names(model, objtype, n):
    return [mujoco.mj_id2name(model, objtype, i) for i in range(n)]


@pytest.mark.parametrize("task", [Task(), OTHER_TASK], ids=["default", "other"])
def test_model_compiles_and_steps_without_warnings(task):
    model = mjcf.compile_model(task)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(200):
        data.ctrl[:] = mjcf.control_matrix(model, rng.normal(0, 1, (1, 4)))[0]
        mujoco.mj_step(model, data)
    assert np.all(data.warning.number == 0), data.warning.number
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))


def test_every_element_is_named():
    model = mjcf.compile_model(Task())
    O = mujoco.mjtObj
    groups = {"body": (O.mjOBJ_BODY, model.nbody), "joint": (O.mjOBJ_JOINT, model.njnt),
              "geom": (O.mjOBJ_GEOM, model.ngeom), "site": (O.mjOBJ_SITE, model.nsite),
              "actuator": (O.mjOBJ_ACTUATOR, model.nu), "sensor": (O.mjOBJ_SENSOR, model.nsensor),
              "pair": (O.mjOBJ_PAIR, model.npair)}
    for what, (objtype, n) in groups.items():
        names = _names(model, objtype, n)
        if what == "body":
            names = names[1:]  # the world body
        assert n > 0 and all(names), f"unnamed {what}: {names}"
    assert _names(model, O.mjOBJ_JOINT, model.njnt) == list(mjcf.JOINT_NAMES)
    assert _names(model, O.mjOBJ_ACTUATOR, model.nu) == list(mjcf.ACTUATOR_NAMES)
    for name in ("disk", "finger1", "finger2"):
        model.body(name)
    for name in ("disk", "finger1_tip", "finger2_tip"):
        model.geom(name)


def test_checked_in_xml_is_generated():
    assert mjcf.XML_PATH.read_text() == mjcf.model_xml(Task()), "run `python -m graspgait.models.mjcf`"
    assert mjcf.SCENE_PATH.read_text() == mjcf.scene_xml(), "run `python -m graspgait.models.mjcf`"
    scene = mujoco.MjModel.from_xml_path(str(mjcf.SCENE_PATH))
    assert scene.nbody == mjcf.compile_model(Task()).nbody
    text = mjcf.XML_PATH.read_text()
    assert "<!--" in text and "solref" in text and "GENERATED" in text


@pytest.mark.parametrize("task", [Task(), OTHER_TASK], ids=["default", "other"])
def test_physical_constants_come_from_the_task(task):
    model = mjcf.compile_model(task)
    assert model.body("disk").inertia[2] == pytest.approx(task.disk_inertia_kgm2, rel=1e-12)
    assert model.body("finger1").mass[0] == pytest.approx(task.finger_mass_kg[0], rel=1e-12)
    assert model.body("finger2").mass[0] == pytest.approx(task.finger_mass_kg[1], rel=1e-12)
    assert model.geom("disk").size[0] == pytest.approx(task.disk_radius_m, rel=1e-12)
    for g in ("finger1_tip", "finger2_tip"):
        assert model.geom(g).size[0] == pytest.approx(task.tip_radius_m, rel=1e-12)
    for p in range(model.npair):
        assert model.pair_friction[p][:2] == pytest.approx([task.friction_coefficient] * 2, rel=1e-12)
        assert model.pair_dim[p] == 3
    assert np.allclose(model.opt.gravity, 0)
    assert model.opt.timestep == mjcf.SimSettings().timestep_s == mjcf.TIMESTEP_S
    # qpos0 is the grasp: slide qpos = world xy of the tip centres
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.body("finger1").xpos[:2] == pytest.approx([task.contact_radius_m, 0], abs=1e-12)
    assert data.body("finger2").xpos[:2] == pytest.approx([-task.contact_radius_m, 0], abs=1e-12)
    data.qpos[1:3] = [0.3, -0.7]
    mujoco.mj_forward(model, data)
    assert data.body("finger1").xpos[:2] == pytest.approx([0.3, -0.7], abs=1e-12)


def test_tip_radius_zero_is_refused():
    with pytest.raises(ValueError, match="sphere"):
        mjcf.compile_model(Task(tip_radius_m=0.0))


def test_sim_settings_build_the_model_and_refuse_nonsense():
    st = SimSettings(timestep_s=0.001, contact_timeconst_s=0.002, contact_dampratio=1.0)
    model = mjcf.compile_model(Task(), st)
    assert model.opt.timestep == 0.001
    assert list(model.pair_solref[0]) == [0.002, 1.0]
    assert SimSettings(contact_timeconst_s=1e-4).effective_contact_timeconst_s == 2e-4  # MuJoCo's floor
    assert SimSettings.from_dict(st.to_dict()) == st
    for bad in ({"timestep_s": 0.0}, {"contact_dampratio": -1.0}, {"cone": "round"}):
        with pytest.raises(ValueError, match=list(bad)[0]):
            SimSettings(**bad)


def test_the_model_has_only_the_four_force_motors():
    """One force motor per plan input, by name, in input order; nothing else acts on the fingers (a
    tracking replay's controller drives the same motors)."""
    model = mjcf.compile_model(Task())
    assert model.nu == 4 and mjcf.ACTUATOR_NAMES == tuple(mjcf.ACTUATOR_INPUT)
    assert [model.actuator(a).name for a in range(model.nu)] == list(mjcf.ACTUATOR_INPUT)
    assert list(mjcf.ctrl_columns(model, ("u1x", "u1y", "u2x", "u2y"))) == [0, 1, 2, 3]
    u = np.array([[0.1, -0.2, 0.3, 0.4]])
    assert mjcf.control_matrix(model, u).tolist() == u.tolist()


# --- dynamics agreement -------------------------------------------------------------------------------
# These tests derive the Cartesian quantities here, independently of graspgait.models.state.
def _polar_acc_to_cartesian(x, xd, finger):
    f = FINGER[finger]
    r, th, rd, thd = x[f.polar]
    rdd, thdd = xd[f.r_dot], xd[f.theta_dot]
    c, s = math.cos(th), math.sin(th)
    a_r, a_t = rdd - r * thd**2, r * thdd + 2 * rd * thd
    return np.array([a_r * c - a_t * s, a_r * s + a_t * c])


def _dof(model, name):
    return int(model.joint(name).dofadr[0])


def _set_polar(model, data, x):
    data.qpos[model.joint("disk_hinge").qposadr[0]], data.qvel[_dof(model, "disk_hinge")] = x[PHI], x[PHI_DOT]
    for i in FINGERS:
        r, th, rd, thd = x[FINGER[i].polar]
        c, s = math.cos(th), math.sin(th)
        for name, p, v in (("x", r * c, rd * c - r * thd * s), ("y", r * s, rd * s + r * thd * c)):
            data.qpos[model.joint(f"finger{i}_{name}").qposadr[0]] = p
            data.qvel[_dof(model, f"finger{i}_{name}")] = v


def _finger_qacc(model, data, finger):
    return np.array([data.qacc[_dof(model, f"finger{finger}_{a}")] for a in ("x", "y")])


def _ctrl(model, u):
    """ctrl from the plan's u, by actuator name."""
    return mjcf.control_matrix(model, np.asarray(u)[None, :])[0]


@pytest.mark.parametrize("task", [Task(), OTHER_TASK], ids=["default", "other"])
def test_free_fingers_agree_with_planner_dynamics(task):
    model, rng = mjcf.compile_model(task), np.random.default_rng(1)
    data = mujoco.MjData(model)
    for _ in range(20):
        x = np.zeros(len(STATE_NAMES))
        x[PHI], x[PHI_DOT] = rng.uniform(-1, 1, 2)
        for i in FINGERS:
            f = FINGER[i]
            x[f.r] = task.contact_radius_m + rng.uniform(0.01, 0.5)
            x[f.theta] = CONE_AXIS_RAD[i] + rng.uniform(-0.3, 0.3)
            x[f.r_dot], x[f.theta_dot] = rng.normal(size=2)
        u = rng.normal(0, 2, 4)
        _set_polar(model, data, x)
        data.ctrl[:] = _ctrl(model, u)
        mujoco.mj_forward(model, data)
        assert data.ncon == 0
        xd = np.asarray(finger_disk_rhs(task, x, u, np.zeros(4))).ravel()
        assert data.qacc[_dof(model, "disk_hinge")] == pytest.approx(xd[PHI_DOT], abs=FREE_ATOL)
        for i in FINGERS:
            assert _finger_qacc(model, data, i) == pytest.approx(_polar_acc_to_cartesian(x, xd, i), abs=FREE_ATOL)


@pytest.mark.parametrize("finger", [1, 2])
def test_sticking_contact_agrees_with_planner_dynamics(finger):
    """With MuJoCo's own contact force as F, the planner's eqs. 17-18 give MuJoCo's accelerations."""
    task = OTHER_TASK
    model, rng = mjcf.compile_model(task), np.random.default_rng(2)
    data = mujoco.MjData(model)
    lay = mjcf.contact_sensor_layout()
    sensor = model.sensor(f"finger{finger}_contact")
    sl = slice(sensor.adr[0], sensor.adr[0] + sensor.dim[0])
    f = FINGER[finger]
    for _ in range(20):
        phi_dot = rng.uniform(-0.5, 0.5)
        x = np.zeros(len(STATE_NAMES))
        x[PHI], x[PHI_DOT] = rng.uniform(-1, 1), phi_dot
        for j in FINGERS:
            x[FINGER[j].r] = task.contact_radius_m + 0.3
            x[FINGER[j].theta] = CONE_AXIS_RAD[j] + rng.uniform(-0.3, 0.3)
        x[f.r] = task.contact_radius_m - rng.uniform(1e-7, 1e-6)  # pressed in
        x[f.theta_dot] = task.disk_radius_m * phi_dot / x[f.r]  # sticking: r θ̇ = R φ̇
        th = x[f.theta]
        u = rng.normal(0, 1, 4)
        u[f.u] += -2.0 * np.array([math.cos(th), math.sin(th)])  # push onto the disk
        _set_polar(model, data, x)
        data.ctrl[:] = _ctrl(model, u)
        mujoco.mj_forward(model, data)
        block = data.sensordata[sl]
        assert block[lay["found"]][0] == 1 and block[lay["dist"]][0] < 0
        n, t1 = block[lay["normal"]], block[lay["tangent"]]
        fc = block[lay["force"]]
        Fw = fc[0] * n + fc[1] * t1 + fc[2] * np.cross(n, t1)  # force of the finger on the disk, world
        F = np.zeros(4)
        F[f.f] = Fw[:2]
        assert -(F[f.fx] * math.cos(th) + F[f.fy] * math.sin(th)) > 0  # it pushes
        xd = np.asarray(finger_disk_rhs(task, x, u, F)).ravel()
        scale = np.abs(u).max() + 1.0
        assert data.qacc[_dof(model, "disk_hinge")] == pytest.approx(
            xd[PHI_DOT], rel=CONTACT_RTOL, abs=CONTACT_RTOL * scale / task.disk_inertia_kgm2)
        a = _polar_acc_to_cartesian(x, xd, finger) * task.finger_mass_kg[finger - 1]
        assert _finger_qacc(model, data, finger) * task.finger_mass_kg[finger - 1] == pytest.approx(
            a, abs=CONTACT_RTOL * scale)
