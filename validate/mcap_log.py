"""sim.mcap: the replay as an MCAP file that Foxglove shows without configuration and Rerun can open.

Encoding: Protobuf throughout. The scene uses Foxglove's well-known schemas (foxglove.SceneUpdate,
foxglove.FrameTransforms, foxglove.PointCloud, foxglove.Log from foxglove_schemas_protobuf); the
numeric series use small graspgait.* Protobuf messages of named double fields, which Foxglove's Plot
panel plots by field path (e.g. `/sim/state.phi_deg`). Rerun's MCAP importer (0.41 and 0.46) decodes
FrameTransforms (→ Transform3D with named frames), PointCloud (→ Points3D) and Log (→ TextLog) from the
Protobuf encoding but not SceneUpdate, so the scene is written twice: as SceneUpdate primitives for
Foxglove and as coloured point clouds (fingers, disk rim and rotation mark, workspace edges) that both
tools draw.

Topics (t = simulated time since the start of the run; log_time = publish_time = t in ns):

    /plan/state, /sim/state     graspgait.State          LOG_RATE_HZ    φ, θ, r and rates (SI) + degrees + phase
    /tracking_error             graspgait.TrackingError  LOG_RATE_HZ    sim − plan per state, finger position error
    /plan/contact, /sim/contact graspgait.Contact        LOG_RATE_HZ    F1x..F2y, normal, |tangential|, μ·normal, ...
    /input                      graspgait.Input          LOG_RATE_HZ    feedforward forces u1x..u2y
    /feedback                   graspgait.Feedback       LOG_RATE_HZ    feedback forces u1x..u2y, |feedback| and
                                                                        |feedforward| per finger (0 open loop)
    /plan/mode                  graspgait.Mode           at each phase  planned mode ("D1") and label, and at the end
    /tf                         foxglove.FrameTransforms SCENE_RATE_HZ  world→disk (simulated φ), world→disk_plan
    /scene/dynamic              foxglove.SceneUpdate     SCENE_RATE_HZ  fingers (sim, plan ghost), force arrows
    /points/fingers             foxglove.PointCloud      SCENE_RATE_HZ  the four finger tips as points
    /scene/static               foxglove.SceneUpdate     once at t = 0  disk + rotation mark, planned mark, workspace cones
    /points/disk, /points/disk_plan, /points/workspace   once at t = 0  the same as points
    /events                     foxglove.Log             at each event  contact make/break, phase changes, verdict

The numeric topics carry one message per logged sample: every k-th replay sample with
k = round(1 / (rate_hz · timestep_s)) (100 for the 0.1 ms replay at 100 Hz), starting with the first,
the last sample, and each topic's envelope: in every interval of k samples the samples where each of
its fields is least and greatest (`scene.logged_indices`), so no peak between two regular samples is
lost (a feedback spike at a landing lasts a few ms).
Speed: numeric messages are encoded with numpy in one pass (fixed-layout double fields) instead of
building a Protobuf object per message; the scene messages reuse one mutable Protobuf template per
topic; the file is assembled by `validate.mcap_writer`. The output is a standard indexed, chunked,
zstd-compressed MCAP (checked by `rerun mcap check` and read back with `mcap.reader` in the tests),
and byte-identical for identical inputs (no wall-clock time is written anywhere).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap_protobuf.schema import build_file_descriptor_set

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from graspgait.models import geometry, palette
from graspgait.models.files import atomic_write_bytes
from graspgait.models.state import (FINGER, FINGERS, PHI, PHI_DOT, STATE_NAMES, THETA_COLS, contact_components,
                                    finger_magnitudes)
from graspgait.planner.planfile import Plan
from graspgait.validate import scene
from graspgait.validate.events import ERROR, INFO, WARNING, event_log
from graspgait.validate.mcap_writer import mcap_bytes
from graspgait.validate.metrics import Report
from graspgait.validate.types import Replay

LOG_RATE_HZ = 100.0  # numeric topics: one message per replay sample at this rate (every 10th at 1 ms)
SCENE_RATE_HZ = 25.0  # /tf, /scene/dynamic, /points/fingers (and the Rerun scene): smooth enough for a disk turning ≤ 10°/s

WORLD_FRAME, DISK_FRAME, DISK_PLAN_FRAME = "world", "disk", "disk_plan"

# --- numeric message layouts (name, unit) -----------------------------------------------------------
STATE_FIELDS = tuple(STATE_NAMES) + ("phi_deg", "theta1_deg", "theta2_minus_pi_deg", "phi_dot_deg_s",
                                     "theta1_dot_deg_s", "theta2_dot_deg_s", "phase")
ERROR_FIELDS = tuple(STATE_NAMES) + ("phi_deg", "theta1_deg", "theta2_deg", "finger1_position_mm",
                                     "finger2_position_mm")
CONTACT_FIELDS = ("F1x", "F1y", "F2x", "F2y") + tuple(
    f"finger{i}_{q}" for i in (1, 2)
    for q in ("normal_N", "tangential_N", "tangential_abs_N", "mu_normal_N", "friction_limit_N", "in_contact",
              "penetration_mm"))
INPUT_FIELDS = ("u1x", "u1y", "u2x", "u2y")
FEEDBACK_FIELDS = INPUT_FIELDS + tuple(f"finger{i}_{what}_N" for what in ("feedback", "feedforward") for i in FINGERS)
MODE_FIELDS = ("mode", "label")

NUMERIC_SCHEMAS = {"graspgait.State": STATE_FIELDS, "graspgait.TrackingError": ERROR_FIELDS,
                   "graspgait.Contact": CONTACT_FIELDS, "graspgait.Input": INPUT_FIELDS,
                   "graspgait.Feedback": FEEDBACK_FIELDS}
STRING_SCHEMAS = {"graspgait.Mode": MODE_FIELDS}
NUMERIC_TOPICS = {"/plan/state": "graspgait.State", "/sim/state": "graspgait.State",
                  "/tracking_error": "graspgait.TrackingError", "/plan/contact": "graspgait.Contact",
                  "/sim/contact": "graspgait.Contact", "/input": "graspgait.Input",
                  "/feedback": "graspgait.Feedback"}
SCENE_TOPICS = {"/tf": "foxglove.FrameTransforms", "/scene/dynamic": "foxglove.SceneUpdate",
                "/points/fingers": "foxglove.PointCloud", "/points/disk": "foxglove.PointCloud",
                "/points/disk_plan": "foxglove.PointCloud"}
STATIC_TOPICS = {"/scene/static": "foxglove.SceneUpdate", "/points/workspace": "foxglove.PointCloud"}
MODE_TOPICS = {"/plan/mode": "graspgait.Mode"}
EVENT_TOPICS = {"/events": "foxglove.Log"}
TOPICS = {**NUMERIC_TOPICS, **SCENE_TOPICS, **STATIC_TOPICS, **MODE_TOPICS, **EVENT_TOPICS}

def _numeric_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name="graspgait/telemetry.proto", package="graspgait",
                                             syntax="proto3")
    for full, fields in NUMERIC_SCHEMAS.items():
        msg = fdp.message_type.add(name=full.split(".", 1)[1])
        for number, name in enumerate(fields, start=1):
            msg.field.add(name=name, number=number, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                          label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    for full, fields in STRING_SCHEMAS.items():
        msg = fdp.message_type.add(name=full.split(".", 1)[1])
        for number, name in enumerate(fields, start=1):
            msg.field.add(name=name, number=number, type=descriptor_pb2.FieldDescriptorProto.TYPE_STRING,
                          label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    return fdp


_NUMERIC_FDP = _numeric_file_descriptor()
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_NUMERIC_FDP)


def numeric_message_class(schema_name: str):
    """The Protobuf class of one graspgait.* schema (numeric or string; for readers and tests)."""
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(schema_name))


def _numeric_schema_data() -> bytes:
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.add().CopyFrom(_NUMERIC_FDP)
    return fds.SerializeToString()


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def encode_doubles(values: np.ndarray) -> list[bytes]:
    """Protobuf wire bytes of n messages whose fields 1..m are doubles: values (n, m) → n payloads.

    Every field is written (also zeros), which every Protobuf decoder accepts; built in one numpy pass.
    """
    values = np.ascontiguousarray(values, dtype="<f8")
    n, m = values.shape
    tags = [_varint((j + 1) << 3 | 1) for j in range(m)]
    width = sum(len(t) for t in tags) + 8 * m
    buf = np.empty((n, width), np.uint8)
    raw = values.view(np.uint8).reshape(n, m, 8)
    off = 0
    for j, tag in enumerate(tags):
        buf[:, off:off + len(tag)] = np.frombuffer(tag, np.uint8)
        off += len(tag)
        buf[:, off:off + 8] = raw[:, j]
        off += 8
    flat = buf.tobytes()
    return [flat[i * width:(i + 1) * width] for i in range(n)]


# --- shared derived quantities ----------------------------------------------------------------------
def time_ns(t: np.ndarray) -> np.ndarray:
    """Simulated time, s → integer ns (rounded), clipped at 0."""
    return np.maximum(np.rint(np.asarray(t, float) * 1e9), 0).astype(np.int64)


def _state_table(x: np.ndarray, phase: np.ndarray) -> np.ndarray:
    deg = np.degrees
    f1, f2 = FINGER[1], FINGER[2]
    return np.column_stack([x, deg(x[:, PHI]), deg(x[:, f1.theta]), deg(x[:, f2.theta] - math.pi), deg(x[:, PHI_DOT]),
                            deg(x[:, f1.theta_dot]), deg(x[:, f2.theta_dot]), phase])


def _contact_table(force: np.ndarray, theta: np.ndarray, in_contact: np.ndarray, pen_m: np.ndarray,
                   mu: float, limit: float | None) -> np.ndarray:
    normal, tang = contact_components(force, theta)
    cols = [force]
    for i in (0, 1):
        lim = np.full((len(normal), 1), np.nan) if limit is None else limit * np.maximum(normal[:, i:i + 1], 0.0)
        cols += [normal[:, i:i + 1], tang[:, i:i + 1], np.abs(tang[:, i:i + 1]), mu * normal[:, i:i + 1], lim,
                 in_contact[:, i:i + 1].astype(float), 1e3 * pen_m[:, i:i + 1]]
    return np.hstack(cols)


def numeric_tables(plan: Plan, replay: Replay) -> dict[str, np.ndarray]:
    """The value table (n, n_fields) of each numeric topic at every replay sample, in field order (the
    logger keeps `scene.logged_indices` of each)."""
    task = plan.task
    xs, xp = replay.x_sim, replay.x_plan
    mode = np.asarray(replay.mode)
    n = mode.size
    holder = np.array([task.contact_finger(j) for j in range(task.n_switches + 1)])[mode]
    planned_contact = np.stack([holder == i for i in FINGERS], 1)
    err = xs - xp
    fe_mm = 1e3 * finger_magnitudes(replay.finger_pos_sim.reshape(n, 4) - replay.finger_pos_plan.reshape(n, 4))
    mu = task.friction_coefficient
    limit = scene.friction_limit_coefficient(plan)
    u = np.asarray(replay.u, float)
    fb = np.zeros_like(u) if replay.u_feedback is None else np.asarray(replay.u_feedback, float)
    return {
        "/plan/state": _state_table(xp, mode),
        "/sim/state": _state_table(xs, mode),
        "/tracking_error": np.column_stack([err, np.degrees(err[:, [PHI] + THETA_COLS]), fe_mm]),
        "/plan/contact": _contact_table(replay.contact_force_plan, xp[:, THETA_COLS], planned_contact,
                                        np.zeros((n, 2)), mu, limit),
        "/sim/contact": _contact_table(replay.contact_force_sim, xs[:, THETA_COLS], replay.in_contact,
                                       replay.penetration_m, mu, limit),
        "/input": u,
        "/feedback": np.column_stack([fb, finger_magnitudes(fb), finger_magnitudes(u)]),
    }


def _mode_payloads(plan: Plan) -> tuple[np.ndarray, list[bytes]]:
    """/plan/mode: the planned mode at each phase start and once more at the end (a lane needs its end)."""
    task = plan.task
    cls = numeric_message_class("graspgait.Mode")
    starts = [0.0] + [float(v) for v in plan.switch_times]
    phases = list(range(len(starts))) + [len(starts) - 1]
    times = starts + [float(task.duration_s)]
    data = [cls(mode=task.modes[j], label=scene.mode_label(task, j)).SerializeToString() for j in phases]
    return time_ns(np.array(times)), data


# --- scene ----------------------------------------------------------------------------------------
_GHOST_ALPHA = palette.GHOST_ALPHA
_C_GHOST_MARK = palette.with_alpha(palette.DISK_MARK, _GHOST_ALPHA)
_C_FINGER = (palette.FINGER[1], palette.FINGER[2])
_C_WORKSPACE = tuple(palette.with_alpha(c, palette.WORKSPACE_ALPHA) for c in _C_FINGER)
_C_RIM = palette.mix(palette.DISK, palette.NEUTRAL, 0.6)


def _set_color(c, rgba) -> None:
    c.r, c.g, c.b, c.a = rgba


def _set_ts(ts, ns: int) -> None:
    ts.seconds, ts.nanos = divmod(int(ns), 1_000_000_000)


def _identity(pose) -> None:
    """An explicit zero position and identity orientation (every pose in the file has a unit quaternion)."""
    pose.position.SetInParent()
    pose.orientation.x = pose.orientation.y = pose.orientation.z = 0.0
    pose.orientation.w = 1.0


def _add_line(entity, points_xy, z_m: float, color, thickness: float, kind=LinePrimitive.LINE_STRIP,
              scale_invariant: bool = False) -> None:
    line = entity.lines.add(type=kind, thickness=thickness, scale_invariant=scale_invariant)
    _identity(line.pose)
    for x, y in points_xy:
        p = line.points.add()
        p.x, p.y, p.z = float(x), float(y), z_m
    _set_color(line.color, color)


def _add_triangles(entity, triangles_xy: np.ndarray, z_m: float, color) -> None:
    tri = entity.triangles.add()
    _identity(tri.pose)
    for x, y in np.asarray(triangles_xy, float).reshape(-1, 2):
        p = tri.points.add()
        p.x, p.y, p.z = float(x), float(y), z_m
    _set_color(tri.color, color)


def _static_scene(plan: Plan) -> SceneUpdate:
    """The disk (a smooth fan in the disk frame: face, rim, mark), the plan's ghost mark, the cones."""
    task = plan.task
    R = task.disk_radius_m
    su = SceneUpdate()
    disk = su.entities.add(id="disk", frame_id=DISK_FRAME, frame_locked=True)
    rim = geometry.rim_xy(R)
    fan = np.stack([np.zeros_like(rim), rim, np.roll(rim, -1, axis=0)], axis=1)
    _add_triangles(disk, fan, 0.0, palette.DISK)
    _add_line(disk, np.vstack([rim, rim[:1]]), 0.001, _C_RIM, 0.012 * R)
    _add_line(disk, [(0.0, 0.0), (R, 0.0)], 0.002, palette.DISK_MARK, 0.03 * R, LinePrimitive.LINE_LIST)
    _add_line(su.entities.add(id="disk_plan_mark", frame_id=DISK_PLAN_FRAME, frame_locked=True),
              [(0.0, 0.0), (R, 0.0)], 0.004, _C_GHOST_MARK, 0.012 * R, LinePrimitive.LINE_LIST)
    ws = su.entities.add(id="workspace_cones", frame_id=WORLD_FRAME, frame_locked=True)
    for k, i in enumerate(FINGERS):
        _add_triangles(ws, geometry.cone_fan_triangles_xy(task, i), -0.001, _C_WORKSPACE[k])
        for edge in geometry.cone_edges_xy(task, i):
            _add_line(ws, edge, -0.0005, palette.with_alpha(_C_FINGER[k], palette.EDGE_ALPHA), 2.0,
                      LinePrimitive.LINE_LIST, scale_invariant=True)
        txt = ws.texts.add(billboard=True, font_size=13.0, scale_invariant=True,
                           text=f"finger {i} workspace (±{math.degrees(task.workspace_half_angle_rad):.0f}°)")
        _identity(txt.pose)
        txt.pose.position.x, txt.pose.position.y = geometry.cone_label_xy(task, i)
        _set_color(txt.color, palette.mix(_C_FINGER[k], (0, 0, 0, 1), 0.35))
    return su


def _point_cloud(frame: str, xyz: np.ndarray, rgba: np.ndarray, ns: int = 0) -> PointCloud:
    """A foxglove.PointCloud of float32 x, y, z and uint8 red, green, blue, alpha (16-byte stride).

    Separate red/green/blue/alpha fields: Foxglove colours such a cloud by them by default
    ("RGBA (separate fields)"), and Rerun's MCAP importer reads them as the points' colours.
    """
    pc = PointCloud(frame_id=frame, point_stride=16)
    _set_ts(pc.timestamp, ns)
    _identity(pc.pose)  # an explicit zero translation: Rerun's importer needs it present
    for j, name in enumerate("xyz"):
        pc.fields.add(name=name, offset=4 * j, type=PackedElementField.FLOAT32)
    for j, name in enumerate(("red", "green", "blue", "alpha")):
        pc.fields.add(name=name, offset=12 + j, type=PackedElementField.UINT8)
    pc.data = _pack_points(xyz, rgba)
    return pc


def _pack_points(xyz: np.ndarray, rgba: np.ndarray) -> bytes:
    n = xyz.shape[0]
    rec = np.empty(n, dtype=[("p", "<f4", 3), ("c", "u1", 4)])
    rec["p"] = xyz
    rec["c"] = np.clip(np.rint(np.asarray(rgba) * 255), 0, 255)
    return rec.tobytes()


def _disk_clouds(plan: Plan) -> dict[str, PointCloud]:
    """/points/disk (rim and mark) and /points/disk_plan (the planned mark), in the disk frames."""
    R = plan.task.disk_radius_m
    rim = geometry.rim_xy(R)
    rim = np.column_stack([rim, np.zeros(len(rim))])
    rr_ = np.linspace(0.0, R, 21)
    mark = np.column_stack([rr_, np.zeros_like(rr_), np.full_like(rr_, 0.002)])
    disk_xyz = np.vstack([rim, mark])
    disk_rgba = np.vstack([np.tile(_C_RIM, (rim.shape[0], 1)), np.tile(palette.DISK_MARK, (mark.shape[0], 1))])
    return {"/points/disk": _point_cloud(DISK_FRAME, disk_xyz, disk_rgba),
            "/points/disk_plan": _point_cloud(DISK_PLAN_FRAME, mark, np.tile(_C_GHOST_MARK, (mark.shape[0], 1)))}


def _static_clouds(plan: Plan) -> dict[str, PointCloud]:
    task = plan.task
    ws_pts, ws_rgba = [], []
    r_out = np.linspace(0.0, 1.0, 28)[:, None]
    for k, i in enumerate(FINGERS):
        for (x0, y0), (x1, y1) in geometry.cone_edges_xy(task, i):
            ws_pts.append(np.column_stack([x0 + r_out * (x1 - x0), y0 + r_out * (y1 - y0), np.zeros_like(r_out)]))
            ws_rgba.append(np.tile(palette.with_alpha(_C_FINGER[k], palette.EDGE_ALPHA), (r_out.size, 1)))
    return {"/points/workspace": _point_cloud(WORLD_FRAME, np.vstack(ws_pts), np.vstack(ws_rgba))}


def _scene_payloads(plan: Plan, replay: Replay, idx: np.ndarray, t_ns: np.ndarray) -> dict[str, list[bytes]]:
    """Serialised /tf, /scene/dynamic and point-cloud messages at the samples `idx`."""
    task = plan.task
    R = task.disk_radius_m
    phi_s, phi_p = replay.x_sim[idx, PHI], replay.x_plan[idx, PHI]
    pos_s, pos_p = replay.finger_pos_sim[idx], replay.finger_pos_plan[idx]
    scale = scene.force_scale_m_per_N(plan, replay)
    f_s = replay.contact_force_sim[idx].reshape(-1, 2, 2) * scale
    f_p = replay.contact_force_plan[idx].reshape(-1, 2, 2) * scale
    th_s, th_p = replay.x_sim[idx][:, THETA_COLS], replay.x_plan[idx][:, THETA_COLS]
    d = 2 * geometry.tip_draw_radius_m(task)
    fb = scene.feedback_force(replay)

    # /tf template
    tf = FrameTransforms()
    tr_s = tf.transforms.add(parent_frame_id=WORLD_FRAME, child_frame_id=DISK_FRAME)
    tr_p = tf.transforms.add(parent_frame_id=WORLD_FRAME, child_frame_id=DISK_PLAN_FRAME)
    for tr in (tr_s, tr_p):
        tr.translation.SetInParent()
        tr.rotation.SetInParent()
    # /scene/dynamic template: 4 spheres (2 sim, 2 ghost), 4 arrows (sim, plan x 2 fingers) [+ 2 feedback]
    su = SceneUpdate()
    ent_s = su.entities.add(id="fingers_sim", frame_id=WORLD_FRAME)
    ent_p = su.entities.add(id="fingers_plan", frame_id=WORLD_FRAME)
    ent_f = su.entities.add(id="contact_forces", frame_id=WORLD_FRAME)
    ents = [ent_s, ent_p, ent_f]
    spheres = []
    for ent, alpha in ((ent_s, 1.0), (ent_p, _GHOST_ALPHA)):
        for k in (0, 1):
            sp = ent.spheres.add()
            sp.size.x = sp.size.y = sp.size.z = d
            _identity(sp.pose)
            _set_color(sp.color, _C_FINGER[k][:3] + (alpha,))
            spheres.append(sp)
    # a dark outline round each simulated tip: it reads against the disk and its own cone alike
    outline = geometry.ring_xy(np.zeros(2), 0.5 * d, 24)
    outlines = []
    for k in (0, 1):
        _add_line(ent_s, outline, 0.5 * d, palette.NEUTRAL, 2.0, scale_invariant=True)
        outlines.append(ent_s.lines[-1])
    heads = [geometry.contact_points_xy(R, th_s), geometry.contact_points_xy(R, th_p)]
    vecs = [f_s, f_p]
    colours = [palette.CONTACT_FORCE, palette.with_alpha(palette.CONTACT_FORCE, _GHOST_ALPHA)]
    z_arrow = [0.05 * R, 0.04 * R]
    arrow_ents = [ent_f, ent_f]
    if fb is not None:
        ent_fb = su.entities.add(id="feedback_forces", frame_id=WORLD_FRAME)
        ents.append(ent_fb)
        v_fb = fb[idx].reshape(-1, 2, 2) * scale
        heads.append(pos_s + v_fb)  # the feedback force acts on the finger: the arrow ends at its tip
        vecs.append(v_fb)
        colours.append(palette.FEEDBACK_FORCE)
        z_arrow.append(0.06 * R)
        arrow_ents.append(ent_fb)
    arrows, poses, shown, zs = [], [], [], []
    for ent, head, vec, colour, z in zip(arrow_ents, heads, vecs, colours, z_arrow):
        pose = geometry.arrow_poses(head, vec)
        for k in (0, 1):
            ar = ent.arrows.add(shaft_diameter=0.025 * R, head_diameter=0.06 * R)
            _identity(ar.pose)
            _set_color(ar.color, colour)
            arrows.append((ar, colour[3]))
            poses.append({key: val[:, k] for key, val in pose.items()})
            zs.append(z)
    n = idx.size
    all_pos = np.concatenate([pos_s, pos_p], 1)  # (n, 4, 2)
    qz_s, qw_s = np.sin(phi_s / 2), np.cos(phi_s / 2)  # yaw quaternion of the disk frames
    qz_p, qw_p = np.sin(phi_p / 2), np.cos(phi_p / 2)

    tf_out, su_out, pc_out = [], [], []
    rgba = np.array([_C_FINGER[0], _C_FINGER[1], _C_FINGER[0][:3] + (_GHOST_ALPHA,),
                     _C_FINGER[1][:3] + (_GHOST_ALPHA,)])
    pc = _point_cloud(WORLD_FRAME, np.zeros((4, 3)), rgba)
    xyz = np.zeros((n, 4, 3))
    xyz[:, :, :2] = all_pos
    rec = np.empty((n, 4), dtype=[("p", "<f4", 3), ("c", "u1", 4)])
    rec["p"] = xyz
    rec["c"] = np.clip(np.rint(rgba * 255), 0, 255)
    pc_data = rec.tobytes()
    width = 4 * 16
    disk_clouds = _disk_clouds(plan)
    disk_out = {topic: [] for topic in disk_clouds}
    for k in range(n):
        ns = int(t_ns[k])
        sec, nsec = divmod(ns, 1_000_000_000)
        for tr, qz_, qw_ in ((tr_s, qz_s[k], qw_s[k]), (tr_p, qz_p[k], qw_p[k])):
            tr.timestamp.seconds, tr.timestamp.nanos = sec, nsec
            tr.rotation.z, tr.rotation.w = qz_, qw_
        tf_out.append(tf.SerializeToString())
        for ent in ents:
            ent.timestamp.seconds, ent.timestamp.nanos = sec, nsec
        for j in range(4):
            p = spheres[j].pose.position
            p.x, p.y, p.z = all_pos[k, j, 0], all_pos[k, j, 1], 0.5 * d  # resting on the disk's face
        for j in (0, 1):
            outlines[j].pose.position.x, outlines[j].pose.position.y = all_pos[k, j, 0], all_pos[k, j, 1]
        for (ar, alpha), pose, z in zip(arrows, poses, zs):
            length = pose["length"][k]
            q = pose["quaternion"][k]
            ar.pose.position.x, ar.pose.position.y, ar.pose.position.z = pose["tail"][k, 0], pose["tail"][k, 1], z
            ar.pose.orientation.z, ar.pose.orientation.w = q[2], q[3]
            if length > 1e-9:
                head = min(0.3 * length, 0.08 * R)
                ar.shaft_length, ar.head_length = length - head, head
                ar.color.a = alpha
            else:  # no force: an invisible arrow (still a valid pose)
                ar.shaft_length = ar.head_length = 0.0
                ar.color.a = 0.0
        su_out.append(su.SerializeToString())
        pc.timestamp.seconds, pc.timestamp.nanos = sec, nsec
        pc.data = pc_data[k * width:(k + 1) * width]
        pc_out.append(pc.SerializeToString())
        for topic, cloud in disk_clouds.items():  # re-stamped: Foxglove places a cloud by the /tf at its stamp
            cloud.timestamp.seconds, cloud.timestamp.nanos = sec, nsec
            disk_out[topic].append(cloud.SerializeToString())
    return {"/tf": tf_out, "/scene/dynamic": su_out, "/points/fingers": pc_out, **disk_out}


_LOG_LEVEL = {INFO: Log.INFO, WARNING: Log.WARNING, ERROR: Log.ERROR}


def _event_logs(plan: Plan, replay: Replay, report: Report | None) -> list[tuple[int, Log]]:
    logs = []
    for e in event_log(plan, replay, report):
        ns = int(round(max(e.time_s, 0.0) * 1e9))
        lg = Log(level=_LOG_LEVEL[e.level], message=e.text, name="graspgait", file="", line=0)
        _set_ts(lg.timestamp, ns)
        logs.append((ns, lg))
    return logs


def write_mcap(plan: Plan, replay: Replay, path: str | os.PathLike, *, rate_hz: float = LOG_RATE_HZ,
               scene_rate_hz: float = SCENE_RATE_HZ, report: Report | None = None) -> None:
    """Write the replay of `plan` to the MCAP file `path` (atomically; see the module doc for topics).

    Args:
        plan: the plan that was replayed.
        replay: the replay's time series.
        path: output .mcap.
        rate_hz: rate of the numeric topics (one message per replay sample at this rate).
        scene_rate_hz: rate of /tf, /scene/dynamic and /points/fingers.
        report: the replay's Report; when given, its switch events and verdict go to /events.
    """
    path = Path(path)
    idx_sc = scene.logged_indices(replay, scene_rate_hz)
    t_sc = time_ns(replay.t[idx_sc])

    payloads: dict[str, tuple[np.ndarray, list[bytes]]] = {}
    static_su = _static_scene(plan)
    payloads["/scene/static"] = (np.zeros(1, np.int64), [static_su.SerializeToString()])
    for topic, pc in _static_clouds(plan).items():
        payloads[topic] = (np.zeros(1, np.int64), [pc.SerializeToString()])
    for topic, data in _scene_payloads(plan, replay, idx_sc, t_sc).items():
        payloads[topic] = (t_sc, data)
    for topic, table in numeric_tables(plan, replay).items():
        idx = scene.logged_indices(replay, rate_hz, table)  # the envelope: every peak of every field kept
        payloads[topic] = (time_ns(replay.t[idx]), encode_doubles(table[idx]))
    payloads["/plan/mode"] = _mode_payloads(plan)
    logs = _event_logs(plan, replay, report)
    payloads["/events"] = (np.array([ns for ns, _ in logs], np.int64), [lg.SerializeToString() for _, lg in logs])

    topics = dict(TOPICS)
    schemas: dict[str, bytes] = {}
    numeric_data = _numeric_schema_data()
    fox = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.SceneUpdate": SceneUpdate,
           "foxglove.PointCloud": PointCloud, "foxglove.Log": Log}
    for name in sorted(set(topics.values())):
        schemas[name] = numeric_data if name in NUMERIC_SCHEMAS or name in STRING_SCHEMAS else \
            build_file_descriptor_set(fox[name]).SerializeToString()
    task = plan.task
    metadata = {
        "time": "log_time = publish_time = simulated time since the start of the run, ns",
        "numeric_rate_hz": f"{1.0 / (scene.decimation_step(replay.timestep_s, rate_hz) * replay.timestep_s):g}",
        "numeric_decimation": "every k-th sample, the last, and each field's min and max per interval of k",
        "scene_rate_hz": f"{1.0 / (scene.decimation_step(replay.timestep_s, scene_rate_hz) * replay.timestep_s):g}",
        "replay_timestep_s": f"{replay.timestep_s:g}",
        "modes": ",".join(task.modes),
        "switch_times_s": ",".join(f"{v:.6f}" for v in plan.switch_times),
        "task": json.dumps(task.to_dict(), sort_keys=True),
    }
    # merge every topic into one time-ordered stream (stable: topic order breaks ties)
    order_topics = list(topics)
    all_t = np.concatenate([payloads[tp][0] for tp in order_topics])
    all_rank = np.concatenate([np.full(payloads[tp][0].size, r) for r, tp in enumerate(order_topics)])
    all_seq = np.concatenate([np.arange(payloads[tp][0].size) for tp in order_topics])
    datas: list[bytes] = []
    for tp in order_topics:
        datas += payloads[tp][1]
    order = np.lexsort((all_rank, all_t))
    data = mcap_bytes(schemas, {tp: topics[tp] for tp in order_topics}, metadata,
                             channel=all_rank[order] + 1, log_time=all_t[order], sequence=all_seq[order],
                             payloads=[datas[i] for i in order.tolist()])
    atomic_write_bytes(path, data)
