"""`simulate`: replay a plan in MuJoCo and score it — the library entry point of the validate stage."""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path
from typing import Callable

import mujoco

from graspgait.models.sim_settings import SimSettings
from graspgait.planner.controls import sphere_tip_plan
from graspgait.planner.planfile import Plan, from_json_dict, load_plan, to_json_dict
from graspgait.validate.control import Control, resolve_control
from graspgait.validate.metrics import Report, compute_report
from graspgait.validate.perturb import Perturbation
from graspgait.validate.replay import ReplayInputError, replay


log = logging.getLogger(__name__)


@contextlib.contextmanager
def _mujoco_warnings_logged():
    """MuJoCo's warnings go to this module's logger for the call, not to MUJOCO_LOG.TXT in the working
    folder (MuJoCo's default); a handler the caller installed (the command line's) is left in place."""
    if mujoco.get_mju_user_warning() is not None:
        yield
        return
    mujoco.set_mju_user_warning(lambda msg: log.warning("MuJoCo: %s", " ".join(str(msg).split())))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(None)


def simulate(plan: Plan | str | os.PathLike, *, model: mujoco.MjModel | None = None,
             control: Control | str | None = None, settings: SimSettings | None = None,
             perturbation: Perturbation | None = None,
             progress: Callable[[str], None] | None = None) -> Report:
    """Replay `plan` in MuJoCo and score it: open loop with its feedforward forces (the default), or
    with tracking feedback.

    Writes nothing (see `write_logs` for report.json and the recordings).

    Args:
        plan: a Plan, or the path of a plan.json (validated on reading).
        model: a compiled model of the plan's task; default: generated from the plan's task and `settings`.
        control: "feedforward" (default), "tracking" (the bench controller designed for this plan,
            `validate.control`) or a `Control`.
        settings: simulator settings (default `SimSettings()`); recorded in report.json.
        perturbation: a model error for robustness trials (`validate.perturb`); default none.
        progress: called with short status lines (library code does not print).

    Raises:
        PlanFileError: `plan` (a path, or a Plan) fails the plan-file checks (docs/formats.md).
        ReplayInputError: the plan is not solved, or the MuJoCo model cannot represent it (e.g. tip
            radius 0).
        ControlError: an unknown control mode.
        LimitError: the replay would exceed the memory budget, or the duration is not a whole number
            of simulator steps (see models/limits.py).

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
    settings = settings or SimSettings()
    plan = sphere_tip_plan(plan, settings)  # what is simulated and scored (docs/physics.md, point fingers)
    ctl = resolve_control(control, plan)
    say(f"plan: {len(plan.t)} knots, modes {'-'.join(plan.modes)}, "
        f"switches at {', '.join(f'{t:.3f}' for t in plan.switch_times) or 'none'} s")
    with _mujoco_warnings_logged():
        rep = replay(plan, model=model, control=ctl, settings=settings, perturbation=perturbation,
                     progress=progress)
    simulator = settings.to_dict() if model is None else {"model": "given", "timestep_s": rep.timestep_s}
    return compute_report(plan, rep, plan_name=plan_name, control=ctl.to_dict(), simulator=simulator,
                          perturbation=None if perturbation is None else perturbation.to_dict())
