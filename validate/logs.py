"""One entry point for the replay's pictures: sim.mcap, session.rrd and figure5.png in one folder."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from planner.result import GraspPlan
from validate.types import Replay

MCAP_NAME, RRD_NAME, FIGURE_NAME = "sim.mcap", "session.rrd", "figure5.png"


def write_logs(plan: GraspPlan, replay: Replay, report: dict | None, out_dir: str | os.PathLike, *,
               spawn: bool = False, figure: bool = True) -> dict[str, Path]:
    """Write sim.mcap, session.rrd and (unless figure=False) figure5.png into `out_dir`.

    Args:
        plan: the plan that was replayed.
        replay: the replay's time series.
        report: the report.json dict, or None.
        out_dir: output folder (created if missing).
        spawn: open a Rerun viewer on session.rrd when one can be started here.
        figure: also render the Figure-5 PNG (matplotlib; much slower than the two logs).

    Returns:
        {"mcap": path, "rrd": path, "figure": path} of the files written.
    """
    from validate.mcap_log import write_mcap
    from validate.rerun_log import spawn_viewer, write_rrd

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"mcap": out / MCAP_NAME, "rrd": out / RRD_NAME}
    write_mcap(plan, replay, paths["mcap"], report=report)
    write_rrd(plan, replay, report, paths["rrd"])
    if figure:
        from validate.figure import write_figure5

        paths["figure"] = out / FIGURE_NAME
        write_figure5(plan, replay, paths["figure"])
    if spawn:
        print(spawn_viewer(paths["rrd"]))
    return paths


def open_instructions(paths: dict[str, Path], scene_xml: str | os.PathLike | None = None) -> list[str]:
    """How to look at each file written by `write_logs`, one line each."""
    lines = []
    if "rrd" in paths:
        lines.append(f"Rerun recording (scene, Figure 5, tracking error, contact forces, events): rerun {paths['rrd']}")
    if "mcap" in paths:
        lines.append(f"Foxglove: open {paths['mcap']} in the Foxglove app or https://app.foxglove.dev "
                     f"(Open local file; 3D panel shows /scene/*, Plot panel e.g. /sim/state.phi_deg)")
        lines.append(f"Rerun on the MCAP (scene points, frames, event log): rerun {paths['mcap']}  "
                     f"(or: rerun mcap convert --timeline-type duration {paths['mcap']} -o sim_from_mcap.rrd)")
    if "figure" in paths:
        lines.append(f"Figure 5 (plan solid, MuJoCo dashed): {paths['figure']}")
    if scene_xml is None:
        from models.mjcf import SCENE_PATH

        scene_xml = SCENE_PATH
    lines.append(f"MuJoCo model: {sys.executable} -m mujoco.viewer --mjcf {scene_xml}")
    return lines
