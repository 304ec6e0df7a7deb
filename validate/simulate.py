"""Plan file -> MuJoCo replay -> report.json: the `graspgait simulate` stage without printing."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

from models import mjcf
from planner.result import GraspPlan, load_plan
from validate.metrics import compute_report, write_report
from validate.replay import ReplayInputError, replay
from validate.types import Replay

REPORT_NAME = "report.json"


def simulate(plan_path: str | os.PathLike, out_dir: str | os.PathLike,
             progress: Callable[[str], None] | None = None) -> tuple[dict[str, Any], Replay, GraspPlan]:
    """Load and validate `plan_path`, replay it open loop in MuJoCo, write `out_dir/report.json`.

    Nothing is written (out_dir is not even created) unless the plan loads and the model can represent
    it: PlanFileError (bad plan file) and ReplayInputError (e.g. tip radius 0) propagate first.

    Returns:
        (report dict, the Replay, the loaded plan).
    """
    say = progress or (lambda msg: None)
    plan = load_plan(plan_path)
    try:
        model = mjcf.compile_model(plan.task)
    except ValueError as e:  # the task cannot be a MuJoCo model (tip radius 0, ...)
        raise ReplayInputError(str(e)) from None
    say(f"loaded {plan_path}: {len(plan.t)} knots, modes {'-'.join(plan.modes)}, "
        f"switches at {', '.join(f'{t:.3f}' for t in plan.switch_times)} s")
    rep = replay(plan, model=model, progress=progress)
    report = compute_report(plan, rep, plan_name=Path(plan_path).name)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_report(report, out / REPORT_NAME)
    say(f"wrote {out / REPORT_NAME}: {'ok' if report['ok'] else 'FAILED ' + ', '.join(k for k, v in report['passed'].items() if not v)}")
    return report, rep, plan
