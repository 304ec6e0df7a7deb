"""session.rrd: the replay as a Rerun recording with a default blueprint.

Everything time-varying is sent with `send_columns` on the duration timeline `sim_time` (simulated
time since the start of the run): plots at mcap_log.LOG_RATE_HZ with each plot's envelope (every peak
of every curve, `scene.logged_indices`), the scene at mcap_log.SCENE_RATE_HZ.
The same replay gives a file of the same content as Rerun's reader reads it back (entities, components,
values, timelines, static data and the blueprint): the recording id is derived from the logged data,
view and container ids from their place in the layout, and no wall-clock start time is sent. The bytes
are Rerun's own and differ between writes (it draws row and chunk ids from the clock).

Entity tree (the blueprint's views are rooted at these):

    scene/disk            Transform3D (simulated φ about z) + body/ (flat mesh) + mark/ (vermillion radius)
    scene/disk_plan       Transform3D (planned φ) + mark/ (thin light radius: the plan's ghost)
    scene/workspace       the two workspace cones (outlines, translucent fills, labels)
    scene/fingers/sim     the two finger tips as simulated (drawn enlarged, in UI points), over
    scene/fingers/outline a light disc each
    scene/fingers/plan    rings round the planned tip positions (the plan's ghost)
    scene/forces/sim      contact-force arrows ending at the contact point; scene/forces/plan  planned
    scene/forces/feedback feedback-force arrows at the tips (only when the replay has feedback)
    plots/angles          paper Fig. 5(a): φ, θ1, θ2 − π in degrees, plan and MuJoCo
    plots/velocities      paper Fig. 5(b): dφ/dt, dθ1/dt, dθ2/dt in deg/s, plan and MuJoCo
    plots/tracking_error/angles    φ, θ1, θ2 errors (deg)
    plots/tracking_error/position  finger position errors (mm)
    plots/contact/finger1, plots/contact/finger2   normal, |tangential| (N), plan and MuJoCo, and the
                          friction limit the planner used (margin × μ × planned normal)
    plots/feedback/finger1, plots/feedback/finger2   |feedforward| and |feedback| force of each finger (N),
                          only when the replay has feedback
    modes/planned         StateChange lane of the planned mode (D1/D2, which finger holds the disk)
    modes/contact/finger1, modes/contact/finger2   the observed contact of each finger
    events                TextLog: contact make/break, planned switches, switch-timing errors, verdict
    report                TextDocument: the report's metrics against their thresholds
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import rerun as rr  # imported with the module: its slow import is not part of writing a log

from graspgait.models import geometry, palette
from graspgait.models.files import atomic_path
from graspgait.models.state import FINGER, FINGERS, PHI, PHI_DOT, THETA_COLS, contact_components, finger_magnitudes
from graspgait.planner.planfile import Plan
from graspgait.validate import scene
from graspgait.validate.events import ERROR, INFO, WARNING, event_log
from graspgait.validate.mcap_log import LOG_RATE_HZ, SCENE_RATE_HZ
from graspgait.validate.scene import logged_indices
from graspgait.validate.metrics import Report
from graspgait.validate.types import Replay

APPLICATION_ID = "graspgait"
TIMELINE = "sim_time"

_PLAN_W, _SIM_W = 3.0, 1.5  # plot line widths (UI points): the plan thick, MuJoCo thin on top of it
_TIP_UI_RADIUS = 7.0  # finger tips, UI points: visible whatever the zoom (the view's name says so)
_ARROW_UI_RADIUS = 2.5
_LEVEL = {INFO: "INFO", WARNING: "WARN", ERROR: "ERROR"}

# Plot legends sit in a top corner of each plot. Each plot's axis range leaves the legend's corner free
# of curves: the legend's size in the default layout at 1920x1080 (Rerun's legend: LEGEND_ROW_PX per
# entry, LEGEND_CHAR_PX per character of the longest name plus LEGEND_PAD_PX, measured in headless
# screenshots) over the plot's size there, and the top corner whose box needs less headroom is used.
LEGEND_ROW_PX = 22.5
LEGEND_CHAR_PX = 7.0
LEGEND_PAD_PX = 44.0
LAYOUT_PX = (1920, 990)  # the viewport at 1080p below the top bar, above the collapsed time panel
LEFT_COLUMN_SHARE = 0.4  # scene, lanes and event log left; a 2 x 3 grid of plots right (2 x 4 with feedback)
PLOT_FRAME_PX = (60.0, 52.0)  # a plot view's y-axis labels (width) and title bar + time axis (height)
TIME_AXIS_PAD_PX = 28.0  # room beyond each end of the run for half a time label ("+10s")
SPIKE_QUANTILE = 0.99
"""A contact-force plot's axis fits the plan and this quantile of every sample: an impact spike at a
landing (under 1 % of the run) would otherwise squash the curves to a line; its peak is named instead."""


def _plot_px(rows: int) -> tuple[float, float]:
    """A plot's drawing area (px) in the default layout with `rows` rows of two plots."""
    w = LAYOUT_PX[0] * (1 - LEFT_COLUMN_SHARE) / 2 - PLOT_FRAME_PX[0]
    h = LAYOUT_PX[1] / rows - PLOT_FRAME_PX[1]
    return w, h


def _y_range(t: np.ndarray, values: np.ndarray, names: list[str], floor_zero: bool = False, rows: int = 3,
             top: float | None = None):
    """(lo, hi) showing every value (those above `top` drawn off scale) with the legend's top corner free
    of curves, and that corner."""
    v = np.asarray(values, float).reshape(len(t), -1)
    if top is not None:
        v = np.minimum(v, top)
    lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
    if floor_zero:
        lo = min(lo, 0.0)
    span = max(hi - lo, 1e-9)
    lo, hi = lo - 0.04 * span, hi + 0.06 * span
    w_px, h_px = _plot_px(rows)
    h_frac = min(0.7, (len(names) * LEGEND_ROW_PX + 10.0) / h_px)
    w_frac = min(1.0, (max(map(len, names)) * LEGEND_CHAR_PX + LEGEND_PAD_PX) / w_px)
    t0, t1 = float(t[0]), float(t[-1])
    best = None
    for corner, inside in (("LeftTop", t <= t0 + w_frac * (t1 - t0)), ("RightTop", t >= t1 - w_frac * (t1 - t0))):
        top = float(np.nanmax(v[inside])) if inside.any() else lo
        # the legend box spans the top h_frac of [lo, hi']: hi' - top >= h_frac (hi' - lo)
        need = max(hi, (top + 0.03 * span - h_frac * lo) / (1.0 - h_frac))
        if best is None or need < best[1] - 1e-12:
            best = (corner, need)
    return lo, best[1], best[0]


def _rgb(c) -> tuple[int, int, int]:
    return palette.rgba8(c)[:3]


def _light(c, amount: float = 0.5) -> tuple[int, int, int]:
    return _rgb(palette.lighter(c, amount))


def _deterministic_id(*parts: str) -> uuid.UUID:
    return uuid.uuid5(uuid.NAMESPACE_URL, "graspgait:" + ":".join(parts))


def _recording_id(plan: Plan, replay: Replay) -> str:
    """A recording id derived from the logged data, so identical runs carry the same id."""
    h = hashlib.sha256()
    ip = logged_indices(replay, LOG_RATE_HZ)
    for a in (replay.t[ip], replay.x_sim[ip], replay.x_plan[ip], replay.contact_force_sim[ip],
              np.asarray(plan.switch_times, float)):
        h.update(np.ascontiguousarray(a, float).tobytes())
    return str(uuid.UUID(bytes=h.digest()[:16], version=5))


def _time_axis(duration_s: float):
    """The whole run, with TIME_AXIS_PAD_PX either side so the end labels ("+0s", "+10s") are not cut."""
    import rerun.blueprint as rrb

    pad_s = duration_s * TIME_AXIS_PAD_PX / _plot_px(3)[0]
    return rrb.TimeAxis(view_range=rr.TimeRange(start=rr.TimeRangeBoundary.absolute(seconds=-pad_s),
                                                end=rr.TimeRangeBoundary.absolute(seconds=duration_s + pad_s)))


def _blueprint(ranges: dict[str, tuple[float, float, str, str]], feedback: bool, duration_s: float):
    import rerun.blueprint as rrb

    def ts(origin: str, name: str):
        lo, hi, corner, note = ranges[origin]
        return rrb.TimeSeriesView(origin=origin, name=name + note, axis_y=rrb.ScalarAxis(range=(lo, hi)),
                                  axis_x=_time_axis(duration_s),
                                  plot_legend=rrb.PlotLegend(getattr(rrb.Corner2D, corner), visible=True))

    scene_view = rrb.Spatial3DView(
        origin="scene", name="Scene from above: disk and cones to scale, tips enlarged; rings = plan",
        eye_controls=rrb.EyeControls3D(position=(0.0, -0.001, 2.9), look_target=(0.0, 0.0, 0.0), eye_up=(0, 1, 0)),
        line_grid=rrb.LineGrid3D(visible=False))
    contact = [ts(f"plots/contact/finger{i}", f"Finger {i} contact force (N)") for i in FINGERS]
    grid = [ts("plots/angles", "Fig. 5(a): φ, θ1, θ2 − π (deg)"),
            ts("plots/velocities", "Fig. 5(b): dφ/dt, dθ1/dt, dθ2/dt (deg/s)"),
            ts("plots/tracking_error/angles", "Tracking error, angles (deg): MuJoCo − plan"),
            ts("plots/tracking_error/position", "Tracking error, finger positions (mm)"), *contact]
    if feedback:  # eight panels: the 2 x 4 grid is full
        grid += [ts(f"plots/feedback/finger{i}", f"Finger {i} force: feedforward and feedback (N)") for i in FINGERS]
    right = rrb.Grid(*grid, grid_columns=2)
    left = rrb.Vertical(
        scene_view,
        rrb.StateTimelineView(origin="modes", name="Planned mode (which finger holds) and observed contacts",
                              time_view=_time_axis(duration_s)),
        rrb.Tabs(rrb.TextLogView(origin="events", name="Contact events"),
                 rrb.TextDocumentView(origin="report", name="Report")),
        row_shares=[6.0, 1.7, 2.3],
    )
    root = rrb.Horizontal(left, right, column_shares=[LEFT_COLUMN_SHARE, 1 - LEFT_COLUMN_SHARE])
    _fix_ids(root)
    return rrb.Blueprint(root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=TIMELINE, state="collapsed"))


def _fix_ids(node, path: str = "root") -> None:
    """Give every container and view an id derived from its place in the layout (the SDK draws uuid4s)."""
    node.id = _deterministic_id("blueprint", path)
    for k, child in enumerate(getattr(node, "contents", None) or ()):
        if hasattr(child, "id"):
            _fix_ids(child, f"{path}/{k}")


def _series(rec, path: str, t: np.ndarray, values: np.ndarray, names: list[str], colors: list, widths: list):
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

    The file is Rerun's own; the same plan, replay and report give the same content (module docstring).

    Args:
        plan: the plan that was replayed.
        replay: the replay's time series (an optional `u_feedback` (n, 4) N series is drawn too).
        report: the replay's Report (metrics, switch events), or None.
        path: output .rrd.
    """
    rec_id = _recording_id(plan, replay)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rec_id, send_properties=False)
        ranges = _log_all(rec, plan, replay, report, dry_run=True)
        rec.save(str(tmp), default_blueprint=_blueprint(ranges, scene.feedback_force(replay) is not None,
                                                               float(plan.task.duration_s)))
        rec.send_recording_name(f"graspgait replay: modes {'-'.join(plan.modes)}, "
                                f"α = {math.degrees(plan.task.workspace_half_angle_rad):g}°")
        _log_all(rec, plan, replay, report)
        _flush(rec, path, tmp)
        rec.disconnect()


FLUSH_POLL_S = 0.5
FLUSH_TIMEOUT_S = 300.0
"""How long writing the recording may take once everything is logged (the default run's takes well under
a second); Rerun's file writer is asked in FLUSH_POLL_S steps, so a writer that died is noticed at once."""


def _flush(rec, path, tmp) -> None:
    """Wait until Rerun has written everything to `tmp`; its writer failing (a full disk: it only logs
    that, and a plain flush then waits for ever) is an OSError that names `path` and the cause."""
    import errno
    import time

    deadline = time.monotonic() + FLUSH_TIMEOUT_S
    while True:
        try:
            rec.flush(timeout_sec=FLUSH_POLL_S)
            return
        except RuntimeError as e:
            text = str(e)
            if "time" in text.lower() and "out" in text.lower() and time.monotonic() < deadline:
                continue
            try:
                full = os.statvfs(os.path.dirname(os.path.abspath(tmp))).f_bavail == 0
            except (OSError, AttributeError):
                full = False
            rec.disconnect()
            if full:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
            raise OSError(errno.EIO, f"Rerun could not write it ({text.splitlines()[0] if text else 'its writer stopped'})",
                          str(path)) from None


def _log_all(rec, plan: Plan, replay: Replay, report: Report | None, dry_run: bool = False):
    """Log everything; with dry_run, log nothing and return the plots' axis ranges (for the blueprint)."""
    task = plan.task
    R = task.disk_radius_m
    deg = np.degrees
    ranges: dict[str, tuple[float, float]] = {}
    fb = scene.feedback_force(replay)

    xp, xs = replay.x_plan, replay.x_sim
    f1, f2 = FINGER[1], FINGER[2]

    # --- plots: each series at every replay sample, logged as its envelope at LOG_RATE_HZ ----------------
    def plot(path, vals, names, colors, widths, floor_zero=False, body_cols=None):
        """Log one plot; with body_cols, its axis fits those columns and the others' bulk (a spike
        shorter than SPIKE_QUANTILE of the run goes off scale, and the title says where)."""
        keep = logged_indices(replay, LOG_RATE_HZ, vals)
        top = None
        if body_cols is not None:
            top = max(float(np.nanmax(vals[:, body_cols])), float(np.nanquantile(vals, SPIKE_QUANTILE)))
        lo, hi, corner = _y_range(replay.t[keep], vals[keep], names, floor_zero, rows=3 if fb is None else 4, top=top)
        peak, at = float(np.nanmax(vals)), int(np.nanargmax(np.nanmax(vals, axis=1)))
        note = f"; peak {peak:.3g} at {replay.t[at]:.3f} s off scale" if peak > hi else ""
        ranges[path] = (lo, hi, corner, note)
        if not dry_run:
            _series(rec, path, replay.t[keep], vals[keep], names, colors, widths)

    ang = lambda x: deg(np.column_stack([x[:, PHI], x[:, f1.theta], x[:, f2.theta] - math.pi]))  # noqa: E731
    vel = lambda x: deg(x[:, [PHI_DOT, f1.theta_dot, f2.theta_dot]])  # noqa: E731
    curve_colours = [palette.CURVE[k] for k in ("phi", "theta1", "theta2")]
    for path, f, labels in (("plots/angles", ang, ("φ", "θ1", "θ2 − π")),
                            ("plots/velocities", vel, ("dφ/dt", "dθ1/dt", "dθ2/dt"))):
        a_p, a_s = f(xp), f(xs)
        vals = np.column_stack([a_p[:, 0], a_s[:, 0], a_p[:, 1], a_s[:, 1], a_p[:, 2], a_s[:, 2]])
        names = [f"{lab} {k}" for lab in labels for k in ("plan", "MuJoCo")]
        colors = [c for base in curve_colours for c in (_rgb(base), _light(base, 0.55))]
        plot(path, vals, names, colors, [_PLAN_W, _SIM_W] * 3)
    err = deg(np.column_stack([xs[:, PHI] - xp[:, PHI], xs[:, f1.theta] - xp[:, f1.theta],
                               xs[:, f2.theta] - xp[:, f2.theta]]))
    plot("plots/tracking_error/angles", err, ["φ error", "θ1 error", "θ2 error"],
         [_rgb(c) for c in curve_colours], [1.5] * 3)
    n = replay.t.size
    fe_mm = 1e3 * finger_magnitudes(replay.finger_pos_sim.reshape(n, 4) - replay.finger_pos_plan.reshape(n, 4))
    plot("plots/tracking_error/position", fe_mm, ["finger 1", "finger 2"],
         [_rgb(palette.FINGER[i]) for i in FINGERS], [1.5] * 2, floor_zero=True)
    n_s, t_s = contact_components(replay.contact_force_sim, xs[:, THETA_COLS])
    n_p, t_p = contact_components(replay.contact_force_plan, xp[:, THETA_COLS])
    limit = scene.friction_limit_coefficient(plan)
    for i in (0, 1):
        cols = [n_p[:, i], n_s[:, i], np.abs(t_p[:, i]), np.abs(t_s[:, i])]
        names = ["normal plan", "normal MuJoCo", "|tangential| plan", "|tangential| MuJoCo"]
        fc, tc = palette.FINGER[i + 1], palette.CONTACT_FORCE
        colors = [_rgb(fc), _light(fc, 0.55), _rgb(tc), _light(tc, 0.55)]
        widths = [_PLAN_W, _SIM_W, _PLAN_W, _SIM_W]
        if limit is not None:
            margin = scene.friction_margin(plan)
            cols.append(limit * np.maximum(n_p[:, i], 0.0))
            names.append(f"limit {margin:g}·μ·normal (planner)")
            colors.append(_rgb(palette.LIMIT))
            widths.append(1.2)
        plot(f"plots/contact/finger{i + 1}", np.column_stack(cols), names, colors, widths, floor_zero=True,
             body_cols=[0, 2] + ([4] if limit is not None else []))  # the plan's curves and its limit
    if fb is not None:  # each finger's |feedforward| beside its |feedback| force, one panel per finger
        mag, ff = finger_magnitudes(fb), finger_magnitudes(replay.u)
        for k, i in enumerate(FINGERS):
            plot(f"plots/feedback/finger{i}", np.column_stack([ff[:, k], mag[:, k]]),
                 [f"finger {i} feedforward", f"finger {i} feedback"],
                 [_rgb(palette.FINGER[i]), _rgb(palette.FEEDBACK_FORCE)], [_PLAN_W, 1.5], floor_zero=True)
    if dry_run:
        return ranges

    # --- static scene ---------------------------------------------------------------------------------
    rec.log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rim = geometry.rim_xy(R)
    disk_v = np.vstack([[0.0, 0.0], rim])
    disk_t = [(0, 1 + k, 1 + (k + 1) % len(rim)) for k in range(len(rim))]
    rec.log("scene/disk/body", rr.Mesh3D(vertex_positions=np.column_stack([disk_v, np.zeros(len(disk_v))]),
                                         triangle_indices=disk_t, albedo_factor=_rgb(palette.DISK)), static=True)
    rec.log("scene/disk/mark", rr.LineStrips3D([[(0, 0, 0.002 * R), (R, 0, 0.002 * R)]], radii=[0.018 * R],
                                               colors=[_rgb(palette.DISK_MARK)]), static=True)
    rec.log("scene/disk_plan/mark", rr.LineStrips3D([[(0, 0, 0.004 * R), (R, 0, 0.004 * R)]],
                                                    radii=[rr.Radius.ui_points(1.0)],
                                                    colors=[_light(palette.DISK_MARK, 0.75)]), static=True)
    strips, cols, label_pos, labels, label_cols = [], [], [], [], []
    verts, vcols, tris = [], [], []
    for i in FINGERS:  # below the disk (z < 0): the disk hides the cones' inner part
        out = geometry.cone_outline_xy(task, i)
        strips.append(np.column_stack([out, np.full(len(out), -0.01 * R)]))
        cols.append(_rgb(palette.FINGER[i]))
        fan = geometry.cone_fan_triangles_xy(task, i).reshape(-1, 2)
        base = len(verts)
        verts += [(x, y, -0.02 * R) for x, y in fan]
        # opaque in Rerun: the finger colour darkened toward the background, so the bright tips stand out
        vcols += [palette.rgba8(palette.mix(palette.FINGER[i], palette.DARK_BACKGROUND, 0.6))] * len(fan)
        tris += [(base + 3 * k, base + 3 * k + 1, base + 3 * k + 2) for k in range(len(fan) // 3)]
        label_pos.append(geometry.cone_label_xy(task, i) + (0.0,))
        labels.append(f"finger {i} workspace ±{math.degrees(task.workspace_half_angle_rad):.0f}°")
        label_cols.append(_rgb(palette.FINGER[i]))
    rec.log("scene/workspace/edges", rr.LineStrips3D(strips, radii=[rr.Radius.ui_points(1.5)], colors=cols),
            static=True)
    rec.log("scene/workspace/fill", rr.Mesh3D(vertex_positions=verts, vertex_colors=vcols, triangle_indices=tris),
            static=True)
    rec.log("scene/workspace/labels", rr.Points3D(label_pos, radii=[rr.Radius.ui_points(0.5)], colors=label_cols,
                                                  labels=labels, show_labels=True), static=True)
    rec.log("scene/fingers/sim", rr.Points3D.from_fields(radii=[rr.Radius.ui_points(_TIP_UI_RADIUS)] * 2,
                                                        colors=[_rgb(palette.FINGER[i]) for i in FINGERS],
                                                        show_labels=False), static=True)
    # a light disc under each tip: the tip reads against the disk, its cone and the background alike
    rec.log("scene/fingers/outline", rr.Points3D.from_fields(radii=[rr.Radius.ui_points(_TIP_UI_RADIUS + 2.5)] * 2,
                                                            colors=[(245, 245, 245)] * 2), static=True)
    rec.log("scene/fingers/plan", rr.LineStrips3D.from_fields(radii=[rr.Radius.ui_points(1.2)] * 2,
                                                             colors=[_light(palette.FINGER[i], 0.45)
                                                                     for i in FINGERS]), static=True)
    force_colours = {"sim": _rgb(palette.CONTACT_FORCE), "plan": _light(palette.CONTACT_FORCE, 0.6)}
    for kind, c in force_colours.items():
        rec.log(f"scene/forces/{kind}", rr.Arrows3D.from_fields(radii=[rr.Radius.ui_points(_ARROW_UI_RADIUS)] * 2,
                                                               colors=[c] * 2), static=True)

    # --- time-varying scene at SCENE_RATE_HZ ----------------------------------------------------------
    isc = logged_indices(replay, SCENE_RATE_HZ)
    tsc = replay.t[isc]
    nsc = isc.size
    time_sc = [rr.TimeColumn(TIMELINE, duration=tsc)]
    for ent, phi in (("scene/disk", replay.x_sim[isc, PHI]), ("scene/disk_plan", replay.x_plan[isc, PHI])):
        rec.send_columns(ent, indexes=time_sc, columns=rr.Transform3D.columns(quaternion=geometry.yaw_quaternion(phi)))
    two = np.full(nsc, 2)
    scale = scene.force_scale_m_per_N(plan, replay)
    p3 = np.zeros((nsc, 2, 3))
    p3[:, :, :2] = replay.finger_pos_sim[isc]
    p3[:, :, 2] = 0.01 * R
    rec.send_columns("scene/fingers/sim", indexes=time_sc,
                     columns=rr.Points3D.columns(positions=p3.reshape(-1, 3)).partition(two))
    p3[:, :, 2] = 0.006 * R
    rec.send_columns("scene/fingers/outline", indexes=time_sc,
                     columns=rr.Points3D.columns(positions=p3.reshape(-1, 3)).partition(two))
    ring_r = 1.7 * geometry.tip_draw_radius_m(task)
    rings = geometry.ring_xy(replay.finger_pos_plan[isc], ring_r)  # (n, 2, k, 2)
    r3 = np.concatenate([rings, np.full(rings.shape[:-1] + (1,), 0.012 * R)], axis=-1)
    k = r3.shape[2]
    rec.send_columns("scene/fingers/plan", indexes=time_sc,
                     columns=rr.LineStrips3D.columns(strips=list(r3.reshape(-1, k, 3))).partition(two))
    for kind, force, x in (("sim", replay.contact_force_sim, replay.x_sim),
                           ("plan", replay.contact_force_plan, replay.x_plan)):
        head = geometry.contact_points_xy(R, x[isc][:, THETA_COLS])
        poses = geometry.arrow_poses(head, force[isc].reshape(nsc, 2, 2) * scale)
        v3, o3 = np.zeros((nsc, 2, 3)), np.full((nsc, 2, 3), 0.02 * R)
        v3[..., :2] = force[isc].reshape(nsc, 2, 2) * scale
        o3[..., :2] = poses["tail"]
        rec.send_columns(f"scene/forces/{kind}", indexes=time_sc,
                         columns=rr.Arrows3D.columns(vectors=v3.reshape(-1, 3), origins=o3.reshape(-1, 3))
                         .partition(two))
    if fb is not None:
        rec.log("scene/forces/feedback", rr.Arrows3D.from_fields(
            radii=[rr.Radius.ui_points(_ARROW_UI_RADIUS)] * 2, colors=[_rgb(palette.FEEDBACK_FORCE)] * 2), static=True)
        v3, o3 = np.zeros((nsc, 2, 3)), np.full((nsc, 2, 3), 0.03 * R)
        v3[..., :2] = fb[isc].reshape(nsc, 2, 2) * scale
        o3[..., :2] = replay.finger_pos_sim[isc]
        rec.send_columns("scene/forces/feedback", indexes=time_sc,
                         columns=rr.Arrows3D.columns(vectors=v3.reshape(-1, 3), origins=o3.reshape(-1, 3))
                         .partition(two))

    # --- modes, contacts, events, report ---------------------------------------------------------------
    labels, colours = scene.mode_states(task)
    rec.log("modes/planned", rr.StateConfiguration(values=labels, colors=[palette.rgba32(c) for c in colours]),
            static=True)
    starts = np.concatenate([[0.0], np.asarray(plan.switch_times, float)])
    rec.send_columns("modes/planned", indexes=[rr.TimeColumn(TIMELINE, duration=starts)],
                     columns=rr.StateChange.columns(state=[scene.mode_label(task, j) for j in range(starts.size)]))
    ic = np.asarray(replay.in_contact, bool)
    for j, i in enumerate(FINGERS):
        ent = f"modes/contact/finger{i}"
        rec.log(ent, rr.StateConfiguration(
            values=list(scene.CONTACT_STATES), labels=[f"finger {i}: {s}" for s in scene.CONTACT_STATES],
            colors=[palette.rgba32(scene.contact_state_colour(i, s)) for s in scene.CONTACT_STATES]), static=True)
        rows = np.concatenate([[0], np.flatnonzero(ic[1:, j] != ic[:-1, j]) + 1])
        rec.send_columns(ent, indexes=[rr.TimeColumn(TIMELINE, duration=replay.t[rows])],
                         columns=rr.StateChange.columns(state=["contact" if ic[r, j] else "free" for r in rows]))

    if report is not None:
        rec.log("report", rr.TextDocument(_report_markdown(report), media_type="text/markdown"), static=True)
    ev = event_log(plan, replay, report)
    rec.send_columns("events", indexes=[rr.TimeColumn(TIMELINE, duration=np.array([e.time_s for e in ev]))],
                     columns=rr.TextLog.columns(text=[e.text for e in ev], level=[_LEVEL[e.level] for e in ev]))
    return ranges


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
