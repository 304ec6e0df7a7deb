"""The loggers: sim.mcap (Foxglove schemas, read back and checked), session.rrd, figure5.png."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import struct
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from graspgait.models.state import PHI
from graspgait.validate import mcap_log, scene
from graspgait.validate.figure import time_to_s
from graspgait.validate.logs import open_instructions, write_logs
from graspgait.validate.rerun_log import spawn_viewer, write_rrd
from graspgait.validate.metrics import compute_report
from rrd_content import content_differences, read_rrd_content
from synthetic import synthetic_plan, synthetic_replay


def _rerun() -> str:
    exe = Path(sys.executable).with_name("rerun")
    found = str(exe) if exe.exists() else shutil.which("rerun")
    assert found, "the rerun executable (rerun-sdk) is required"
    return found


@pytest.fixture(scope="module")
def data():
    plan = synthetic_plan()
    replay = synthetic_replay(plan)
    return plan, replay, compute_report(plan, replay)


@pytest.fixture(scope="module")
def out(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("logs")
    return write_logs(data[2], d)


def _read(path: Path):
    """All messages as (topic, schema name, log_time, decoded proto), plus the summary."""
    msgs = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message, proto in reader.iter_decoded_messages():
            msgs.append((channel.topic, schema.name, message.log_time, message.publish_time, proto, message.data))
    return msgs, summary


def test_writes_every_file(out):
    assert set(out) == {"report", "mcap", "rrd", "figure", "layout", "model", "scene"}
    for p in out.values():
        assert p.exists() and p.stat().st_size > 1000


def test_mcap_topics_schemas_and_counts(out, data):
    plan, replay, _ = data
    msgs, summary = _read(out["mcap"])
    seen = {}
    for topic, schema, *_ in msgs:
        seen.setdefault(topic, set()).add(schema)
    assert {t: {s} for t, s in mcap_log.TOPICS.items()} == seen
    counts = {t: 0 for t in mcap_log.TOPICS}
    for topic, *_ in msgs:
        counts[topic] += 1
    k = scene.decimation_step(replay.timestep_s, mcap_log.LOG_RATE_HZ)
    assert k == 10  # 1 ms replay, 100 Hz
    for t, table in mcap_log.numeric_tables(plan, replay).items():  # the regular samples and the envelope
        assert counts[t] == len(scene.logged_indices(replay, mcap_log.LOG_RATE_HZ, table)) >= math.ceil(
            replay.t.size / k), t
    k_sc = scene.decimation_step(replay.timestep_s, mcap_log.SCENE_RATE_HZ)
    n_sc = len(set(range(0, replay.t.size, k_sc)) | {replay.t.size - 1})  # every k-th sample and the last
    for t in mcap_log.SCENE_TOPICS:
        assert counts[t] == n_sc, t
    assert counts["/plan/mode"] == len(plan.modes) + 1  # each phase's start and the end
    for t in mcap_log.STATIC_TOPICS:
        assert counts[t] == 1, t
    n_switch = len(data[2].switch_events)
    assert counts["/events"] == len(plan.modes) + len(replay.contact_events) + n_switch + 1
    assert summary.statistics.message_count == len(msgs)


def test_mcap_times_are_sim_time(out, data):
    plan, replay, _ = data
    msgs, _ = _read(out["mcap"])
    end_ns = int(round(max(replay.t[-1], max(e.time_s for e in replay.contact_events)) * 1e9))
    times = np.array([m[2] for m in msgs])
    assert times.min() == 0 and times.max() <= end_ns
    assert all(m[2] == m[3] for m in msgs)  # publish_time = log_time
    assert np.all(np.diff(times) >= 0)  # written in time order
    idx = _kept(plan, replay, "/sim/state")
    state_times = [m[2] for m in msgs if m[0] == "/sim/state"]
    assert state_times == mcap_log.time_ns(replay.t[idx]).tolist()
    # Foxglove header stamps equal the log time
    for topic, _, lt, _, proto, _ in msgs:
        if topic == "/tf":
            assert all(tr.timestamp.ToNanoseconds() == lt for tr in proto.transforms)
        elif topic == "/events":
            assert proto.timestamp.ToNanoseconds() == lt


def _kept(plan, replay, topic):
    """The replay samples sim.mcap keeps on a numeric topic."""
    return scene.logged_indices(replay, mcap_log.LOG_RATE_HZ, mcap_log.numeric_tables(plan, replay)[topic])


def test_mcap_values_equal_replay(out, data):
    plan, replay, _ = data
    msgs, _ = _read(out["mcap"])
    idx = _kept(plan, replay, "/sim/state")

    def table(topic, fields):
        rows = [m[4] for m in msgs if m[0] == topic]
        return np.array([[getattr(r, f) for f in fields] for r in rows])

    names = list(mcap_log.STATE_FIELDS[:10])
    np.testing.assert_array_equal(table("/sim/state", names), replay.x_sim[idx])
    np.testing.assert_array_equal(table("/plan/state", names), replay.x_plan[_kept(plan, replay, "/plan/state")])
    np.testing.assert_allclose(table("/sim/state", ["phi_deg"])[:, 0], np.degrees(replay.x_sim[idx, 0]))
    np.testing.assert_allclose(table("/sim/state", ["theta2_minus_pi_deg"])[:, 0],
                               np.degrees(replay.x_sim[idx, 7] - math.pi))
    np.testing.assert_array_equal(table("/sim/state", ["phase"])[:, 0], replay.mode[idx])
    ie, ic = _kept(plan, replay, "/tracking_error"), _kept(plan, replay, "/sim/contact")
    np.testing.assert_allclose(table("/tracking_error", names), replay.x_sim[ie] - replay.x_plan[ie])
    F = ["F1x", "F1y", "F2x", "F2y"]
    np.testing.assert_array_equal(table("/sim/contact", F), replay.contact_force_sim[ic])
    np.testing.assert_array_equal(table("/plan/contact", F),
                                  replay.contact_force_plan[_kept(plan, replay, "/plan/contact")])
    np.testing.assert_array_equal(table("/sim/contact", ["finger1_in_contact", "finger2_in_contact"]),
                                  replay.in_contact[ic].astype(float))
    np.testing.assert_array_equal(table("/input", list(mcap_log.INPUT_FIELDS)), replay.u[_kept(plan, replay, "/input")])
    # open loop: /feedback carries zero feedback and the feedforward's magnitude
    fb = table("/feedback", list(mcap_log.FEEDBACK_FIELDS))
    assert not fb[:, :6].any() and fb[:, 6:].max() > 0
    # the friction-cone columns: μ·normal, |tangential| from the force and the finger angle
    nrm = table("/sim/contact", ["finger2_normal_N"])[:, 0]
    th2 = replay.x_sim[ic, 7]
    f2 = replay.contact_force_sim[ic, 2:]
    np.testing.assert_allclose(nrm, -(f2[:, 0] * np.cos(th2) + f2[:, 1] * np.sin(th2)), atol=1e-12)
    # the disk frame turns with the simulated φ
    isc = scene.logged_indices(replay, mcap_log.SCENE_RATE_HZ)
    tf = [m[4] for m in msgs if m[0] == "/tf"]
    yaw = np.array([2 * math.atan2(p.transforms[0].rotation.z, p.transforms[0].rotation.w) for p in tf])
    assert tf[0].transforms[0].child_frame_id == "disk" and tf[0].transforms[1].child_frame_id == "disk_plan"
    np.testing.assert_allclose(yaw, replay.x_sim[isc, 0], atol=1e-12)
    # finger points: float32 xyz, sim then plan
    pcs = [m[4] for m in msgs if m[0] == "/points/fingers"]
    xyz = np.frombuffer(pcs[-1].data, dtype=[("p", "<f4", 3), ("c", "u1", 4)])["p"]
    np.testing.assert_allclose(xyz[:2, :2], replay.finger_pos_sim[isc[-1]], atol=1e-6)
    np.testing.assert_allclose(xyz[2:, :2], replay.finger_pos_plan[isc[-1]], atol=1e-6)


def test_mcap_scene_content(out, data):
    plan, _, _ = data
    msgs, _ = _read(out["mcap"])
    static = next(m[4] for m in msgs if m[0] == "/scene/static")
    ids = {e.id: e for e in static.entities}
    assert {"disk", "disk_plan_mark", "workspace_cones"} <= set(ids)
    assert ids["disk"].frame_id == "disk" and ids["disk"].frame_locked
    face = np.array([(p.x, p.y) for p in ids["disk"].triangles[0].points])
    np.testing.assert_allclose(np.abs(face).max(), plan.task.disk_radius_m, rtol=1e-12)  # the face fills the rim
    assert len(ids["workspace_cones"].triangles) == 2
    dyn = [m[4] for m in msgs if m[0] == "/scene/dynamic"]
    assert {e.id for e in dyn[len(dyn) // 2].entities} == {"fingers_sim", "fingers_plan", "contact_forces"}
    assert any(a.shaft_length > 0 for a in dyn[len(dyn) // 2].entities[2].arrows)
    ghost = dyn[0].entities[1].spheres[0].color.a
    assert 0 < ghost < 1
    logs = [m[4].message for m in msgs if m[0] == "/events"]
    assert any("contact make: finger 1" in s for s in logs) and any("phase 1: mode D2" in s for s in logs)


def test_every_message_decodes_against_its_schema(out):
    """Each payload parses with the installed Foxglove class (or the graspgait schema) with no unknown fields."""
    import importlib

    from google.protobuf.unknown_fields import UnknownFieldSet

    msgs, _ = _read(out["mcap"])
    classes = {}
    for topic, schema, _, _, proto, raw in msgs:
        if schema not in classes:
            pkg, name = schema.split(".", 1)
            classes[schema] = (getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
                               if pkg == "foxglove" else mcap_log.numeric_message_class(schema))
        m = classes[schema].FromString(raw)
        assert len(UnknownFieldSet(m)) == 0, topic
        assert m.SerializeToString() == proto.SerializeToString()


def test_numeric_encoder_matches_protobuf():
    cls = mcap_log.numeric_message_class("graspgait.State")
    vals = np.array([[float(i) * 0.5 - 3 + j for i in range(len(mcap_log.STATE_FIELDS))] for j in range(3)])
    for row, payload in zip(vals, mcap_log.encode_doubles(vals)):
        m = cls.FromString(payload)
        assert [getattr(m, f) for f in mcap_log.STATE_FIELDS] == row.tolist()


def test_mcap_deterministic(tmp_path, data):
    plan, replay, report = data
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    mcap_log.write_mcap(plan, replay, a, report=report)
    mcap_log.write_mcap(plan, replay, b, report=report)
    assert a.read_bytes() == b.read_bytes()


def test_rerun_mcap_check(out):
    r = subprocess.run([_rerun(), "mcap", "check", str(out["mcap"])], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_rerun_mcap_convert_understands_scene(out, tmp_path):
    rrd = tmp_path / "from_mcap.rrd"
    r = subprocess.run([_rerun(), "mcap", "convert", "--timeline-type", "duration", str(out["mcap"]), "-o", str(rrd)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    v = subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
    p = subprocess.run([_rerun(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60)
    text = p.stdout
    assert "/tf - data columns: [Transform3D:child_frame" in text
    assert "/points/fingers - data columns: [CoordinateFrame:frame" in text and "Points3D:positions" in text
    assert "/events - data columns: [TextLog:level TextLog:text]" in text


def test_rrd_verify_and_entities(out):
    r = subprocess.run([_rerun(), "rrd", "verify", str(out["rrd"])], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    p = subprocess.run([_rerun(), "rrd", "print", str(out["rrd"])], capture_output=True, text=True, timeout=60)
    text = p.stdout
    for ent, comp in (("/scene/disk", "Transform3D:quaternion"), ("/scene/disk/body", "Mesh3D"),
                      ("/scene/disk/mark", "LineStrips3D"), ("/scene/disk_plan", "Transform3D:quaternion"),
                      ("/scene/workspace/edges", "LineStrips3D"), ("/scene/workspace/fill", "Mesh3D"),
                      ("/scene/workspace/labels", "Points3D:labels"), ("/scene/fingers/sim", "Points3D:positions"),
                      ("/scene/fingers/plan", "LineStrips3D:strips"), ("/scene/forces/sim", "Arrows3D"),
                      ("/plots/angles", "Scalars:scalars"), ("/plots/velocities", "Scalars:scalars"),
                      ("/plots/tracking_error/angles", "Scalars:scalars"),
                      ("/plots/tracking_error/position", "Scalars:scalars"), ("/plots/contact/finger1", "Scalars:scalars"),
                      ("/plots/contact/finger2", "Scalars:scalars"), ("/modes/planned", "StateChange:state"),
                      ("/modes/planned", "StateConfiguration:colors"), ("/modes/contact/finger1", "StateChange:state"),
                      ("/modes/contact/finger2", "StateConfiguration:colors"), ("/events", "TextLog:text"),
                      ("/report", "TextDocument")):
        assert any(f"- {ent} - data columns:" in ln and comp in ln for ln in text.splitlines()), ent
    assert "/scene/forces/feedback" not in text and "/plots/feedback" not in text  # open loop: no feedback drawn
    v = subprocess.run([_rerun(), "rrd", "print", "-vvv", str(out["rrd"])], capture_output=True, text=True, timeout=60)
    for view in ("Scene from above", "to scale", "TimeSeries", "TextLog", "StateTimeline", "Fig. 5(a)", "Fig. 5(b)",
                 "dφ/dt", "sim_time"):
        assert view in v.stdout, view
    assert "φ̇" not in v.stdout and "θ̇" not in v.stdout  # combining dots: Rerun's font cannot draw them
    rows_ns = read_rrd_content(out["rrd"]).stores["recording"][("/plots/angles", "Scalars:scalars", False)].index[0]
    assert set(range(0, 10_000_000_001, 10_000_000)) <= set(rows_ns.tolist())  # every 100 Hz sample (+ envelope)


def test_rrd_content_is_reproducible(tmp_path, data):
    """Two writes of the same replay give the same content read back with Rerun's reader (the bytes may
    differ); a replay with one value changed gives other content, and Rerun accepts the files."""
    plan, replay, report = data
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    write_rrd(plan, replay, report, a)
    write_rrd(plan, replay, report, b)
    r = subprocess.run([_rerun(), "rrd", "verify", str(a)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    ca, cb = read_rrd_content(a), read_rrd_content(b)
    assert content_differences(ca, cb) == []
    assert ca.application_id == "graspgait" and set(ca.stores) == {"recording", "blueprint"}
    assert len(ca.stores["blueprint"]) > 20  # the default layout's views and containers are compared too
    props = {k[1] for k in ca.stores["recording"] if k[0] == "/__properties"}
    assert props == {"RecordingInfo:name"}  # no wall-clock start time

    x_sim = replay.x_sim.copy()
    x_sim[400, PHI] += 1e-3  # one sample (t = 0.4 s), logged on the 100 Hz plots and the 25 Hz scene
    c = tmp_path / "c.rrd"
    write_rrd(plan, dataclasses.replace(replay, x_sim=x_sim), report, c)
    diff = content_differences(ca, read_rrd_content(c))
    assert "recording_id" in diff[0]  # the id derives from the logged data
    changed = {line.split(" ")[1] for line in diff[1:]}
    assert {"/plots/angles", "/plots/tracking_error/angles", "/scene/disk"} <= changed, diff


def test_rrd_content_static_is_the_latest_write(tmp_path):
    """Of two static writes to one component, the content holds the later (as Rerun resolves it)."""
    import rerun as rr

    p = tmp_path / "x.rrd"
    rec = rr.RecordingStream("graspgait_test", recording_id="fixed", send_properties=False)
    rec.save(str(p))
    rec.log("thing", rr.TextDocument("first"), static=True)
    rec.flush()
    rec.log("thing", rr.TextDocument("second"), static=True)
    rec.flush()
    rec.disconnect()
    # the file holds both writes (two chunks); the content, the later one
    col = read_rrd_content(p).stores["recording"][("/thing", "TextDocument:text", True)]
    assert col.timelines == () and dict(col.values)["[]"].tolist() == ["second"]


def _walk(msg):
    """Every sub-message of a Protobuf message, depth first."""
    yield msg
    for fd, value in msg.ListFields():
        if fd.message_type is None:
            continue
        for v in (value if getattr(fd, "is_repeated", False) or isinstance(value, Sequence) else [value]):
            yield from _walk(v)


# Quaternions are written from float64 sin/cos of half angles: unit to round-off.
UNIT_QUATERNION_TOL = 1e-9


def test_every_quaternion_is_unit(out):
    msgs, _ = _read(out["mcap"])
    n = 0
    for topic, _, _, _, proto, _ in msgs:
        for m in _walk(proto):
            if m.DESCRIPTOR.full_name == "foxglove.Quaternion":
                n += 1
                norm = math.sqrt(m.x ** 2 + m.y ** 2 + m.z ** 2 + m.w ** 2)
                assert abs(norm - 1.0) < UNIT_QUATERNION_TOL, (topic, m)
    assert n > 1000


def test_disk_marks_turn_in_foxglove(out, data):
    """/points/disk and /points/disk_plan are re-stamped at every scene step, so Foxglove (which places a
    cloud by the /tf at the cloud's stamp) turns them with the disk."""
    _, replay, _ = data
    msgs, _ = _read(out["mcap"])
    tf_times = [m[2] for m in msgs if m[0] == "/tf"]
    for topic in ("/points/disk", "/points/disk_plan"):
        stamps = [m[4].timestamp.ToNanoseconds() for m in msgs if m[0] == topic]
        assert stamps == tf_times, topic
        assert all(m[4].frame_id in ("disk", "disk_plan") for m in msgs if m[0] == topic)


def test_mcap_events_at_their_real_times(tmp_path, data):
    """An event after the plan's end (the last landing, in the settling window) keeps its time; the
    verdict comes after it."""
    from graspgait.validate.types import ContactEvent

    plan, replay, report = data
    late = plan.task.duration_s + 0.0092
    rep = dataclasses.replace(replay, contact_events=replay.contact_events + (ContactEvent(late, 1, "make"),))
    p = tmp_path / "late.mcap"
    mcap_log.write_mcap(plan, rep, p, report=report)
    msgs, _ = _read(p)
    ev = [(m[2], m[4].message) for m in msgs if m[0] == "/events"]
    landing = next(t for t, text in ev if "contact make: finger 1 at" in text and f"{late:.4f}" in text)
    assert landing == int(round(late * 1e9))
    assert "replay" in ev[-1][1] and ev[-1][0] >= landing


def test_foxglove_layout_parses_and_names_existing_topics(out):
    from graspgait.validate.foxglove_layout import topics_named

    lay = json.loads(out["layout"].read_text())
    assert {"configById", "layout"} <= set(lay)
    msgs, _ = _read(out["mcap"])
    topics = {m[0] for m in msgs}
    schema_of = {m[0]: m[1] for m in msgs}
    named = topics_named(lay)
    assert named and named <= topics, named - topics
    kinds = {k.split("!")[0] for k in lay["configById"]}
    assert {"3D", "Plot", "RosOut"} <= kinds
    three_d = next(v for k, v in lay["configById"].items() if k.startswith("3D!"))
    assert three_d["topics"]["/scene/static"]["visible"] and three_d["topics"]["/scene/dynamic"]["visible"]
    assert three_d["scene"]["transforms"]["showLabel"] is False  # no frame label over the disk
    for cfg in lay["configById"].values():
        for path in cfg.get("paths", []):
            topic, field = path["value"].split(".", 1)
            fields = mcap_log.numeric_message_class(schema_of[topic]).DESCRIPTOR.fields_by_name
            assert field in fields, path["value"]

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(lay["layout"])) == sorted(lay["configById"])


def test_feedback_force_is_drawn_when_present(tmp_path, data):
    """A replay with a nonzero feedback-force series gets a /feedback topic, arrows and a Rerun plot."""
    plan, replay, report = data
    fb = np.zeros((replay.t.size, 4))
    fb[:, 0] = 0.1 * np.sin(replay.t)
    rep = dataclasses.replace(replay, u_feedback=fb)
    p = tmp_path / "fb.mcap"
    mcap_log.write_mcap(plan, rep, p, report=report)
    msgs, _ = _read(p)
    got = [m[4] for m in msgs if m[0] == "/feedback"]
    kept = _kept(plan, rep, "/feedback")
    assert len(got) == len(kept)
    assert [g.u1x for g in got] == pytest.approx(fb[kept, 0])
    assert [g.finger1_feedback_N for g in got] == pytest.approx(np.abs(fb[kept, 0]))
    dyn = [m[4] for m in msgs if m[0] == "/scene/dynamic"]
    assert "feedback_forces" in {e.id for e in dyn[len(dyn) // 2].entities}
    rrd = tmp_path / "fb.rrd"
    write_rrd(plan, rep, report, rrd)
    text = subprocess.run([_rerun(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60).stdout
    assert "/scene/forces/feedback" in text and "/plots/feedback/finger1" in text and "/plots/feedback/finger2" in text


def test_figure_png(out):
    data = out["figure"].read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert 600 <= w <= 3000 and 500 <= h <= 3000
    assert not list(out["figure"].parent.glob(".*.tmp"))


def test_time_to_s():
    sw = np.array([3.22, 7.01])
    s = time_to_s(np.array([0.0, 3.22, 7.01, 10.0, 5.115, -1.0, 11.0]), sw, 10.0)
    np.testing.assert_allclose(s, [0, 1 / 3, 2 / 3, 1, 0.5, 0, 1])
    t = np.linspace(0, 10, 101)
    assert np.all(np.diff(time_to_s(t, sw, 10.0)) > 0)


def test_rrd_without_report(tmp_path, data):
    plan, replay, _ = data
    p = tmp_path / "s.rrd"
    write_rrd(plan, replay, None, p)
    r = subprocess.run([_rerun(), "rrd", "verify", str(p)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0


def test_open_instructions_and_spawn(out, monkeypatch):
    lines = open_instructions(out)
    text = "\n".join(lines)
    assert f"rerun {out['rrd']}" in text and "Foxglove" in text and f"rerun {out['mcap']}" in text
    assert f"Layouts → Import from file → {out['layout']}" in text
    assert f"python -m mujoco.viewer --mjcf {out['scene']}" in text  # the task's own scene, a command to copy
    assert sys.executable not in text
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        assert spawn_viewer(out["rrd"]).startswith("no viewer started: no display")


def test_out_folder_holds_the_tasks_own_model(tmp_path, data):
    """model.xml and scene.xml in the out folder are the replayed task's (not the packaged default)."""
    import mujoco

    from graspgait.models.task import Task
    from synthetic import synthetic_plan as make_plan

    plan, replay, _ = data
    task = Task(disk_inertia_kgm2=2.0, friction_coefficient=0.7)
    p = make_plan(task)
    rep = synthetic_replay(p)
    paths = write_logs(compute_report(p, rep), tmp_path, figure=False)
    scene_model = mujoco.MjModel.from_xml_path(str(paths["scene"]))
    assert scene_model.body("disk").inertia[2] == pytest.approx(2.0)
    assert scene_model.pair_friction[0, 0] == pytest.approx(0.7)
    assert f"--mjcf {paths['scene']}" in "\n".join(open_instructions(paths))


def test_out_folder_model_has_the_replays_simulator_settings(tmp_path, data):
    """model.xml beside a replay run with other settings (a 1 ms step, a pyramidal cone) is that replay's
    model, not the default one."""
    import mujoco

    from graspgait.models.sim_settings import SimSettings

    plan, replay, _ = data
    settings = SimSettings(timestep_s=1e-3, cone="pyramidal")
    paths = write_logs(compute_report(plan, replay, simulator=settings.to_dict()), tmp_path, figure=False)
    model = mujoco.MjModel.from_xml_path(str(paths["model"]))
    assert model.opt.timestep == pytest.approx(1e-3)
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert model.opt.impratio == pytest.approx(settings.impratio)


FRICTION_MARGIN = 0.4
"""Not the default margin (0.6): what the logs draw must come from the plan, not the planner's default."""


def test_the_friction_limit_drawn_is_the_plans_margin(tmp_path):
    """A plan made with PlannerOptions(friction_margin=0.4) draws 0.4·μ: in sim.mcap, each finger's
    friction_limit_N on /plan/contact and /sim/contact is 0.4 × its mu_normal_N (μ × normal) where the
    finger pushes, 0 elsewhere; in session.rrd, each finger's contact plot has the series
    "limit 0.4·μ·normal (planner)" at 0.4·μ × the planned normal force."""
    from graspgait.models.task import Task
    from graspgait.planner.grasp import PlannerOptions, plan_grasp_gait
    from graspgait.validate.replay import replay as run_replay

    from conftest import SMALL_ELEMENTS

    plan = plan_grasp_gait(Task(), PlannerOptions(elements=SMALL_ELEMENTS, friction_margin=FRICTION_MARGIN))
    assert plan.ok, plan.message
    assert plan.planner.friction_margin == FRICTION_MARGIN
    paths = write_logs(compute_report(plan, run_replay(plan)), tmp_path, figure=False)
    mu = plan.task.friction_coefficient
    msgs, _ = _read(paths["mcap"])
    for topic in ("/plan/contact", "/sim/contact"):
        rows = [m[4] for m in msgs if m[0] == topic]
        for i in (1, 2):
            normal, mu_normal, limit = (np.array([getattr(r, f"finger{i}_{q}") for r in rows])
                                        for q in ("normal_N", "mu_normal_N", "friction_limit_N"))
            np.testing.assert_allclose(mu_normal, mu * normal, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(limit, FRICTION_MARGIN * np.maximum(mu_normal, 0.0), rtol=1e-12, atol=1e-12)
            assert np.count_nonzero(normal > 0.1) > 100, (topic, i)  # the limit is drawn where it matters
    recording = read_rrd_content(paths["rrd"]).stores["recording"]
    for i in (1, 2):
        entity = f"/plots/contact/finger{i}"
        names = dict(recording[(entity, "SeriesLines:names", True)].values)["[]"].tolist()
        assert names[0] == "normal plan" and names[-1] == f"limit {FRICTION_MARGIN:g}·μ·normal (planner)", names
        assert not [n for n in names if "0.6" in n], names
        scalars = dict(recording[(entity, "Scalars:scalars", False)].values)
        assert set(scalars["#len"].tolist()) == {len(names)}
        table = scalars["[]"].reshape(-1, len(names))
        assert table.shape[0] > 100 and np.count_nonzero(table[:, 0] > 0.1) > 100
        np.testing.assert_allclose(table[:, -1], FRICTION_MARGIN * mu * np.maximum(table[:, 0], 0.0),
                                   rtol=1e-12, atol=1e-12)


def test_real_pipeline_logs(default_plan, tmp_path):
    """The default task planned, replayed in MuJoCo and logged: the files pass the rerun checks."""
    from graspgait.validate.replay import replay as run_replay

    plan = default_plan
    rep = run_replay(plan)
    report = compute_report(plan, rep)
    json.dumps(report.to_dict())
    paths = write_logs(report, tmp_path)
    for args in (["mcap", "check", str(paths["mcap"])], ["rrd", "verify", str(paths["rrd"])]):
        r = subprocess.run([_rerun(), *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
    msgs, _ = _read(paths["mcap"])
    n = sum(1 for m in msgs if m[0] == "/sim/state")
    assert n == len(_kept(plan, rep, "/sim/state"))
