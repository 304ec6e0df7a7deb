"""What users see: the MuJoCo scene (visual only, framed, 1080p offscreen), the palette, the video."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from graspgait.models import geometry, mjcf, palette
from graspgait.models.state import FINGERS
from graspgait.models.task import Task
from graspgait.validate import video
from graspgait.validate.metrics import compute_report
from synthetic import synthetic_plan, synthetic_replay

TASKS = [Task(), Task(workspace_half_angle_rad=math.radians(25), disk_radius_m=0.5, tip_radius_m=0.02,
                      friction_coefficient=0.7, n_switches=1, rotation_rad=math.radians(40))]


def _grasp_state(model, data, task, rng):
    """Both tips pressed 0.1 mm into the rim at random angles inside their cones, random velocities."""
    data.qpos[model.joint("disk_hinge").qposadr[0]] = rng.uniform(-1, 1)
    for i in FINGERS:
        th = (0.0 if i == 1 else math.pi) + rng.uniform(-0.5, 0.5) * task.workspace_half_angle_rad
        r = task.contact_radius_m - 1e-4
        data.qpos[model.joint(f"finger{i}_x").qposadr[0]] = r * math.cos(th)
        data.qpos[model.joint(f"finger{i}_y").qposadr[0]] = r * math.sin(th)
    data.qvel[:] = rng.normal(0, 0.05, model.nv)


@pytest.mark.parametrize("task", TASKS, ids=["default", "other"])
def test_scene_visuals_do_not_change_the_physics(task):
    """The viewer scene (cones, floor, lights, cameras) is visual only: stepping it gives the model's
    qacc and contact forces exactly (same floating-point operations: bitwise equal)."""
    model, scene = mjcf.compile_model(task), mjcf.compile_scene(task)
    assert scene.nbody == model.nbody and scene.nq == model.nq and scene.nu == model.nu
    assert scene.ngeom > model.ngeom  # the cones and the floor are there
    for g in range(model.ngeom, scene.ngeom):
        assert scene.geom_contype[g] == 0 and scene.geom_conaffinity[g] == 0
    np.testing.assert_array_equal(scene.body_mass, model.body_mass)
    np.testing.assert_array_equal(scene.body_inertia, model.body_inertia)
    rng = np.random.default_rng(3)
    dm, ds = mujoco.MjData(model), mujoco.MjData(scene)
    _grasp_state(model, dm, task, rng)
    ds.qpos[:], ds.qvel[:] = dm.qpos, dm.qvel
    touching = 0
    for _ in range(200):  # each tip pushed toward the axis (so it keeps touching), plus noise
        ctrl = rng.normal(0, 0.3, model.nu)
        for i in FINGERS:
            xy = np.array([dm.qpos[model.joint(f"finger{i}_{a}").qposadr[0]] for a in "xy"])
            push = -1.0 * xy / np.linalg.norm(xy)
            for a, val in zip("xy", push):
                ctrl[model.actuator(f"finger{i}_{a}_act").id] += val
        dm.ctrl[:], ds.ctrl[:] = ctrl, ctrl
        mujoco.mj_step(model, dm)
        mujoco.mj_step(scene, ds)
        np.testing.assert_array_equal(ds.qacc, dm.qacc)
        assert ds.ncon == dm.ncon
        np.testing.assert_array_equal(ds.efc_force, dm.efc_force)
        touching += dm.ncon
    assert touching > 0  # the comparison covered contacts


# The content must sit inside the picture with this margin (fraction of the half-width/height).
FRAME_MARGIN = 0.02


@pytest.mark.parametrize("task", TASKS, ids=["default", "other"])
@pytest.mark.parametrize("aspect", [16 / 9, 4 / 3])
@pytest.mark.parametrize("camera", ["free", "overview"])
def test_cameras_frame_disk_fingers_and_cones(task, aspect, camera):
    """Every rim point, cone corner and tip position projects inside the default free camera's and the
    fixed overview camera's picture, and the content fills a good part of it."""
    scene = mjcf.compile_scene(task)
    data = mujoco.MjData(scene)
    mujoco.mj_forward(scene, data)
    scn = mujoco.MjvScene(scene, maxgeom=1000)
    cam = mujoco.MjvCamera()
    if camera == "free":
        mujoco.mjv_defaultFreeCamera(scene, cam)
    else:
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, scene.camera("overview").id
    mujoco.mjv_updateScene(scene, data, mujoco.MjvOption(), None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
    gl = scn.camera[0]
    pos, fwd, up = np.array(gl.pos), np.array(gl.forward), np.array(gl.up)
    right = np.cross(fwd, up)
    half_h = (gl.frustum_top - gl.frustum_bottom) / 2 / gl.frustum_near
    half_w = half_h * aspect
    pts = [geometry.rim_xy(task.disk_radius_m)]
    pts += [geometry.cone_outline_xy(task, i) for i in FINGERS]
    pts.append(geometry.rim_xy(task.contact_radius_m + task.clearance_m, 24))  # where the tips go
    xyz = np.column_stack([np.vstack(pts), np.zeros(sum(len(p) for p in pts))])
    rel = xyz - pos
    depth = rel @ fwd
    u, v = (rel @ right) / depth / half_w, (rel @ up) / depth / half_h
    assert np.all(depth > 0)
    assert np.abs(u).max() <= 1 - FRAME_MARGIN and np.abs(v).max() <= 1 - FRAME_MARGIN
    assert max(np.abs(u).max(), np.abs(v).max()) > 0.5  # not a speck in the middle


def test_offscreen_buffer_holds_1080p():
    scene = mjcf.compile_scene(Task())
    assert (scene.vis.global_.offwidth, scene.vis.global_.offheight) == (1920, 1080)
    backend = video.gl_backend()
    code = ("import mujoco, sys; from graspgait.models import mjcf; m = mjcf.compile_scene(); "
            "r = mujoco.Renderer(m, 1080, 1920); d = mujoco.MjData(m); mujoco.mj_forward(m, d); "
            "r.update_scene(d); img = r.render(); assert img.shape == (1080, 1920, 3) and img.std() > 5")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, MUJOCO_GL=backend),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def _lab(rgb):
    c = np.asarray(rgb, float)
    c = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = c @ np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]).T
    xyz /= [0.95047, 1.0, 1.08883]
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def _cvd(rgb, kind):
    """Simulated dichromat view (Machado et al. 2009, severity 1) of an sRGB colour."""
    m = {"protan": [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216], [-0.003882, -0.048116, 1.051998]],
         "deutan": [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]]}
    return np.clip(np.asarray(m[kind]) @ np.asarray(rgb[:3], float), 0, 1)


# CIE76 colour difference of about 20 or more reads as "different colours" at a glance (2.3 is just noticeable).
AT_A_GLANCE_DELTA_E = 20.0


@pytest.mark.parametrize("vision", ["normal", "protan", "deutan"])
def test_palette_fingers_differ_from_each_other_and_the_disk(vision):
    see = (lambda c: np.asarray(c[:3])) if vision == "normal" else (lambda c: _cvd(c, vision))
    f1, f2, disk = (_lab(see(c)) for c in (palette.FINGER[1], palette.FINGER[2], palette.DISK))
    for a, b, what in ((f1, f2, "finger 1 / finger 2"), (f1, disk, "finger 1 / disk"), (f2, disk, "finger 2 / disk")):
        assert np.linalg.norm(a - b) >= AT_A_GLANCE_DELTA_E, (vision, what, np.linalg.norm(a - b))


def test_palette_is_the_one_in_the_model():
    m = mjcf.compile_model(Task())
    for i in FINGERS:
        np.testing.assert_allclose(m.geom_rgba[m.geom(f"finger{i}_tip").id], palette.FINGER[i], atol=1e-4)
    np.testing.assert_allclose(m.geom_rgba[m.geom("disk").id], palette.DISK, atol=1e-4)


# A video runs from 0 to the replay's end: its duration is that to within one frame (plus the
# container's rounding of the last frame's length, well under a frame).
@pytest.mark.slow
def test_video_duration_and_rate(tmp_path):
    import imageio_ffmpeg

    task = Task(duration_s=1.0)  # 30 frames: rendering each one in software is most of the test's time
    plan = synthetic_plan(task, knots_per_phase=11, switch_times=(0.32, 0.7))
    rep = synthetic_replay(plan)
    report = compute_report(plan, rep)
    calls = []
    path = video.write_video(report, tmp_path / "replay.mp4", width=320, height=180,
                             progress=lambda k, n: calls.append((k, n)))
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    n_frames = sum(1 for _ in reader)
    fps = meta["fps"]
    assert fps >= 30
    assert meta["size"] == (320, 180)
    assert n_frames == video.frame_times(rep.t[-1], video.DEFAULT_FPS).size
    assert abs(meta["duration"] - rep.t[-1]) <= 1.5 / fps, meta["duration"]
    assert calls[-1] == (n_frames, n_frames) and len(calls) == n_frames
    assert not list(tmp_path.glob(".*.tmp"))


def test_video_without_gl_backend_exits_2_with_one_line(tmp_path):
    """No usable EGL (its vendor library hidden) and MUJOCO_GL=egl: `graspgait run --video` refuses at
    once with exit 2, one line saying what to install, and writes nothing."""
    out = tmp_path / "out"
    env = dict(os.environ, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent.json",
               __EGL_VENDOR_LIBRARY_DIRS="/nonexistent")
    video._backend_cache.clear()
    r = subprocess.run([sys.executable, "-m", "graspgait.pipeline.cli", "run", "--video", "--out", str(out)],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --video needs OpenGL") and "apt-get install" in lines[0]
    assert not out.exists()
