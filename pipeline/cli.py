"""`graspgait`: plan a grasp gait, prove it in MuJoCo, log it. Thin: parses, calls the library, prints.

Exit status: 0 success; 1 the replay ran but missed a threshold of report.json; 2 bad input (an unknown
option, an impossible parameter, a bad plan file); 3 no plan exists (infeasible task, solver failure).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_VALIDATION_FAILED, EXIT_BAD_INPUT, EXIT_NO_PLAN = 0, 1, 2, 3


def _version() -> str:
    from graspgait import __version__

    return __version__


class CliError(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (what is wrong, where help is) and exit status 2."""

    def error(self, message: str):  # noqa: D102
        raise CliError(f"{self.prog}: {message} (see {self.prog} --help)", EXIT_BAD_INPUT)


def _switches(v: str):
    if v == "auto":
        return v
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--switches must be an integer >= 0 or 'auto', got {v!r}")
    if n < 0:
        raise argparse.ArgumentTypeError(f"--switches must be >= 0 or 'auto', got {n}")
    return n


def _add_plan_options(p: argparse.ArgumentParser) -> None:
    from graspgait.planner.grasp import CONSTRAINT_SETS, DEFAULT_ELEMENTS

    g = p.add_argument_group("task (defaults: the paper's example, §4)")
    g.add_argument("--alpha", type=float, default=15.0, metavar="DEG",
                   help="workspace half-angle α of each finger's cone, degrees, 0 < α < 90 (default 15)")
    g.add_argument("--switches", type=_switches, default=2, metavar="N|auto",
                   help="number of contact switches (modes D1, D2, D1, ...), or 'auto' for the fewest that "
                        "make the task feasible (default 2)")
    g.add_argument("--rotation", type=float, default=60.0, metavar="DEG",
                   help="counter-clockwise rotation of the disk, degrees (default 60)")
    g.add_argument("--duration", type=float, default=10.0, metavar="S", help="duration, seconds (default 10)")
    g.add_argument("--inertia", type=float, default=1.0, metavar="KGM2",
                   help="disk moment of inertia, kg·m² (default 1)")
    g.add_argument("--friction", type=float, default=1.0, metavar="MU", help="friction coefficient (default 1)")
    g.add_argument("--min-normal-force", type=float, default=0.5, metavar="N",
                   help="least normal force of the finger on the disk, N (default 0.5)")
    from graspgait.models.task import Task as _T

    g.add_argument("--landing-speed", type=float, default=_T.landing_speed_m_s, metavar="M_S",
                   help=f"radial speed of a guarded landing, m/s (default {_T.landing_speed_m_s:g}; 0 plans the "
                        f"paper's no-impact landings)")
    s = p.add_argument_group("planner")
    s.add_argument("--solver", choices=("ipopt", "auglag"), default="ipopt",
                   help="NLP solver: IPOPT (default) or the paper's augmented Lagrangian with Newton steps")
    s.add_argument("--transcription", choices=("hermite-simpson", "trapezoid"), default="hermite-simpson",
                   help="hermite-simpson (default) or trapezoid (the paper's piecewise-linear finite elements)")
    s.add_argument("--elements", type=int, default=DEFAULT_ELEMENTS, metavar="N",
                   help=f"finite elements per phase (default {DEFAULT_ELEMENTS})")
    s.add_argument("--constraints", choices=CONSTRAINT_SETS, default="realistic",
                   help="realistic (default: unilateral contact, friction cone, clearance) or paper "
                        "(the paper's bilateral contact without friction limit, point fingers r = R)")


def _task_from_args(a):
    from graspgait.models.task import Task, TaskError

    try:
        return Task(workspace_half_angle_rad=math.radians(a.alpha), rotation_rad=math.radians(a.rotation),
                    duration_s=a.duration, disk_inertia_kgm2=a.inertia, friction_coefficient=a.friction,
                    min_normal_force_N=a.min_normal_force, landing_speed_m_s=a.landing_speed,
                    n_switches=a.switches if isinstance(a.switches, int) else 2)
    except TaskError as e:
        raise CliError(str(e), EXIT_BAD_INPUT)


def _options_from_args(a):
    from graspgait.planner.grasp import PlannerOptions

    if a.elements < 2:
        raise CliError(f"--elements must be >= 2, got {a.elements}", EXIT_BAD_INPUT)
    return PlannerOptions(transcription=a.transcription, elements=a.elements, solver=a.solver,
                          constraints=a.constraints)


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _check_out_file(path: Path) -> None:
    if path.is_dir():
        raise CliError(f"--out {str(path)!r} is a directory; give a file path such as {str(path / 'plan.json')!r}",
                       EXIT_BAD_INPUT)


def _check_out_dir(path: Path) -> None:
    """Refuse, before any work, an --out that cannot become a writable directory (nothing is created)."""
    if path.exists() and not path.is_dir():
        raise CliError(f"--out {str(path)!r} exists and is not a directory; give a directory for the run's files",
                       EXIT_BAD_INPUT)
    base = path.absolute()
    while not base.exists():
        base = base.parent
    if not base.is_dir() or not os.access(base, os.W_OK | os.X_OK):
        raise CliError(f"--out {str(path)!r} cannot be created: {str(base)!r} is not a writable directory",
                       EXIT_BAD_INPUT)


def do_plan(a, out_path: Path | None):
    """Plan per the parsed options; write plan.json to out_path (if given) and print the summary line."""
    from graspgait.planner.grasp import InfeasibleTaskError, plan
    from graspgait.planner.planfile import save_plan

    if out_path is not None:
        _check_out_file(out_path)
    task = _task_from_args(a)
    options = _options_from_args(a)
    if options.constraints == "paper":
        _say("paper constraint set: bilateral contact, no friction limit, point fingers (r = R)")
    _say(f"planning: alpha = {a.alpha:g}°, rotation {a.rotation:g}°, {a.switches} switches, "
         f"{options.transcription} × {options.elements} elements/phase, {options.solver} ...")
    if options.solver == "auglag":
        _say("augmented Lagrangian with Newton steps: about 10 s on the default task ...")
    try:
        p = plan(task, options, switches=a.switches, progress=lambda m: _say(f"  tried {m}"))
    except InfeasibleTaskError as e:
        raise CliError(f"infeasible: {e}", EXIT_NO_PLAN)
    if not p.ok:
        raise CliError(f"no plan: {p.message} (try more --elements, another --transcription, or "
                       f"--switches auto)", EXIT_NO_PLAN)
    if a.switches == "auto":
        _say(f"auto: chose {p.task.n_switches} switches")
    if out_path is not None:
        save_plan(p, out_path)
    s = p.solver
    sw = ", ".join(f"{v:.3f} s" for v in p.switch_times) or "none"
    print(f"plan: {s['status']} in {s['solve_time_s']:.3f} s ({s['iterations']} iterations, {s['name']}); "
          f"modes {'-'.join(p.modes)}; switch times {sw}; cost {p.cost:.6g} N²s; "
          f"max violation {p.max_violation:.1e}" + (f" -> {out_path}" if out_path is not None else ""))
    return p


def _add_sim_options(p: argparse.ArgumentParser) -> None:
    from graspgait.models.mjcf import SimSettings
    from graspgait.validate.control import CONTROL_MODES

    d = SimSettings()
    g = p.add_argument_group("replay")
    g.add_argument("--control", choices=CONTROL_MODES, default="feedforward",
                   help="feedforward (default: the plan's forces only, open loop — what validates a plan) or "
                        "tracking (the plan's forces plus PD feedback on the fingers around the plan)")
    g.add_argument("--timestep", type=float, default=d.timestep_s, metavar="S",
                   help=f"MuJoCo timestep, s (default {d.timestep_s:g})")
    g.add_argument("--contact-timeconst", type=float, default=None, metavar="S",
                   help=f"contact solref time constant, s (default {d.contact_timeconst_s:g}; MuJoCo raises it "
                        f"to 2 timesteps)")
    g.add_argument("--contact-dampratio", type=float, default=d.contact_dampratio, metavar="X",
                   help=f"contact solref damping ratio (default {d.contact_dampratio:g}; 1 is critical damping)")


def _settings_from_args(a):
    from graspgait.models.mjcf import SimSettings

    try:
        kw = {"timestep_s": a.timestep, "contact_dampratio": a.contact_dampratio}
        if a.contact_timeconst is not None:
            kw["contact_timeconst_s"] = a.contact_timeconst
        return SimSettings(**kw)
    except ValueError as e:
        raise CliError(str(e), EXIT_BAD_INPUT)


def do_simulate(plan, out_dir: Path, spawn: bool = False, a=None) -> int:
    """Replay `plan` (a Plan or a plan.json path) in MuJoCo, write report.json and the logs into out_dir,
    print the summary."""
    from graspgait.planner.planfile import PlanFileError
    from graspgait.validate.logs import open_instructions, write_logs
    from graspgait.validate.metrics import summary_table
    from graspgait.validate.replay import ReplayInputError
    from graspgait.validate.simulate import simulate

    _check_out_dir(out_dir)
    settings = _settings_from_args(a) if a is not None else None
    control = a.control if a is not None else "feedforward"
    try:
        report = simulate(plan, control=control, settings=settings, progress=_say)
    except (PlanFileError, ReplayInputError) as e:
        raise CliError(str(e), EXIT_BAD_INPUT)
    _say("writing report.json, sim.mcap, session.rrd, figure5.png ...")
    paths = write_logs(report, out_dir)
    print(summary_table(report))
    print(f"report: {paths['report']}")
    for line in open_instructions(paths):
        print(line)
    if spawn:
        from graspgait.validate.rerun_log import spawn_viewer

        print(spawn_viewer(paths["rrd"]))
    return EXIT_OK if report.passed else EXIT_VALIDATION_FAILED


class _ProgressBar:
    """A progress bar with ETA on stderr, redrawn in place on a terminal, every 10 % otherwise."""

    WIDTH = 30

    def __init__(self, what: str):
        self.what, self.tty, self.shown = what, sys.stderr.isatty(), -1

    def __call__(self, done: int, total: int, elapsed_s: float) -> None:
        step = done * 10 // max(total, 1)
        if not self.tty and step == self.shown and done != total:
            return
        self.shown = step
        fill = self.WIDTH * done // max(total, 1)
        eta = elapsed_s / done * (total - done) if done else float("nan")
        line = (f"[{'#' * fill}{'.' * (self.WIDTH - fill)}] {done}/{total} {self.what}, {elapsed_s:.0f} s elapsed, "
                f"ETA {eta:.0f} s")
        print(("\r" + line) if self.tty else line, end="" if self.tty and done < total else "\n",
              file=sys.stderr, flush=True)


def do_robustness(a) -> int:
    from graspgait.pipeline.robustness import run_study, summary_text, write_study
    from graspgait.planner.planfile import PlanFileError, load_plan

    if a.trials < 1:
        raise CliError(f"--trials must be >= 1, got {a.trials}", EXIT_BAD_INPUT)
    if a.workers is not None and a.workers < 1:
        raise CliError(f"--workers must be >= 1, got {a.workers}", EXIT_BAD_INPUT)
    if not a.plan.is_file():
        raise CliError(f"plan file {str(a.plan)!r} does not exist (make one with graspgait plan)", EXIT_BAD_INPUT)
    _check_out_dir(a.out)
    settings = _settings_from_args(a)
    try:
        plan = load_plan(a.plan)
    except PlanFileError as e:
        raise CliError(str(e), EXIT_BAD_INPUT)
    from graspgait.pipeline.executor import default_workers

    k = a.workers or default_workers()
    _say(f"robustness: {a.trials} trials of {a.plan.name} ({a.control}), seed {a.seed}, {k} worker"
         f"{'s' if k != 1 else ''}")
    study = run_study(plan, trials=a.trials, seed=a.seed, control=a.control, workers=k, settings=settings,
                      plan_name=a.plan.name, progress=_ProgressBar("trials"))
    paths = write_study(study, a.out)
    print(summary_text(study))
    print(f"study: {paths['json']}  (figure: {paths['figure']}); {study.wall_time_s:.1f} s on {k} worker"
          f"{'s' if k != 1 else ''}")
    return EXIT_OK


def do_bench(a) -> int:
    from graspgait.pipeline.bench import format_table, run_bench

    res = run_bench(runs=a.runs, elements=tuple(a.elements), progress=None if a.json else _say, trials=a.trials,
                    workers=a.workers)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        print(format_table(res))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    top = _Parser(prog="graspgait", description="Plan a two-finger grasp gait (Žefran & Kumar) and prove it "
                                                "open loop in MuJoCo.")
    top.add_argument("--version", action="version", version=f"graspgait {_version()}")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    p = sub.add_parser("plan", help="solve the variational problem and write plan.json")
    _add_plan_options(p)
    p.add_argument("--out", type=Path, default=Path("plan.json"), metavar="PATH",
                   help="where to write the plan (default plan.json)")
    s = sub.add_parser("simulate", help="replay a plan open loop in MuJoCo; write report.json and logs")
    s.add_argument("plan", type=Path, metavar="PLAN.json")
    s.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    s.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    _add_sim_options(s)
    r = sub.add_parser("run", help="plan then simulate (no arguments: the paper's α = 15° task)")
    _add_plan_options(r)
    r.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    r.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    _add_sim_options(r)
    m = sub.add_parser("robustness", help="Monte Carlo study of a plan under model error; write robustness.json "
                                          "and robustness.png")
    m.add_argument("plan", type=Path, metavar="PLAN.json")
    m.add_argument("--trials", type=int, default=200, metavar="N", help="number of trials (default 200)")
    m.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed: trial i draws from numpy default_rng([S, i]) (default 0)")
    m.add_argument("--workers", type=int, default=None, metavar="K",
                   help="worker processes (default: the number of cores); the results do not depend on it")
    m.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    _add_sim_options(m)
    b = sub.add_parser("bench", help="benchmark planning and replay; --json for machine-readable output")
    b.add_argument("--json", action="store_true", help="print one JSON object (docs/formats.md) instead of a table")
    b.add_argument("--runs", type=int, default=5, help="solves per configuration, >= 5 for a median (default 5)")
    b.add_argument("--elements", type=int, nargs="+", default=[30, 60, 120], metavar="N",
                   help="elements per phase to benchmark (default 30 60 120)")
    b.add_argument("--trials", type=int, default=200, metavar="N",
                   help="trials of the robustness-study row (default 200; 0 skips it)")
    b.add_argument("--workers", type=int, default=None, metavar="K",
                   help="workers of the robustness-study row (default: the number of cores)")
    return top


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        a = parser.parse_args(argv)
        if a.command is None:
            parser.print_help()
            return EXIT_BAD_INPUT
        if a.command == "plan":
            do_plan(a, a.out)
            return EXIT_OK
        if a.command == "simulate":
            if not a.plan.is_file():
                raise CliError(f"plan file {str(a.plan)!r} does not exist (make one with graspgait plan)",
                               EXIT_BAD_INPUT)
            return do_simulate(a.plan, a.out, a.spawn, a)
        if a.command == "run":
            _check_out_dir(a.out)
            _settings_from_args(a)  # bad simulator settings are refused before planning
            if a.constraints == "paper":
                raise CliError("run: --constraints paper plans the paper's point fingers (r = R), which a MuJoCo "
                               "sphere cannot represent; reproduce the paper with `graspgait plan --constraints "
                               "paper`, or simulate the realistic set (the default)", EXIT_BAD_INPUT)
            p = do_plan(a, None)
            from graspgait.planner.planfile import save_plan

            save_plan(p, a.out / "plan.json")
            return do_simulate(p, a.out, a.spawn, a)
        if a.command == "robustness":
            return do_robustness(a)
        if a.command == "bench":
            if a.runs < 1 or any(n < 2 for n in a.elements) or a.trials < 0 or (a.workers is not None and a.workers < 1):
                raise CliError("--runs must be >= 1, --elements >= 2, --trials >= 0 and --workers >= 1", EXIT_BAD_INPUT)
            return do_bench(a)
    except CliError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.code
    except OSError as e:  # an output that cannot be written: say where and why, in one line
        where = f" {e.filename!r}" if e.filename else ""
        print(f"error: cannot write{where}: {e.strerror or e} (choose another --out)", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
