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
                    min_normal_force_N=a.min_normal_force,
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


def do_simulate(plan, out_dir: Path, spawn: bool = False) -> int:
    """Replay `plan` (a Plan or a plan.json path) in MuJoCo, write report.json and the logs into out_dir,
    print the summary."""
    from graspgait.planner.planfile import PlanFileError
    from graspgait.validate.logs import open_instructions, write_logs
    from graspgait.validate.metrics import summary_table
    from graspgait.validate.replay import ReplayInputError
    from graspgait.validate.simulate import simulate

    _check_out_dir(out_dir)
    try:
        report = simulate(plan, progress=_say)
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


def do_bench(a) -> int:
    from graspgait.pipeline.bench import format_table, run_bench

    res = run_bench(runs=a.runs, elements=tuple(a.elements), progress=None if a.json else _say)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        print(format_table(res))
    return EXIT_OK


def progress_bar(label: str, stream=None):
    """A (done, total) callback drawing `label  12/48 [######------] 25%  ETA 0:42` on stderr: redrawn in
    place on a terminal, a line every tenth of the way otherwise (logs stay short)."""
    import time

    stream = stream or sys.stderr
    t0 = time.monotonic()
    tty = stream.isatty()
    last = [-1]

    def draw(done: int, total: int) -> None:
        frac = done / total if total else 1.0
        if not tty and done < total and int(frac * 10) == last[0]:
            return
        last[0] = int(frac * 10)
        elapsed = time.monotonic() - t0
        eta = elapsed / done * (total - done) if done else float("nan")
        eta_txt = "--:--" if eta != eta else f"{int(eta // 60)}:{int(eta % 60):02d}"
        bar = "#" * int(frac * 24) + "-" * (24 - int(frac * 24))
        line = f"{label} {done:>{len(str(total))}}/{total} [{bar}] {frac:4.0%}  ETA {eta_txt}"
        stream.write(("\r" + line) if tty else line + "\n")
        if tty and done >= total:
            stream.write("\n")
        stream.flush()

    return draw


def do_sweep(a) -> int:
    """`graspgait sweep`: parse the grid, run it on the chosen executor, print where the files are."""
    from graspgait.pipeline.executor import ExecutorError, make_executor
    from graspgait.pipeline.grid import Grid, GridError, SweepSpec, load_toml, parse_axis
    from graspgait.pipeline.sweep import CONTROLS, SweepError, check_out_dir, run_sweep

    try:
        axes, extra = (load_toml(a.config) if a.config else ([], {}))
        axes = [*axes, *(parse_axis(g) for g in a.grid)]
        grid = Grid(tuple(axes))
        simulate = a.simulate if a.simulate is not None else extra.get("simulate", [])
        simulate = [s for s in (simulate.split(",") if isinstance(simulate, str) else simulate) if s]
        bad = [s for s in simulate if s not in CONTROLS]
        if bad:
            raise GridError(f"--simulate {','.join(bad)}: use a comma-separated list of {', '.join(CONTROLS)}")
        fig_axes = a.axes.split(",") if a.axes else extra.get("axes")
        if fig_axes is not None and (len(fig_axes) != 2 or any(n not in grid.names for n in fig_axes)):
            raise GridError(f"--axes {fig_axes}: give two of the grid's axes ({', '.join(grid.names)}), e.g. "
                            f"--axes {','.join(grid.names[:2])}")
        timeout = a.task_timeout if a.task_timeout is not None else extra.get("task_timeout_s")
        if timeout is not None and not timeout > 0:
            raise GridError(f"--task-timeout must be > 0 s, got {timeout}")
        spec = SweepSpec(grid, tuple(simulate), tuple(fig_axes) if fig_axes else None, timeout)
        check_out_dir(a.out, a.resume)
        executor = make_executor(a.executor, workers=a.workers, address=a.address)
    except (GridError, SweepError, ExecutorError) as e:
        raise CliError(str(e), EXIT_BAD_INPUT)
    _say(f"sweep: {grid.size} tasks ({' × '.join(f'{n} {len(v)}' for n, v in grid.axes)}), "
         f"replay: {', '.join(simulate) or 'none'}; executor {executor.describe()}")
    try:
        res = run_sweep(spec, a.out, executor, resume=a.resume, progress=progress_bar("sweep"))
    finally:
        executor.close()
    solved = sum(r.get("status") == "solved" for r in res.rows)
    retried = sum(bool(r.get("retried")) for r in res.rows)
    errors = sum(r.get("status") == "error" for r in res.rows)
    print(f"sweep: {len(res.rows)} tasks ({res.n_run} run now), {solved} solved, {errors} errors, {retried} retried"
          f" -> {res.table}")
    print(f"figure: {res.figure}")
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
    r = sub.add_parser("run", help="plan then simulate (no arguments: the paper's α = 15° task)")
    _add_plan_options(r)
    r.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    r.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    w = sub.add_parser("sweep", help="plan (and replay) every task of a grid; sweep.parquet + sweep.png",
                       description="Plan every task of a grid of options, optionally replay each plan, on local "
                                   "processes or a Ray cluster.")
    w.add_argument("--grid", action="append", default=[], metavar="NAME=VALUES",
                   help="an axis: NAME=START:STOP:STEP (inclusive), NAME=V1,V2,... or switches=auto; NAME is a "
                        "plan option (alpha, rotation, duration, inertia, friction, min-normal-force, switches, "
                        "elements, transcription); repeat for more axes")
    w.add_argument("--config", type=Path, metavar="SWEEP.toml",
                   help="a TOML file with a [grid] table (and optionally [sweep] simulate/axes/task_timeout_s)")
    w.add_argument("--simulate", metavar="MODES", help="replay each plan: feedforward, tracking or both (comma-separated)")
    w.add_argument("--axes", metavar="X,Y", help="the two axes of sweep.png (default: the first two numeric ones)")
    w.add_argument("--out", type=Path, default=Path("sweep"), metavar="DIR", help="output folder (default sweep)")
    w.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local processes (default) or a Ray cluster (pip install 'graspgait[ray]')")
    w.add_argument("--address", metavar="auto|ray://HOST:PORT",
                   help="with --executor ray: join a running cluster (default: start a private local one)")
    w.add_argument("--workers", type=int, metavar="K", help="worker processes (default: the core count)")
    w.add_argument("--task-timeout", type=float, metavar="S", help="record a task that runs longer as timed out")
    w.add_argument("--resume", action="store_true", help="keep the finished rows in --out and run only the rest")
    b = sub.add_parser("bench", help="benchmark planning and replay; --json for machine-readable output")
    b.add_argument("--json", action="store_true", help="print one JSON object (docs/formats.md) instead of a table")
    b.add_argument("--runs", type=int, default=5, help="solves per configuration, >= 5 for a median (default 5)")
    b.add_argument("--elements", type=int, nargs="+", default=[30, 60, 120], metavar="N",
                   help="elements per phase to benchmark (default 30 60 120)")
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
            return do_simulate(a.plan, a.out, a.spawn)
        if a.command == "run":
            _check_out_dir(a.out)
            if a.constraints == "paper":
                raise CliError("run: --constraints paper plans the paper's point fingers (r = R), which a MuJoCo "
                               "sphere cannot represent; reproduce the paper with `graspgait plan --constraints "
                               "paper`, or simulate the realistic set (the default)", EXIT_BAD_INPUT)
            p = do_plan(a, None)
            from graspgait.planner.planfile import save_plan

            save_plan(p, a.out / "plan.json")
            return do_simulate(p, a.out, a.spawn)
        if a.command == "sweep":
            return do_sweep(a)
        if a.command == "bench":
            if a.runs < 1 or any(n < 2 for n in a.elements):
                raise CliError("--runs must be >= 1 and --elements >= 2", EXIT_BAD_INPUT)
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
