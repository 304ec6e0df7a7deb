"""graspgait: plan a contact-switching grasp gait (Žefran & Kumar) and prove it in MuJoCo.

The package face — everything a script needs::

    import math
    from graspgait import Task, plan, simulate, write_logs

    task = Task(workspace_half_angle_rad=math.radians(15), rotation_rad=math.radians(60))
    p = plan(task, switches="auto")          # the variational planner; p.switch_times, p.cost
    report = simulate(p)                     # MuJoCo replay of the plan's feedforward forces
    print(report.passed, report.metrics["final_angle_error_deg"])
    write_logs(report, "out")                # report.json, sim.mcap, session.rrd, figure5.png

Studies — a grid of tasks, or one plan under model error — run on worker processes (or Ray)::

    import graspgait

    if __name__ == "__main__":                # spawned workers import this script again
        table = graspgait.sweep(grid={"alpha": "15:30:5", "rotation": [30, 60]}, simulate="feedforward")
        study = graspgait.run_study(p, trials=200, seed=0)

Names are imported on first use, so `import graspgait` (and `graspgait --version`) stays fast.
"""

from __future__ import annotations

# No imports at module level (typing alone costs milliseconds): the `graspgait` console script imports
# this package before its signal handlers are installed, so that stretch is kept as short as can be.
TYPE_CHECKING = False  # typing.TYPE_CHECKING, recognised by type checkers under this name

__version__ = "0.2.0"  # the one source of the version: pyproject.toml reads it from here

_EXPORTS = {
    "Task": "graspgait.models.task",
    "TaskError": "graspgait.models.task",
    "LimitError": "graspgait.models.limits",
    "PlannerOptions": "graspgait.planner.options",
    "InfeasibleTaskError": "graspgait.planner.status",
    "plan": "graspgait.planner.grasp",
    "Plan": "graspgait.planner.planfile",
    "PlanFileError": "graspgait.planner.planfile",
    "load_plan": "graspgait.planner.planfile",
    "save_plan": "graspgait.planner.planfile",
    "Status": "graspgait.planner.status",
    "simulate": "graspgait.validate.simulate",
    "Report": "graspgait.validate.metrics",
    "ReplayInputError": "graspgait.validate.replay",
    "write_logs": "graspgait.validate.logs",
    "SimSettings": "graspgait.models.sim_settings",
    "Control": "graspgait.validate.control",
    "Perturbation": "graspgait.validate.perturb",
    "Distribution": "graspgait.validate.perturb",
    "BenchSpec": "graspgait.validate.control",
    "run_study": "graspgait.validate.study",
    "Study": "graspgait.validate.study",
    "run_envelope": "graspgait.validate.study",
    "SweepTable": "graspgait.validate.sweep",
    "make_executor": "graspgait.validate.executor",
    "figure5": "graspgait.validate.figure",
}
__all__ = ["__version__", "sweep", *_EXPORTS]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from graspgait.models.limits import LimitError
    from graspgait.models.sim_settings import SimSettings
    from graspgait.models.task import Task, TaskError
    from graspgait.planner.grasp import plan
    from graspgait.planner.options import PlannerOptions
    from graspgait.planner.status import InfeasibleTaskError, Status
    from graspgait.validate.study import Study, run_envelope, run_study
    from graspgait.planner.planfile import Plan, PlanFileError, load_plan, save_plan
    from graspgait.validate.logs import write_logs
    from graspgait.validate.metrics import Report
    from graspgait.validate.replay import ReplayInputError
    from graspgait.validate.control import BenchSpec, Control
    from graspgait.validate.perturb import Distribution, Perturbation
    from graspgait.validate.simulate import simulate
    from graspgait.validate.executor import make_executor
    from graspgait.validate.figure import figure5
    from graspgait.validate.sweep import SweepTable


def sweep(grid, *, simulate=(), executor="local", workers=None, out=None, axes=None, task_timeout_s=None,
          resume=False, progress=None):
    """Plan (and replay) every task of a grid of options, on worker processes or a Ray cluster.

    What `graspgait sweep` does, from Python. Call it under `if __name__ == "__main__":` in a script: the
    local workers are spawned processes that import the script again (a script that does not is told so).

    Args:
        grid: {option name: values}: a string in the `--grid` syntax ("15:30:5", "30,60", "auto"), a list
            of values or {"start", "stop", "step"}; e.g. {"alpha": "15:30:5", "rotation": [30, 60]}.
        simulate: control modes to replay each plan with: "feedforward", "tracking", or both.
        executor: "local" (default), "ray", or an engine from `make_executor` (left open).
        workers: worker processes (default: the core count).
        out: the folder for sweep.parquet and sweep.png (default: a new temporary folder).
        axes: the two axes of sweep.png (default: the first two numeric ones).
        task_timeout_s: record a point that runs longer as timed out, s.
        resume: keep the finished rows of an interrupted sweep in `out`, run only the rest.
        progress: called with (done, total) after each point.

    Returns:
        A pandas DataFrame (one row per grid point; docs/formats.md lists the columns; `attrs["path"]` is
        sweep.parquet) when pandas is installed, else a `SweepTable` (`path`, `figure`, `rows`).
    """
    from graspgait.planner.grasp import plan
    from graspgait.validate.sweep import sweep_table

    return sweep_table(grid, planner=plan, simulate=simulate, executor=executor, workers=workers, out=out,
                       axes=axes, task_timeout_s=task_timeout_s, resume=resume, progress=progress)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'graspgait' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    # what completion offers: the face, the subpackages and the module's dunders, not this file's helpers
    own = {n for n in globals() if n.startswith("__") or n in _SUBPACKAGES}
    return sorted(own | set(__all__))


_SUBPACKAGES = ("models", "planner", "validate", "pipeline")
