"""replay.mp4: an offscreen MuJoCo render of a replay, with the plan's ghost and the contact events.

Each frame shows the task's viewer scene (models/mjcf.py `scene_xml`: disk, fingers, workspace cones,
from the default free camera) in the replayed state at that time, plus geoms added to the rendered
scene only (never to the model): translucent spheres at the planned tip positions and a translucent
planned rotation mark (the plan's ghost), and an expanding ring round a tip for each observed contact
event (green when the finger lands, grey when it lifts off). A caption gives the time, the planned
mode and φ against the plan. Frames are encoded by imageio-ffmpeg's ffmpeg (H.264, yuv420p).

Rendering needs an OpenGL context without a display: EGL, else OSMesa, each tried in a child process
first (a failed attempt cannot be undone in the process that made it); MUJOCO_GL=egl|osmesa picks one.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from graspgait.models import geometry, mjcf, palette
from graspgait.models.files import atomic_path
from graspgait.models.state import FINGERS, PHI
from graspgait.validate import scene
from graspgait.validate.metrics import Report

GL_BACKENDS = ("egl", "osmesa")
DEFAULT_FPS = 30
DEFAULT_SIZE = (1280, 720)
EVENT_RING_S = 0.5
"""How long the ring that marks a contact event stays on screen (it grows and fades), s."""
EVENT_CAPTION_S = 1.2
"""How long a contact event's caption stays, s."""
_RING_SEGMENTS = 24
_EXTRA_GEOMS = 2 + 1 + 8 * _RING_SEGMENTS  # ghost tips, ghost mark, rings of up to 8 recent events

INSTALL_GL = ("install EGL or OSMesa (Debian/Ubuntu: apt-get install libegl1 libgl1, or libosmesa6), "
              "or leave out --video")
INSTALL_FFMPEG = "install the video extra: pip install 'graspgait[video]' (imageio-ffmpeg), or leave out --video"


class VideoError(RuntimeError):
    """The video cannot be made here (no OpenGL backend, no encoder); the message says what to install."""


_PROBE = """
import os, sys
b = sys.argv[1]
os.environ["MUJOCO_GL"] = b
os.environ.setdefault("PYOPENGL_PLATFORM", b)
import mujoco
ctx = __import__("mujoco." + b, fromlist=["GLContext"]).GLContext(64, 64)
ctx.make_current()
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
con.free()
ctx.free()
"""

_backend_cache: dict[tuple, str | None] = {}


def gl_backend() -> str:
    """The OpenGL backend offscreen rendering works with here ("egl" or "osmesa").

    MUJOCO_GL=egl or osmesa is tried alone; otherwise EGL, then OSMesa. Each is tried in a child process.

    Raises:
        VideoError: none works (the message says what to install).
    """
    wanted = os.environ.get("MUJOCO_GL", "").strip().lower()
    if wanted and wanted not in GL_BACKENDS:
        raise VideoError(f"--video renders offscreen with EGL or OSMesa, not MUJOCO_GL={wanted}: unset MUJOCO_GL "
                         f"or set it to egl or osmesa")
    candidates = (wanted,) if wanted else GL_BACKENDS
    key = (candidates, os.environ.get("PYOPENGL_PLATFORM"))
    if key not in _backend_cache:
        found = None
        for b in candidates:
            if b not in GL_BACKENDS:
                continue
            env = dict(os.environ, MUJOCO_GL=b)
            try:
                r = subprocess.run([sys.executable, "-c", _PROBE, b], env=env, capture_output=True, timeout=60)
            except (OSError, subprocess.TimeoutExpired):
                continue
            if r.returncode == 0:
                found = b
                break
        _backend_cache[key] = found
    found = _backend_cache[key]
    if found is None:
        tried = f"{wanted.upper() if wanted == 'egl' else 'OSMesa'} (MUJOCO_GL={wanted}) does" if wanted \
            else "neither EGL nor OSMesa does"
        raise VideoError(f"--video needs OpenGL for offscreen rendering and {tried} not work here: {INSTALL_GL}")
    return found


def ffmpeg_exe() -> str:
    """The ffmpeg binary of imageio-ffmpeg. Raises VideoError if it is not installed."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise VideoError(f"--video needs an encoder: {INSTALL_FFMPEG}") from None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as e:
        raise VideoError(f"--video needs an encoder ({e}): {INSTALL_FFMPEG}") from None


def check_video_possible() -> str:
    """Check, before any work, that a video can be made here; return the GL backend. Raises VideoError."""
    ffmpeg_exe()
    return gl_backend()


def _gl_context(backend: str, width: int, height: int):
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    if os.environ["PYOPENGL_PLATFORM"] != backend:
        raise VideoError(f"PYOPENGL_PLATFORM={os.environ['PYOPENGL_PLATFORM']} conflicts with the {backend} "
                         f"backend: unset it, or set MUJOCO_GL to match")
    if backend == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    ctx = GLContext(width, height)
    ctx.make_current()
    return ctx


def frame_times(duration_s: float, fps: float) -> np.ndarray:
    """Frame times 0, 1/fps, ... up to `duration_s` (s)."""
    return np.arange(int(math.floor(duration_s * fps + 1e-9)) + 1) / fps


def _font(size: int):
    """DejaVu Sans from matplotlib's own fonts (it has φ and θ), else Pillow's default."""
    from PIL import ImageFont

    try:
        import matplotlib

        return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"), size)
    except (ImportError, OSError):
        return ImageFont.load_default()


def write_video(report: Report, path: str | os.PathLike, *, width: int = DEFAULT_SIZE[0],
                height: int = DEFAULT_SIZE[1], fps: float = DEFAULT_FPS,
                progress: Callable[[int, int], None] | None = None) -> Path:
    """Render the replay of `report` to an H.264 MP4 at `path` (written atomically).

    The video runs from 0 to the last sample of the replay's time series (the plan's duration) at
    `fps` frames per second.

    Args:
        report: the Report of a replay (carries plan and replay).
        path: output .mp4.
        width, height: frame size in pixels (at most the scene's offscreen buffer, 1920 × 1080; even).
        fps: frames per second.
        progress: called with (frames done, frames in all) after each frame.

    Raises:
        VideoError: no OpenGL backend or no encoder here (the message says what to install), or a size
            the offscreen buffer cannot hold.
    """
    import mujoco
    from PIL import Image, ImageDraw

    if width > mjcf.SCENE_FRAME_WIDTH_PX or height > mjcf.SCENE_FRAME_HEIGHT_PX or width % 2 or height % 2:
        raise VideoError(f"video size {width}x{height}: width and height must be even and at most "
                         f"{mjcf.SCENE_FRAME_WIDTH_PX}x{mjcf.SCENE_FRAME_HEIGHT_PX} (the scene's offscreen buffer)")
    exe = ffmpeg_exe()
    backend = gl_backend()
    import imageio_ffmpeg  # noqa: F401  (ffmpeg_exe checked it is there)

    plan, rep = report.plan, report.replay
    task = plan.task
    R = task.disk_radius_m
    model = mjcf.compile_scene(task)
    data = mujoco.MjData(model)
    qadr = {n: model.joint(n).qposadr[0] for n in mjcf.JOINT_NAMES}
    times = frame_times(float(rep.t[-1]), fps)
    idx = np.clip(np.searchsorted(rep.t, times - 0.5 * rep.timestep_s), 0, rep.t.size - 1)
    events = sorted(rep.contact_events, key=lambda e: e.time_s)
    ghost_r = mjcf.VISUAL_HALO_RADIUS_PER_DISK_RADIUS * R
    mark_half_w = mjcf.VISUAL_SPOKE_HALF_WIDTH_PER_RADIUS * R
    z_top = mjcf.DISK_HALF_HEIGHT_PER_TIP_RADIUS * task.tip_radius_m
    font, small = _font(max(14, height // 28)), _font(max(11, height // 40))

    ctx = _gl_context(backend, width, height)
    try:
        scn = mujoco.MjvScene(model, maxgeom=model.ngeom + _EXTRA_GEOMS)
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        opt = mujoco.MjvOption()
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            scn.flags[flag] = 0  # no light casts a shadow and the floor does not reflect: half the cost
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        viewport = mujoco.MjrRect(0, 0, width, height)
        rgb = np.empty((height, width, 3), np.uint8)
        with atomic_path(path) as tmp:
            writer = _ffmpeg_writer(exe, str(tmp), width, height, fps)
            try:
                for k, (t, i) in enumerate(zip(times, idx)):
                    data.qpos[qadr["disk_hinge"]] = rep.x_sim[i, PHI]
                    for j, f in enumerate(FINGERS):
                        data.qpos[qadr[f"finger{f}_x"]] = rep.finger_pos_sim[i, j, 0]
                        data.qpos[qadr[f"finger{f}_y"]] = rep.finger_pos_sim[i, j, 1]
                    mujoco.mj_kinematics(model, data)
                    mujoco.mj_camlight(model, data)  # the lights' world poses
                    mujoco.mjv_updateScene(model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
                    _add_ghost(scn, rep.finger_pos_plan[i], rep.x_plan[i, PHI], R, ghost_r, mark_half_w, z_top)
                    _add_event_rings(scn, events, t, rep.finger_pos_sim, rep.t, ghost_r, z_top)
                    mujoco.mjr_render(viewport, scn, con)
                    mujoco.mjr_readPixels(rgb, None, viewport, con)
                    img = Image.fromarray(rgb[::-1])
                    _caption(ImageDraw.Draw(img), report, t, i, events, width, height, font, small)
                    writer.send(img.tobytes())
                    if progress is not None:
                        progress(k + 1, times.size)
            finally:
                writer.close()
        con.free()
    finally:
        ctx.free()
    return Path(path)


def _ffmpeg_writer(exe: str, path: str, width: int, height: int, fps: float):
    import imageio_ffmpeg

    os.environ.setdefault("IMAGEIO_FFMPEG_EXE", exe)
    gen = imageio_ffmpeg.write_frames(path, (width, height), fps=fps, codec="libx264", pix_fmt_in="rgb24",
                                      pix_fmt_out="yuv420p", quality=7, macro_block_size=2,
                                      output_params=["-f", "mp4"], ffmpeg_log_level="error")
    gen.send(None)
    return gen


def _geom(scn, gtype, size, pos, mat, rgba) -> bool:
    import mujoco

    if scn.ngeom >= scn.maxgeom:
        return False
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, int(gtype), np.asarray(size, float), np.asarray(pos, float), np.asarray(mat, float),
                        np.asarray(rgba, np.float32))
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scn.ngeom += 1
    return True


def _add_ghost(scn, tips_plan: np.ndarray, phi_plan: float, R: float, ghost_r: float, half_w: float, z_top: float):
    """Translucent spheres at the planned tips and a translucent planned rotation mark."""
    import mujoco

    eye = np.eye(3).ravel()
    for j, f in enumerate(FINGERS):
        _geom(scn, mujoco.mjtGeom.mjGEOM_SPHERE, (ghost_r, 0, 0), (*tips_plan[j], 0.0), eye,
              palette.with_alpha(palette.lighter(palette.FINGER[f], 0.3), palette.GHOST_ALPHA))
    c, s = math.cos(phi_plan), math.sin(phi_plan)
    mat = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).ravel()
    _geom(scn, mujoco.mjtGeom.mjGEOM_BOX, (R / 2, 0.5 * half_w, 0.5 * half_w),
          (c * R / 2, s * R / 2, z_top + 3 * half_w), mat,
          palette.with_alpha(palette.lighter(palette.DISK_MARK, 0.5), 0.6))


def _add_event_rings(scn, events, t: float, tips: np.ndarray, t_rep: np.ndarray, ghost_r: float, z_top: float):
    """A ring that grows and fades round the tip for each contact event in the last EVENT_RING_S."""
    import mujoco

    for ev in events:
        age = t - ev.time_s
        if not 0.0 <= age <= EVENT_RING_S:
            continue
        k = min(int(np.searchsorted(t_rep, ev.time_s)), t_rep.size - 1)
        centre = tips[k, ev.finger - 1]
        grow = age / EVENT_RING_S
        radius = ghost_r * (1.3 + 1.7 * grow)
        colour = palette.CONTACT_FORCE if ev.kind == "make" else palette.NEUTRAL
        rgba = palette.with_alpha(colour, 0.9 * (1.0 - grow) + 0.1)
        pts = geometry.ring_xy(centre, radius, _RING_SEGMENTS)
        for a, b in zip(pts[:-1], pts[1:]):
            p0, p1 = np.array([*a, z_top]), np.array([*b, z_top])
            g_ok = _geom(scn, mujoco.mjtGeom.mjGEOM_CAPSULE, (0, 0, 0), (0, 0, 0), np.eye(3).ravel(), rgba)
            if not g_ok:
                return
            mujoco.mjv_connector(scn.geoms[scn.ngeom - 1], int(mujoco.mjtGeom.mjGEOM_CAPSULE), 0.12 * ghost_r, p0, p1)


def _caption(draw, report: Report, t: float, i: int, events, width: int, height: int, font, small) -> None:
    plan, rep = report.plan, report.replay
    task = plan.task
    T = task.duration_s
    phase = int(rep.mode[i])
    mode = scene.mode_label(task, phase) if t <= T else "after the plan: holding the grasp"
    line = (f"t = {t:5.2f} s   {mode}   φ = {math.degrees(rep.x_sim[i, PHI]):5.1f}° "
            f"(plan {math.degrees(rep.x_plan[i, PHI]):5.1f}°)")
    ink, pad = palette.rgba8(palette.NEUTRAL)[:3], max(8, height // 70)
    draw.text((pad, pad), line, fill=ink, font=font)
    legend = ("solid: MuJoCo replay   translucent: plan   rings: contact made (green) / broken (grey)   "
              f"{'replay PASSED' if report.passed else 'replay FAILED'}")
    draw.text((pad, height - pad - small.size if hasattr(small, 'size') else height - 3 * pad), legend,
              fill=ink, font=small)
    recent = [e for e in events if 0.0 <= t - e.time_s <= EVENT_CAPTION_S]
    y = pad + int(1.6 * (font.size if hasattr(font, "size") else 12))
    for e in recent[-3:]:
        what = "lands on the disk" if e.kind == "make" else "lifts off"
        colour = palette.rgba8(palette.FINGER[e.finger])[:3]
        draw.text((pad, y), f"finger {e.finger} {what} at {e.time_s:.3f} s", fill=colour, font=small)
        y += int(1.4 * (small.size if hasattr(small, "size") else 11))
