"""foxglove_layout.json: a Foxglove layout for sim.mcap (Layouts → Import from file).

Beside a 3D view: the 3D panel shows the scene topics (/scene/static, /scene/dynamic) from above with
the frame axes and labels hidden; Plot panels show paper Figure 5 (a) and (b), plan and MuJoCo, the
finger position tracking error and each finger's feedforward and feedback force (one layout for both
control modes: open loop the feedback is 0), in the palette's colours with the legend beside the plot;
a State Transitions panel shows the planned mode by name (D1/D2) and each finger's contact over the
whole run; a Log panel shows /events. The layout cannot choose Foxglove's clock format (an app
setting, not part of a layout): the playback bar and the log read seconds with Settings → Time format. The JSON is
what Foxglove's "Export layout" writes (configById, layout tree, globals), checked by
tests/test_logs.py against the topics and fields of the MCAP.
"""

from __future__ import annotations

import json
import math
import os

from graspgait.models import geometry, palette
from graspgait.models.state import FINGERS
from graspgait.models.files import atomic_write_text
from graspgait.planner.planfile import Plan

LAYOUT_NAME = "foxglove_layout.json"
SCENE_TOPICS_SHOWN = ("/scene/static", "/scene/dynamic")
POINT_TOPICS_HIDDEN = ("/points/fingers", "/points/disk", "/points/disk_plan", "/points/workspace")
FOXGLOVE_FOVY_DEG = 45.0  # the 3D panel's default vertical field of view
CAMERA_MARGIN = 1.5
"""The 3D camera's distance over what just fits the drawn cones across the panel: room for the cones'
labels (Foxglove draws text at a fixed pixel size, centred on its anchor)."""
SCENE_SPLIT_PERCENT = 36
PANEL_ASPECT = 0.78 * SCENE_SPLIT_PERCENT / 50
"""Width over height of the 3D panel at 1920x1080 with Foxglove's data-source sidebar open (measured
about 745 x 960 px at a 50 % split, and its width scales with the split): the cones span the scene's
width, so the width decides the camera distance."""

def _plan_colour(c) -> str:
    """The plan's curve: the quantity's colour lightened. Foxglove draws every line alike, later ones on
    top: the MuJoCo curve, in the quantity's own colour, lies over the plan's and shows it where they part."""
    return palette.hex_rgb(palette.lighter(c, 0.55))


def _path(value: str, label: str, hexc: str) -> dict:
    return {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label, "color": hexc}


def _plot(title: str, series: list[tuple[str, str, tuple]]) -> dict:
    """Plan and MuJoCo of each (field, label, colour) of /plan/state and /sim/state."""
    paths = []
    for field, label, colour in series:
        for topic, who, hexc in (("/plan/state", "plan", _plan_colour(colour)),
                                 ("/sim/state", "MuJoCo", palette.hex_rgb(colour))):
            paths.append(_path(f"{topic}.{field}", f"{label} {who}", hexc))
    return _plot_of(title, paths)


def _plot_of(title: str, paths: list[dict]) -> dict:
    # the legend in a sidebar left of the plot: it never covers a curve
    return {"foxglovePanelTitle": title, "paths": paths, "showLegend": True, "legendDisplay": "left",
            "showPlotValuesInLegend": False, "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "xAxisVal": "timestamp", "sidebarDimension": 150}


def layout(plan: Plan) -> dict:
    """The layout for the sim.mcap of `plan` (its camera framed on the plan's task)."""
    task = plan.task
    reach = geometry.cone_draw_radius_m(task)
    distance = CAMERA_MARGIN * reach / (math.tan(math.radians(FOXGLOVE_FOVY_DEG) / 2) * min(1.0, PANEL_ASPECT))
    topics = {t: {"visible": True} for t in SCENE_TOPICS_SHOWN}
    topics.update({t: {"visible": False, "colorMode": "rgba-fields"} for t in POINT_TOPICS_HIDDEN})
    curves = [("phi", "φ"), ("theta1", "θ1"), ("theta2", "θ2")]
    colours = [palette.CURVE[k] for k, _ in curves]
    three_d = {
        "cameraState": {"distance": round(distance, 3), "perspective": True, "phi": 0.0001, "thetaOffset": 0,
                        "targetOffset": [0, 0, 0], "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": FOXGLOVE_FOVY_DEG, "near": 0.01, "far": 5000},
        "followMode": "follow-none", "followTf": "world",
        "scene": {"transforms": {"showLabel": False, "axisScale": 0.0001}, "enableStats": False},
        "transforms": {f"frame:{f}": {"visible": False} for f in ("world", "disk", "disk_plan")},
        "topics": topics, "layers": {}, "publish": {"type": "point"}, "imageMode": {},
        "foxglovePanelTitle": "Scene from above: disk and cones to scale, tips enlarged; faint = plan",
    }
    config = {
        "3D!scene": three_d,
        "Plot!fig5a": _plot("Fig. 5(a): φ, θ1, θ2 − π (deg)",
                            [("phi_deg", "φ", colours[0]), ("theta1_deg", "θ1", colours[1]),
                             ("theta2_minus_pi_deg", "θ2 − π", colours[2])]),
        "Plot!fig5b": _plot("Fig. 5(b): dφ/dt, dθ1/dt, dθ2/dt (deg/s)",
                            [("phi_dot_deg_s", "dφ/dt", colours[0]), ("theta1_dot_deg_s", "dθ1/dt", colours[1]),
                             ("theta2_dot_deg_s", "dθ2/dt", colours[2])]),
        "Plot!tracking": _plot_of("Tracking error: finger positions, MuJoCo − plan (mm)",
                                  [_path(f"/tracking_error.finger{i}_position_mm", f"finger {i}",
                                         palette.hex_rgb(palette.FINGER[i])) for i in FINGERS]),
        "Plot!feedback": _plot_of(
            "Force per finger: feedforward and feedback (N; feedback 0 open loop)",
            [_path(f"/feedback.finger{i}_feedforward_N", f"finger {i} feedforward", palette.hex_rgb(palette.FINGER[i]))
             for i in FINGERS]
            + [_path(f"/feedback.finger{i}_feedback_N", f"finger {i} feedback",
                     palette.hex_rgb(palette.mix(palette.FEEDBACK_FORCE, palette.FINGER[i], 0.35))) for i in FINGERS]),
        "StateTransitions!contacts": {
            "foxglovePanelTitle": "Planned mode and contacts (1 = touching)",
            "paths": [{"value": "/plan/mode.label", "timestampMethod": "receiveTime", "label": "planned mode"}]
            + [{"value": f"/sim/contact.finger{i}_in_contact", "timestampMethod": "receiveTime",
                "label": f"finger {i} contact (MuJoCo)"} for i in FINGERS],
            "isSynced": True},
        "RosOut!events": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/events",
                          "foxglovePanelTitle": "Contact events"},
    }
    # right of the scene two columns of three: Figure 5 (a), (b) and the tracking error; the forces, the
    # mode and contact lanes (tall enough for their three rows) and the event log
    column = lambda a, b, c, pa, pb: {"first": a, "second": {"first": b, "second": c, "direction": "column",  # noqa: E731
                                                             "splitPercentage": pb}, "direction": "column",
                                      "splitPercentage": pa}
    tree = {"first": "3D!scene",
            "second": {"first": column("Plot!fig5a", "Plot!fig5b", "Plot!tracking", 33, 50),
                       "second": column("Plot!feedback", "StateTransitions!contacts", "RosOut!events", 33, 50),
                       "direction": "row", "splitPercentage": 50},
            "direction": "row", "splitPercentage": SCENE_SPLIT_PERCENT}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": tree}


def topics_named(layout_dict: dict) -> set[str]:
    """Every topic the layout refers to (3D topics, plot paths' topics, the log topic)."""
    out = set()
    for cfg in layout_dict["configById"].values():
        out.update(cfg.get("topics", {}))
        out.update(p["value"].split(".", 1)[0] for p in cfg.get("paths", []))
        if "topicToRender" in cfg:
            out.add(cfg["topicToRender"])
    return out


def write_layout(plan: Plan, path: str | os.PathLike) -> None:
    """Write foxglove_layout.json for `plan` (atomically)."""
    atomic_write_text(path, json.dumps(layout(plan), indent=1, ensure_ascii=False) + "\n")
