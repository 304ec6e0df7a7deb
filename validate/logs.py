"""`write_logs`: one call writes a replay's files into a folder (report.json, the recordings, the model)."""

from __future__ import annotations

import os
from pathlib import Path

from graspgait.validate.metrics import Report, write_report

REPORT_NAME, MCAP_NAME, RRD_NAME, FIGURE_NAME = "report.json", "sim.mcap", "session.rrd", "figure5.png"
LAYOUT_NAME = "foxglove_layout.json"
VIDEO_NAME = "replay.mp4"


def write_logs(report: Report, out_dir: str | os.PathLike, *, figure: bool = True) -> dict[str, Path]:
    """Write report.json, sim.mcap, session.rrd, foxglove_layout.json, the task's model.xml and scene.xml,
    and (unless figure=False) figure5.png into `out_dir`.

    Each file is written through a temporary file and a rename: none is ever half-written.

    Args:
        report: the Report of a replay (`simulate`); it carries the plan and the time series.
        out_dir: output folder (created if missing).
        figure: also render the Figure-5 PNG (matplotlib; slower than the two recordings).

    Returns:
        {"report", "mcap", "rrd", "layout", "model", "scene"[, "figure"]} → path of each file written.
    """
    from graspgait.models.mjcf import write_task_model_files
    from graspgait.models.sim_settings import SimSettings
    from graspgait.validate.foxglove_layout import write_layout
    from graspgait.validate.mcap_log import write_mcap
    from graspgait.validate.rerun_log import write_rrd

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"report": out / REPORT_NAME, "mcap": out / MCAP_NAME, "rrd": out / RRD_NAME, "layout": out / LAYOUT_NAME}
    write_report(report, paths["report"])
    write_mcap(report.plan, report.replay, paths["mcap"], report=report)
    write_layout(report.plan, paths["layout"])
    write_rrd(report.plan, report.replay, report, paths["rrd"])
    sim = report.simulator
    settings = SimSettings.from_dict(sim) if sim is not None and sim.get("model") != "given" else None
    paths["model"], paths["scene"] = write_task_model_files(report.plan.task, out, settings)  # the replay's settings
    if figure:
        from graspgait.validate.figure import write_figure5

        paths["figure"] = out / FIGURE_NAME
        write_figure5(report.plan, report.replay, paths["figure"])
    return paths


def open_instructions(paths: dict[str, Path], scene_xml: str | os.PathLike | None = None) -> list[str]:
    """How to look at each file written by `write_logs` (and `write_video`), one line each."""
    lines = []
    if "rrd" in paths:
        lines.append(f"Rerun recording (scene, Figure 5, tracking error, contact forces, events): rerun {paths['rrd']}")
    if "mcap" in paths:
        layout = f"; then Layouts → Import from file → {paths['layout']}" if "layout" in paths else ""
        lines.append(f"Foxglove: open {paths['mcap']} in the Foxglove app or https://app.foxglove.dev "
                     f"(Open local file){layout} (3D scene, Figure 5, event log)")
        lines.append(f"Rerun on the MCAP (scene points, frames, event log): rerun {paths['mcap']}  "
                     f"(or: rerun mcap convert --timeline-type duration {paths['mcap']} -o sim_from_mcap.rrd)")
    if "figure" in paths:
        lines.append(f"Figure 5 (plan solid, MuJoCo dashed): {paths['figure']}")
    if "video" in paths:
        lines.append(f"Video of the replay (MuJoCo render, plan ghost, contact events): {paths['video']}")
    if scene_xml is None:
        scene_xml = paths.get("scene")
    if scene_xml is None:
        from graspgait.models.mjcf import SCENE_PATH

        scene_xml = SCENE_PATH
    # a command to copy: `python` (the environment's), not this interpreter's absolute path
    lines.append(f"MuJoCo model of this task: python -m mujoco.viewer --mjcf {scene_xml}")
    return lines
