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
        # "auto" reports each switch count it tried; a first compile says what it does
        p = plan(task, options, switches=a.switches,
                 progress=lambda m: _say(f"  tried {m}" if m[:1].isdigit() else m))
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
    if p.sensitivity:
        print("sensitivity dJ/d(task field), N²s per unit: " +
              ", ".join(f"{k} {v:+.4g}" for k, v in p.sensitivity.items()))
    return p


def _check_video() -> None:
    """--video: refuse before any work when no OpenGL backend or no encoder is here (exit 2, one line)."""
    from graspgait.validate.video import VideoError, check_video_possible

    try:
        check_video_possible()
    except VideoError as e:
        raise CliError(str(e), EXIT_BAD_INPUT)


def _video_progress(done: int, total: int) -> None:
    if done == total or done % 30 == 0:
        end = "\n" if done == total else ""
        print(f"\rvideo: {done}/{total} frames", end=end, file=sys.stderr, flush=True)


def do_simulate(plan, out_dir: Path, spawn: bool = False, video: bool = False) -> int:
    """Replay `plan` (a Plan or a plan.json path) in MuJoCo, write report.json and the logs into out_dir
    (and replay.mp4 with `video`), print the summary."""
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
    _say("writing report.json, sim.mcap, session.rrd, figure5.png, foxglove_layout.json, model.xml, scene.xml ...")
    paths = write_logs(report, out_dir)
    if video:
        from graspgait.validate.logs import VIDEO_NAME
        from graspgait.validate.video import VideoError, write_video

        try:
            paths["video"] = write_video(report, out_dir / VIDEO_NAME, progress=_video_progress)
        except VideoError as e:
            raise CliError(str(e), EXIT_BAD_INPUT)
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


def do_cache(a) -> int:
    """`graspgait cache info|clear`: the planner's compiled kernels on disk."""
    from graspgait.planner import cache

    if a.action == "clear":
        n = cache.clear()
        print(f"removed {n} compiled kernel librar{'y' if n == 1 else 'ies'} from {cache.cache_dir()}")
        return EXIT_OK
    d = cache.info()
    print(f"folder: {d['folder']}  (set GRASPGAIT_CACHE to move it)")
    print(f"compiler: {d['compiler'] or 'none found (the planner uses its uncompiled kernels)'}; "
          f"compiling {'on' if d['compile_enabled'] else 'off (GRASPGAIT_COMPILE)'}")
    print(f"{len(d['libraries'])} librar{'y' if len(d['libraries']) == 1 else 'ies'}, {d['bytes'] / 1e6:.1f} MB")
    for e in d["libraries"]:
        st = e["structure"]
        what = (f"{'-'.join(st.get('phases', []))} {st.get('transcription', '?')} x "
                f"{st.get('elements_per_phase', ['?'])[0]} elements/phase, {st.get('n_variables', '?')} variables")
        stale = "" if e["current"] else "  (from another graspgait version: unused)"
        print(f"  {e['key']}  {e['bytes'] / 1e6:5.1f} MB  compiled in {e['compile_s'] or float('nan'):.1f} s  "
              f"{what}{stale}")
    return EXIT_OK


_VIDEO_HELP = ("also write replay.mp4: an offscreen MuJoCo render of the replay with the plan's ghost and the "
               "contact events (needs EGL or OSMesa, and the video extra: pip install 'graspgait[video]')")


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
    s.add_argument("--video", action="store_true", help=_VIDEO_HELP)
    r = sub.add_parser("run", help="plan then simulate (no arguments: the paper's α = 15° task)")
    _add_plan_options(r)
    r.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    r.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    r.add_argument("--video", action="store_true", help=_VIDEO_HELP)
    b = sub.add_parser("bench", help="benchmark planning and replay; --json for machine-readable output")
    b.add_argument("--json", action="store_true", help="print one JSON object (docs/formats.md) instead of a table")
    b.add_argument("--runs", type=int, default=5, help="solves per configuration, >= 5 for a median (default 5)")
    b.add_argument("--elements", type=int, nargs="+", default=[30, 60, 120], metavar="N",
                   help="elements per phase to benchmark (default 30 60 120)")
    c = sub.add_parser("cache", help="the planner's compiled kernels on disk: info (default) or clear")
    c.add_argument("action", nargs="?", choices=("info", "clear"), default="info",
                   help="info: where the cache is and what it holds; clear: remove every compiled library")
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
            if a.video:
                _check_video()
            return do_simulate(a.plan, a.out, a.spawn, a.video)
        if a.command == "run":
            _check_out_dir(a.out)
            if a.constraints == "paper":
                raise CliError("run: --constraints paper plans the paper's point fingers (r = R), which a MuJoCo "
                               "sphere cannot represent; reproduce the paper with `graspgait plan --constraints "
                               "paper`, or simulate the realistic set (the default)", EXIT_BAD_INPUT)
            if a.video:
                _check_video()
            p = do_plan(a, None)
            from graspgait.planner.planfile import save_plan

            save_plan(p, a.out / "plan.json")
            return do_simulate(p, a.out, a.spawn, a.video)
        if a.command == "bench":
            if a.runs < 1 or any(n < 2 for n in a.elements):
                raise CliError("--runs must be >= 1 and --elements >= 2", EXIT_BAD_INPUT)
            return do_bench(a)
        if a.command == "cache":
            return do_cache(a)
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
