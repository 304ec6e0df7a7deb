"""`simulate`: replay a plan in MuJoCo and score it — the library entry point of the validate stage."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import mujoco

from graspgait.models import mjcf
from graspgait.planner.planfile import Plan, from_json_dict, load_plan, to_json_dict
from graspgait.validate.metrics import Report, compute_report
from graspgait.validate.replay import ReplayInputError, replay


def simulate(plan: Plan | str | os.PathLike, *, model: mujoco.MjModel | None = None,
             progress: Callable[[str], None] | None = None) -> Report:
    """Replay `plan` open loop in MuJoCo with its feedforward forces and score it.

    Writes nothing (see `write_logs` for report.json and the recordings).

    Args:
        plan: a Plan, or the path of a plan.json (validated on reading).
        model: a compiled model of the plan's task; default: generated from the plan's task.
        progress: called with short status lines (library code does not print).

    Raises:
        PlanFileError: `plan` (a path, or a Plan) fails the plan-file checks (docs/formats.md).
        ReplayInputError: the plan is not solved, or the MuJoCo model cannot represent it (e.g. tip
            radius 0).
        LimitError: the replay would exceed the memory budget (see models/limits.py).

    Returns:
        The Report: `report.passed` says whether every threshold holds.
    """
    say = progress or (lambda _msg: None)
    plan_name = "plan.json"
    if not isinstance(plan, Plan):
        plan_name = Path(plan).name
        plan = load_plan(plan)
    else:  # the same checks as a plan file's, before any arithmetic (and what `run` writes is readable)
        from_json_dict(to_json_dict(plan))
    if not plan.ok:
        raise ReplayInputError(f"plan status is {plan.status.value!r} ({plan.message or 'no message'}): only a "
                               f"solved plan can be replayed")
    if model is None:
        try:
            model = mjcf.compile_model(plan.task)
        except ValueError as e:  # the task cannot be a MuJoCo model (tip radius 0, ...)
            raise ReplayInputError(str(e)) from None
    say(f"plan: {len(plan.t)} knots, modes {'-'.join(plan.modes)}, "
        f"switches at {', '.join(f'{t:.3f}' for t in plan.switch_times) or 'none'} s")
    rep = replay(plan, model=model, progress=progress)
    return compute_report(plan, rep, plan_name=plan_name)
