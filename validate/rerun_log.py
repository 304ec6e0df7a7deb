"""session.rrd: the replay as a Rerun recording with a default blueprint.

Everything time-varying is sent with `send_columns` on the duration timeline `sim_time` (simulated
time since the start of the run): plots at mcap_log.LOG_RATE_HZ, the scene at mcap_log.SCENE_RATE_HZ.

Entity tree (the blueprint's views are rooted at these):

    scene/disk            Transform3D (simulated φ about z) + body/ (cylinder) + mark/ (red radius)
    scene/disk_plan       Transform3D (planned φ) + mark/ (translucent radius: the plan's ghost)
    scene/workspace       the two workspace cones (half-angle α about θ = 0 and θ = π)
    scene/fingers/sim     the two finger tips as simulated;  scene/fingers/plan  the planned ghost
    scene/forces/sim      contact-force arrows ending at the contact point; scene/forces/plan  planned
    plots/angles          paper Fig. 5(a): φ, θ1, θ2 − π in degrees, plan and MuJoCo
    plots/velocities      paper Fig. 5(b): φ̇, θ̇1, θ̇2 in deg/s, plan and MuJoCo
    plots/tracking_error  φ error (deg), finger position errors (mm)
    plots/contact/finger1, plots/contact/finger2   normal, |tangential| and μ·normal (N), sim and plan
    plots/feedback        the tracking servos' force u1x..u2y (N), beside the feedforward (tracking only)
    modes/planned         StateChange lane of the planned mode (D1/D2, which finger holds the disk)
    modes/contact         StateChange lanes of the observed contacts of finger 1 and finger 2
    events                TextLog: contact make/break, planned switches, switch-timing errors, verdict
    report                TextDocument: the report's metrics against their thresholds
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import rerun as rr  # imported with the module: its ~0.3 s import is not part of writing a log

from graspgait.models import palette
from graspgait.models.files import atomic_path
from graspgait.models.state import FINGER, PHI, PHI_DOT, THETA_COLS, contact_components
from graspgait.planner.planfile import Plan
from graspgait.validate.events import ERROR, INFO, WARNING, event_log
from graspgait.validate.mcap_log import FORCE_SCALE_M_PER_N, LOG_RATE_HZ, SCENE_RATE_HZ, _tip_diameter, logged_indices
from graspgait.validate.metrics import Report
from graspgait.validate.types import Replay

APPLICATION_ID = "graspgait"
TIMELINE = "sim_time"

_PLAN_W, _SIM_W = 2.5, 1.5
_RGB = {k: palette.rgba8(c)[:3] for k, c in palette.CURVE.items()}
_FINGER_RGB = tuple(palette.rgba8(palette.FINGER[i])[:3] for i in (1, 2))
_GHOST_A = palette.rgba8(palette.with_alpha(palette.DISK, palette.GHOST_ALPHA))[3]
_DISK_RGB, _MARK_RGB = palette.rgba8(palette.DISK)[:3], palette.rgba8(palette.DISK_MARK)[:3]
_FORCE_RGB = palette.rgba8(palette.CONTACT_FORCE)[:3]
_NEUTRAL_RGB = palette.rgba8(palette.NEUTRAL)[:3]
_LEVEL = {INFO: "INFO", WARNING: "WARN", ERROR: "ERROR"}


def _light(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    return palette.rgba8(palette.lighter(tuple(c / 255 for c in rgb) + (1.0,)))[:3]


def _recording_id(plan: Plan, replay: Replay) -> str:
    """A recording id derived from the data, so identical runs carry the same id."""
    h = uuid.uuid5(uuid.NAMESPACE_URL, "graspgait:" + ",".join(
        f"{v:.9g}" for v in (replay.t.size, replay.timestep_s, *plan.switch_times, *replay.x_sim[-1],
                             *replay.x_sim[replay.t.size // 2], plan.cost)))
    return str(h)


def _blueprint(feedback: bool = False):
    import rerun.blueprint as rrb

    R = 1.0  # the camera distance below is in disk radii
    scene = rrb.Spatial3DView(origin="scene", name="Scene (top view; ghost = plan)",
                              eye_controls=rrb.EyeControls3D(position=(0.0, -0.01, 4.5 * R), look_target=(0, 0, 0),
                                                             eye_up=(0, 1, 0)))
    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="plots/angles", name="Fig. 5(a): φ, θ1, θ2 − π (deg)"),
        rrb.TimeSeriesView(origin="plots/velocities", name="Fig. 5(b): φ̇, θ̇1, θ̇2 (deg/s)"),
        rrb.TimeSeriesView(origin="plots/tracking_error", name="Tracking error (sim − plan)"),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="plots/contact/finger1", name="Finger 1 contact force vs friction cone (N)"),
            rrb.TimeSeriesView(origin="plots/contact/finger2", name="Finger 2 contact force vs friction cone (N)"),
        ),
        *([rrb.TimeSeriesView(origin="plots/feedback", name="Forces: feedforward and tracking feedback (N)")]
          if feedback else []),
        row_shares=[3, 3, 2, 3] + ([2] if feedback else []),
    )
    left = rrb.Vertical(
        scene,
        rrb.StateTimelineView(origin="modes", name="Modes and contacts"),
        rrb.Tabs(rrb.TextLogView(origin="events", name="Contact events"),
                 rrb.TextDocumentView(origin="report", name="Report")),
        row_shares=[5, 2, 3],
    )
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[2, 3]),
                         rrb.TimePanel(timeline=TIMELINE), collapse_panels=False)


def _series(rec, rr, path: str, t: np.ndarray, values: np.ndarray, names: list[str], colors: list, widths: list):
    """One entity with several scalar series (one per column), styled once (static)."""
    n, m = values.shape
    rec.log(path, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)
    rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, float).ravel())
                     .partition(np.full(n, m)))


def _report_markdown(report: Report) -> str:
    lines = [f"# graspgait replay: {'OK' if report.passed else 'FAILED'}", "",
             "| metric | value | threshold | passed |", "|---|---|---|---|"]
    for k, v in report.metrics.items():
        val = f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)
        lines.append(f"| {k} | {val} | {report.thresholds.get(k, '')} | {report.checks.get(k, '')} |")
    if report.switch_events:
        lines += ["", "| planned (s) | observed (s) | finger | kind | error (ms) |", "|---|---|---|---|---|"]
        for e in report.switch_events:
            obs, err = e["observed_time_s"], e["error_ms"]
            lines.append(f"| {e['planned_time_s']:.4f} | {'' if obs is None else f'{obs:.4f}'} | "
                         f"{e['finger']} | {e['kind']} | {'' if err is None else f'{err:+.2f}'} |")
    return "\n".join(lines) + "\n"


def write_rrd(plan: Plan, replay: Replay, report: Report | None, path: str | os.PathLike) -> None:
    """Write the Rerun recording of a replay to `path` (atomically), with its default blueprint.

    Args:
        plan: the plan that was replayed.
        replay: the replay's time series.
        report: the replay's Report (metrics, switch events), or None.
        path: output .rrd.
    """
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=_recording_id(plan, replay), send_properties=True)
        rec.save(str(tmp), default_blueprint=_blueprint(replay.u_feedback is not None))
        _log_all(rec, rr, plan, replay, report)
        rec.flush()
        rec.disconnect()


def _log_all(rec, rr, plan: Plan, replay: Replay, report: Report | None) -> None:
    task = plan.task
    R, alpha, mu = task.disk_radius_m, task.workspace_half_angle_rad, task.friction_coefficient
    deg = np.degrees

    # --- static scene -----------------------------------------------------------------------------
    rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("scene/disk/body", rr.Cylinders3D(lengths=[0.06], radii=[R], centers=[(0, 0, -0.03)],
                                              colors=[_DISK_RGB], fill_mode="solid"), static=True)
    rec.log("scene/disk/mark", rr.LineStrips3D([[(0, 0, 0.003), (R, 0, 0.003)]], radii=[0.015],
                                               colors=[_MARK_RGB], labels=["disk (sim)"]), static=True)
    rec.log("scene/disk_plan/mark", rr.LineStrips3D([[(0, 0, 0.006), (R, 0, 0.006)]], radii=[0.015],
                                                    colors=[_MARK_RGB + (_GHOST_A,)], labels=["disk (plan)"]), static=True)
    r_out = 1.35 * R
    strips, cols, labels = [], [], []
    for i, c in enumerate((0.0, math.pi)):
        arc = np.linspace(c - alpha, c + alpha, 25)
        pts = [(0, 0, 0)] + [(r_out * math.cos(a), r_out * math.sin(a), 0) for a in arc] + [(0, 0, 0)]
        strips.append(pts)
        cols.append(_FINGER_RGB[i] + (200,))
        labels.append(f"finger {i + 1} workspace ±{math.degrees(alpha):.0f}°")
    rec.log("scene/workspace", rr.LineStrips3D(strips, radii=[0.006], colors=cols, labels=labels), static=True)
    d = _tip_diameter(plan)
    rec.log("scene/fingers/sim", rr.Points3D.from_fields(radii=[d / 2] * 2, colors=[c + (255,) for c in _FINGER_RGB],
                                                        labels=["finger 1", "finger 2"]), static=True)
    rec.log("scene/fingers/plan", rr.Points3D.from_fields(radii=[d / 2] * 2,
                                                         colors=[c + (90,) for c in _FINGER_RGB]), static=True)
    rec.log("scene/forces/sim", rr.Arrows3D.from_fields(radii=[0.012] * 2, colors=[_FORCE_RGB] * 2), static=True)
    rec.log("scene/forces/plan", rr.Arrows3D.from_fields(radii=[0.012] * 2, colors=[_FORCE_RGB + (_GHOST_A,)] * 2),
            static=True)

    # --- time-varying scene at SCENE_RATE_HZ ---------------------------------------------------------
    isc = logged_indices(replay, SCENE_RATE_HZ)
    tsc = replay.t[isc]
    nsc = isc.size
    time_sc = [rr.TimeColumn(TIMELINE, duration=tsc)]
    for ent, phi in (("scene/disk", replay.x_sim[isc, 0]), ("scene/disk_plan", replay.x_plan[isc, 0])):
        q = np.zeros((nsc, 4))
        q[:, 2], q[:, 3] = np.sin(phi / 2), np.cos(phi / 2)
        rec.send_columns(ent, indexes=time_sc, columns=rr.Transform3D.columns(quaternion=q))
    two = np.full(nsc, 2)
    for kind, pos, force, x in (("sim", replay.finger_pos_sim, replay.contact_force_sim, replay.x_sim),
                                ("plan", replay.finger_pos_plan, replay.contact_force_plan, replay.x_plan)):
        p3 = np.zeros((nsc, 2, 3))
        p3[:, :, :2] = pos[isc]
        rec.send_columns(f"scene/fingers/{kind}", indexes=time_sc,
                         columns=rr.Points3D.columns(positions=p3.reshape(-1, 3)).partition(two))
        th = x[isc][:, THETA_COLS]
        f = force[isc].reshape(nsc, 2, 2) * FORCE_SCALE_M_PER_N
        v3 = np.zeros((nsc, 2, 3))
        v3[:, :, :2] = f
        o3 = np.zeros((nsc, 2, 3))
        o3[:, :, 0], o3[:, :, 1], o3[:, :, 2] = R * np.cos(th) - f[..., 0], R * np.sin(th) - f[..., 1], 0.05
        rec.send_columns(f"scene/forces/{kind}", indexes=time_sc,
                         columns=rr.Arrows3D.columns(vectors=v3.reshape(-1, 3), origins=o3.reshape(-1, 3))
                         .partition(two))

    # --- plots at LOG_RATE_HZ -------------------------------------------------------------------------
    ip = logged_indices(replay, LOG_RATE_HZ)
    tp = replay.t[ip]
    xp, xs = replay.x_plan[ip], replay.x_sim[ip]
    f1, f2 = FINGER[1], FINGER[2]
    ang = lambda x: deg(np.column_stack([x[:, PHI], x[:, f1.theta], x[:, f2.theta] - math.pi]))  # noqa: E731
    vel = lambda x: deg(x[:, [PHI_DOT, f1.theta_dot, f2.theta_dot]])  # noqa: E731
    for path, f, labels in (("plots/angles", ang, ("φ", "θ1", "θ2 − π")),
                            ("plots/velocities", vel, ("φ̇", "θ̇1", "θ̇2"))):
        a_p, a_s = f(xp), f(xs)
        vals = np.column_stack([a_p[:, 0], a_s[:, 0], a_p[:, 1], a_s[:, 1], a_p[:, 2], a_s[:, 2]])
        names = [f"{lab} {k}" for lab in labels for k in ("plan", "MuJoCo")]
        colors = [c for k in ("phi", "theta1", "theta2") for c in (_RGB[k], _light(_RGB[k]))]
        _series(rec, rr, path, tp, vals, names, colors, [_PLAN_W, _SIM_W] * 3)
    fe_mm = 1e3 * np.linalg.norm(replay.finger_pos_sim[ip] - replay.finger_pos_plan[ip], axis=-1)
    _series(rec, rr, "plots/tracking_error", tp,
            np.column_stack([deg(xs[:, 0] - xp[:, 0]), fe_mm]),
            ["φ error (deg)", "finger 1 position error (mm)", "finger 2 position error (mm)"],
            [_RGB["phi"], _FINGER_RGB[0], _FINGER_RGB[1]], [1.5] * 3)
    n_s, t_s = contact_components(replay.contact_force_sim[ip], xs[:, THETA_COLS])
    n_p, t_p = contact_components(replay.contact_force_plan[ip], xp[:, THETA_COLS])
    for i in (0, 1):
        _series(rec, rr, f"plots/contact/finger{i + 1}", tp,
                np.column_stack([n_p[:, i], n_s[:, i], np.abs(t_p[:, i]), np.abs(t_s[:, i]), mu * n_s[:, i]]),
                ["normal plan", "normal MuJoCo", "|tangential| plan", "|tangential| MuJoCo", "μ·normal MuJoCo"],
                [_FINGER_RGB[i], _light(_FINGER_RGB[i]), _MARK_RGB, _light(_MARK_RGB), _NEUTRAL_RGB],
                [_PLAN_W, _SIM_W, _PLAN_W, _SIM_W, 1.0])
    if replay.u_feedback is not None:  # the feedback force, kept apart from the feedforward one
        ff, fb = np.asarray(replay.u, float)[ip], np.asarray(replay.u_feedback, float)[ip]
        names = [f"{n} {k}" for n in ("u1x", "u1y", "u2x", "u2y") for k in ("feedforward", "feedback")]
        vals = np.column_stack([c for j in range(4) for c in (ff[:, j], fb[:, j])])
        colors = [c for j in range(4) for c in (_FINGER_RGB[j // 2], _light(_FINGER_RGB[j // 2]))]
        _series(rec, rr, "plots/feedback", tp, vals, names, colors, [_PLAN_W, _SIM_W] * 4)

    # --- modes, contacts, events, report ---------------------------------------------------------------
    starts = np.concatenate([[0.0], np.asarray(plan.switch_times, float)])
    rec.send_columns("modes/planned", indexes=[rr.TimeColumn(TIMELINE, duration=starts)],
                     columns=rr.StateChange.columns(
                         state=[f"{m}: finger {task.contact_finger(i)} holds" for i, m in enumerate(task.modes)]))
    ic = np.asarray(replay.in_contact, bool)
    change = np.flatnonzero(np.any(ic[1:] != ic[:-1], axis=1)) + 1
    rows = np.concatenate([[0], change])
    states = [f"finger {j + 1}: {'contact' if ic[r, j] else 'free'}" for r in rows for j in (0, 1)]
    rec.send_columns("modes/contact", indexes=[rr.TimeColumn(TIMELINE, duration=replay.t[rows])],
                     columns=rr.StateChange.columns(state=states).partition(np.full(rows.size, 2)))

    if report is not None:
        rec.log("report", rr.TextDocument(_report_markdown(report), media_type="text/markdown"), static=True)
    ev = event_log(plan, replay, report)
    rec.send_columns("events", indexes=[rr.TimeColumn(TIMELINE, duration=np.array([e.time_s for e in ev]))],
                     columns=rr.TextLog.columns(text=[e.text for e in ev], level=[_LEVEL[e.level] for e in ev]))


def _rerun_executable() -> str | None:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else shutil.which("rerun")


def spawn_viewer(path: str | os.PathLike) -> str:
    """Open a Rerun viewer on `path` when one can be started here; return a plain message saying what happened."""
    path = Path(path)
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) and sys.platform.startswith("linux"):
        return (f"no viewer started: no display here (DISPLAY and WAYLAND_DISPLAY are unset); "
                f"open it elsewhere with: rerun {path}")
    exe = _rerun_executable()
    if exe is None:
        return f"no viewer started: the rerun executable was not found; install rerun-sdk and run: rerun {path}"
    try:
        subprocess.Popen([exe, str(path)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as e:
        return f"no viewer started: {exe} could not be run ({e.strerror}); run: rerun {path}"
    return f"started a Rerun viewer on {path}"
