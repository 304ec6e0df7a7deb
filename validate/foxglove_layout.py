"""foxglove_layout.json: a Foxglove layout for sim.mcap (Layouts → Import from file).

Beside a 3D view: the 3D panel shows the scene topics (/scene/static, /scene/dynamic) from above with
the frame axes and labels hidden; two Plot panels show paper Figure 5 (a) and (b), plan and MuJoCo, in
the palette's colours with the legend beside the plot; a State Transitions panel shows each finger's
contact and the planned phase over the whole run; a Log panel shows /events. The JSON is
what Foxglove's "Export layout" writes (configById, layout tree, globals), checked by
tests/test_logs.py against the topics and fields of the MCAP.
"""

from __future__ import annotations

import json
import math
import os

from graspgait.models import geometry, palette
from graspgait.models.files import atomic_write_text
from graspgait.planner.planfile import Plan

LAYOUT_NAME = "foxglove_layout.json"
SCENE_TOPICS_SHOWN = ("/scene/static", "/scene/dynamic")
POINT_TOPICS_HIDDEN = ("/points/fingers", "/points/disk", "/points/disk_plan", "/points/workspace")
FOXGLOVE_FOVY_DEG = 45.0  # the 3D panel's default vertical field of view
CAMERA_MARGIN = 1.5
"""The 3D camera's distance over what just fits the drawn cones across the panel: room for the cones'
labels (Foxglove draws text at a fixed pixel size, centred on its anchor)."""
SCENE_SPLIT_PERCENT = 50
PANEL_ASPECT = 0.78
"""Width over height of the 3D panel at 1920x1080 with Foxglove's data-source sidebar open (measured:
about 745 x 960 px): the cones span the scene's width, so the width decides the camera distance."""

def _plan_colour(c) -> str:
    """The plan's curve: the quantity's colour lightened. Foxglove draws every line alike, later ones on
    top: the MuJoCo curve, in the quantity's own colour, lies over the plan's and shows it where they part."""
    return palette.hex_rgb(palette.lighter(c, 0.55))


def _plot(title: str, series: list[tuple[str, str, tuple]]) -> dict:
    paths = []
    for field, label, colour in series:
        for topic, who, hexc in (("/plan/state", "plan", _plan_colour(colour)),
                                 ("/sim/state", "MuJoCo", palette.hex_rgb(colour))):
            paths.append({"value": f"{topic}.{field}", "enabled": True, "timestampMethod": "receiveTime",
                          "label": f"{label} {who}", "color": hexc})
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
        "StateTransitions!contacts": {
            "foxglovePanelTitle": "Contacts (1 = touching) and planned phase",
            "paths": [{"value": f"/sim/contact.finger{i}_in_contact", "timestampMethod": "receiveTime",
                       "label": f"finger {i} contact (MuJoCo)"} for i in (1, 2)]
            + [{"value": "/plan/state.phase", "timestampMethod": "receiveTime", "label": "planned phase"}],
            "isSynced": True},
        "RosOut!events": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/events",
                          "foxglovePanelTitle": "Contact events"},
    }
    tree = {"first": "3D!scene",
            "second": {"first": "Plot!fig5a",
                       "second": {"first": "Plot!fig5b",
                                  "second": {"first": "StateTransitions!contacts", "second": "RosOut!events",
                                             "direction": "column", "splitPercentage": 55},
                                  "direction": "column", "splitPercentage": 45},
                       "direction": "column", "splitPercentage": 30},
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
