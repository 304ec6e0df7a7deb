"""`graspgait`: plan a grasp gait, prove it in MuJoCo, log it. Thin: parses, calls the library, prints.

Exit status: 0 success; 1 the replay ran but missed a threshold of report.json; 2 bad input (an unknown
option, an impossible parameter, a bad plan file, an --out that cannot be written, a request beyond a
resource limit, a plan the simulator cannot run); 3 no plan exists (infeasible task, solver failure);
130 / 143 interrupted by SIGINT (Ctrl-C) / SIGTERM; 70 an internal error (a bug). Every error is one line on stderr, and a command
that exits 2, 3, 130 or 143 leaves its --out as it was: its files are written as one set, staged and moved into
place together once every one is written (`models.files.OutputSet`; docs/formats.md).

The console script enters through `graspgait.pipeline.console`, which installs the signal handlers
(`graspgait.pipeline.signals`) before this module (and the heavy libraries it imports on use) is imported.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

_STARTED_S = time.monotonic()
"""When the command began (this module is the console script's first import after its signal handlers)."""

from graspgait.models.literals import parse_decimal, parse_integer
from graspgait.models.literals import plural
from graspgait.pipeline.progress import NULL, Display
from graspgait.pipeline.signals import INTERRUPTED_LINE, SIGNALS, write_line

EXIT_OK, EXIT_VALIDATION_FAILED, EXIT_BAD_INPUT, EXIT_NO_PLAN = 0, 1, 2, 3
EXIT_INTERNAL = 70  # a bug in graspgait (sysexits' EX_SOFTWARE); never the answer to bad input
OUTPUT_NAMES = ("plan.json", "report.json", "sim.mcap", "session.rrd", "figure5.png", "foxglove_layout.json",
                "model.xml", "scene.xml")
"""Files `run` writes into its --out folder (`simulate` all but plan.json; `--video` adds VIDEO_NAME)."""
VIDEO_NAME = "replay.mp4"
MAX_CONNECT_TIMEOUT_S = 3600.0
"""The longest --connect-timeout (an hour: a cluster that takes longer to answer is not there)."""
_VIDEO_HELP = ("also write replay.mp4: an offscreen MuJoCo render of the replay with the plan's ghost and the "
               "contact events (needs EGL or OSMesa, and the video extra: pip install 'graspgait[video]')")


class CliError(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


# --- parsing ------------------------------------------------------------------------------------------------
def _version() -> str:
    from graspgait import __version__

    return __version__


def _given_once(action: argparse.Action, namespace) -> None:
    """Refuse a second value of an option given once already (`--alpha 15 --alpha 20`: which one was meant?)."""
    given = namespace.__dict__.setdefault("_given", set())
    if action.dest in given:
        flag = "/".join(action.option_strings) or action.dest
        raise argparse.ArgumentError(action, f"{flag} is given twice; give it once")
    given.add(action.dest)


class _StoreOnce(argparse._StoreAction):
    def __call__(self, parser, namespace, values, option_string=None):
        _given_once(self, namespace)
        super().__call__(parser, namespace, values, option_string)


class _StoreTrueOnce(argparse._StoreTrueAction):
    def __call__(self, parser, namespace, values, option_string=None):
        _given_once(self, namespace)
        super().__call__(parser, namespace, values, option_string)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (what is wrong, where help is) and exit status 2; options are spelled
    out in full (no abbreviations: `--alp` is not `--alpha`) and given at most once (`--grid` repeats)."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)
        self.register("action", None, _StoreOnce)
        self.register("action", "store", _StoreOnce)
        self.register("action", "store_true", _StoreTrueOnce)

    def error(self, message: str):  # noqa: D102
        raise CliError(f"{self.prog}: {message} (see {self.prog} --help)", EXIT_BAD_INPUT)


def _switches(v: str):
    from graspgait.models.task import MAX_SWITCHES

    if v == "auto":
        return v
    try:
        n = parse_integer(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer 0..{MAX_SWITCHES} or 'auto', got {v!r}")
    if not 0 <= n <= MAX_SWITCHES:
        raise argparse.ArgumentTypeError(f"must be an integer 0..{MAX_SWITCHES} or 'auto', got {n}")
    return n


def _number(unit: str):
    """argparse type: a finite ASCII decimal number (`models.literals`: nan, inf, overflowing literals such
    as 1e999, digit separators, non-ASCII digits and a negative zero are refused)."""

    def parse(v: str) -> float:
        try:
            return parse_decimal(v)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"must be a finite decimal number{unit}: {e}") from None
    return parse


def _count(least: int | None = None):
    """argparse type: an integer count (no float, no string), at least `least` if given (checked as the
    command line is read, so a bad count is the first thing said, before any file is looked at)."""

    def parse(v: str) -> int:
        try:
            n = parse_integer(v)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"must be an integer: {e}") from None
        if least is not None and n < least:
            raise argparse.ArgumentTypeError(f"must be an integer >= {least}, got {v!r}")
        return n
    return parse


def _option_type(o):
    """argparse type of a table option (`planner.options.OPTIONS`)."""
    if o.kind == "switches":
        return _switches
    if o.kind == "int":
        return _count()
    if o.kind == "choice":
        return str
    return _number(o.unit_text if o.unit != "deg" else " of degrees")


def _add_plan_options(p) -> None:
    """The task and planner options, from the one table of options (`graspgait.planner.options`)."""
    from graspgait.planner.options import OPTIONS

    groups = {"task": p.add_argument_group("task (defaults: the paper's example, §4)"),
              "planner": p.add_argument_group("planner")}
    for o in OPTIONS:
        d = o.default()
        shown = f"{d:g}" if isinstance(d, float) else str(d)
        extra = {"choices": o.choices} if o.kind == "choice" else {"metavar": _metavar(o)}
        groups[o.target].add_argument(o.flag, type=_option_type(o), default=None, help=f"{o.help} (default {shown})",
                                      **extra)


def _metavar(o) -> str:
    if o.kind == "switches":
        return "N|auto"
    if o.kind == "int":
        return "N"
    return {"deg": "DEG", "s": "S", "kg·m²": "KGM2", "N": "N", "m/s": "M_S", "": "X"}.get(o.unit, "X")


def _add_sim_options(p) -> None:
    from graspgait.models.sim_settings import CONE_IMPRATIO as CONES, SimSettings
    from graspgait.validate.control import CONTROL_MODES

    d = SimSettings()
    g = p.add_argument_group("replay")
    g.add_argument("--control", choices=CONTROL_MODES, default="feedforward",
                   help="feedforward (default: the plan's forces only, open loop — what validates a plan) or "
                        "tracking (the bench controller: 1 kHz on noisy, delayed simulated sensors, force control "
                        "in contact, the disk's angle corrected; docs/bench.md)")
    g.add_argument("--timestep", type=_number(" of seconds"), default=d.timestep_s, metavar="S",
                   help=f"MuJoCo timestep, s (default {d.timestep_s:g}); the duration must be a whole number of steps")
    g.add_argument("--contact-timeconst", type=_number(" of seconds"), default=d.contact_timeconst_s, metavar="S",
                   help=f"contact solref time constant, s (default {d.contact_timeconst_s:g}; MuJoCo raises it "
                        f"to 2 timesteps)")
    g.add_argument("--contact-dampratio", type=_number(""), default=d.contact_dampratio, metavar="X",
                   help=f"contact solref damping ratio (default {d.contact_dampratio:g}; 1 is critical damping)")
    g.add_argument("--cone", choices=CONES, default=d.cone,
                   help=f"friction cone (default {d.cone}); each gets its own impratio (elliptic 10, pyramidal 1; "
                        f"docs/physics.md)")
    g.add_argument("--tip-radius", type=_number(" of metres"), default=None, metavar="M",
                   help="replay a point-finger plan (--constraints paper, tip radius 0) with MuJoCo sphere tips of "
                        "this radius, m, e.g. 0.001 (recorded in report.json; docs/physics.md)")


def _settings_from_args(a):
    from graspgait.models.sim_settings import SimSettings

    try:
        return SimSettings(timestep_s=a.timestep, contact_timeconst_s=a.contact_timeconst,
                           contact_dampratio=a.contact_dampratio, cone=getattr(a, "cone", SimSettings().cone),
                           point_tip_radius_m=getattr(a, "tip_radius", None))
    except ValueError as e:
        option = {"timestep_s": "--timestep", "contact_timeconst_s": "--contact-timeconst",
                  "contact_dampratio": "--contact-dampratio", "point_tip_radius_m": "--tip-radius"}
        text = str(e)
        for field, opt in option.items():
            text = text.replace(f"simulator setting {field}=", f"{opt} ")
        raise CliError(text, EXIT_BAD_INPUT) from None


def _add_connect_timeout(p) -> None:
    from graspgait.validate.executor import CONNECT_TIMEOUT_S

    p.add_argument("--connect-timeout", type=_number(" of seconds"), default=CONNECT_TIMEOUT_S, metavar="S",
                   help=f"with --executor ray --address: give up joining the cluster after S seconds "
                        f"(default {CONNECT_TIMEOUT_S:g})")


def _add_controls_parser(sub) -> None:
    """`graspgait controls`: the plan's replay recipe for anyone's fixed-step simulator."""
    from pathlib import Path

    from graspgait.models.sim_settings import SimSettings

    d = SimSettings()
    c = _command_parser(sub, "controls", "write a plan's per-step inputs and initial state for your own simulator "
                                         "(CSV or NPZ)",
                        "The recipe graspgait's own replay applies, for any fixed-step simulator: each "
                        "step's motor forces by actuator name (the plan's u averaged over the step, the "
                        "lift-off steps), then the final grasp held 0.1 s; the initial state by joint "
                        "name with the initial penetration (docs/formats.md, \"Executing a plan in your "
                        "own simulator\").",
                        ("graspgait controls out/plan.json --timestep 0.001 --out controls.csv",
                         "graspgait controls out/plan.json --timestep 0.0005 --contact-timeconst 0.004 --out c.npz"))
    c.add_argument("plan", type=Path, metavar="PLAN.json")
    c.add_argument("--timestep", type=_number(" of seconds"), required=True, metavar="S",
                   help="your simulator's step, s; the plan's duration must be a whole number of steps")
    c.add_argument("--out", type=Path, default=Path("controls.csv"), metavar="FILE",
                   help="where to write the recipe (default controls.csv): FILE.csv or FILE.npz")
    c.add_argument("--contact-timeconst", type=_number(" of seconds"), default=d.contact_timeconst_s, metavar="S",
                   help=f"your contact's solref time constant, s, which sets the initial penetration (default "
                        f"{d.contact_timeconst_s:g}, raised to 2 timesteps as MuJoCo does)")
    c.add_argument("--contact-dampratio", type=_number(""), default=d.contact_dampratio, metavar="X",
                   help=f"your contact's solref damping ratio (default {d.contact_dampratio:g})")
    c.add_argument("--tip-radius", type=_number(" of metres"), default=None, metavar="M",
                   help="for a point-finger plan (--constraints paper): the sphere tips it is executed with, m")


def do_controls(a) -> int:
    """Check the plan, the step and --out; write the plan's replay recipe (`Plan.controls`)."""
    from graspgait.planner.controls import CONTROLS_SUFFIXES, write_controls
    from graspgait.planner.planfile import PlanFileError, load_plan

    if a.out.suffix.lower() not in CONTROLS_SUFFIXES:
        raise CliError(f"--out {str(a.out)!r}: a controls file ends in .csv or .npz (e.g. controls.csv)",
                       EXIT_BAD_INPUT)
    _check_out_file(a.out)
    settings = _settings_from_args(a)
    try:
        plan = load_plan(a.plan)
    except PlanFileError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    _replayable(plan, settings)
    if plan.task.tip_radius_m <= 0 and settings.point_tip_radius_m is None:
        raise CliError("the plan has point fingers (tip radius 0, --constraints paper), which no simulator contact "
                       "represents: give the sphere tips to execute it with, e.g. --tip-radius 0.001", EXIT_BAD_INPUT)
    try:
        c = plan.controls(settings.timestep_s, settings)
    except ValueError as e:  # a task the MuJoCo model cannot be (tip radius 0)
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    write_controls(c, a.out)
    lifts = ", ".join(f"finger {int(c.liftoff_finger[k])} at {c.time_s[k]:.4f} s"
                      for k in c.liftoff_finger.nonzero()[0]) or "none"
    print(f"controls: {len(c.time_s)} steps of {c.timestep_s:g} s (plan {c.duration_s:g} s, then the grasp held); "
          f"lift-off steps {lifts}; initial penetration "
          + ", ".join(f"{d * 1e6:.3g} µm" for d in c.initial_penetration_m) + f" -> {a.out}")
    return EXIT_OK


def build_parser():
    from pathlib import Path

    top = _Parser(prog="graspgait", description="Plan a two-finger grasp gait (Žefran & Kumar) and "
                                                        "prove it open loop in MuJoCo.")
    top.add_argument("--version", action="version", version=f"graspgait {_version()}")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    p = _command_parser(sub, "plan", "solve the variational problem and write plan.json",
                        "Solve the grasp gait's variational problem (Žefran & Kumar §3-4) for a task and write "
                        "plan.json: the\nswitch times, the state, the driving and contact forces (docs/formats.md).",
                        ("graspgait plan --alpha 15 --switches auto --out plan.json",
                         "graspgait plan --alpha 25 --switches 1 --transcription trapezoid --elements 60"))
    _add_plan_options(p)
    p.add_argument("--out", type=Path, default=Path("plan.json"), metavar="PATH",
                   help="where to write the plan (default plan.json): absent or a regular file, not a symlink")
    s = _command_parser(sub, "simulate", "replay a plan open loop in MuJoCo; write report.json and logs",
                        "Replay a plan in MuJoCo (its feedforward forces open loop, or --control tracking), score it "
                        "against\nreport.json's thresholds and write report.json, sim.mcap, session.rrd and "
                        "figure5.png into --out.\nExit status 1 when a threshold is missed.",
                        ("graspgait simulate plan.json --out out",
                         "graspgait simulate plan.json --control tracking --video --out out-tracking"))
    s.add_argument("plan", type=Path, metavar="PLAN.json")
    s.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    s.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    s.add_argument("--video", action="store_true", help=_VIDEO_HELP)
    _add_sim_options(s)
    _add_controls_parser(sub)
    r = _command_parser(sub, "run", "plan then simulate (no arguments: the paper's α = 15° task)",
                        "Plan a task, replay the plan in MuJoCo and write plan.json with the replay's files into "
                        "--out\n(nothing is written unless every step worked). With no arguments: the paper's "
                        "α = 15° task.",
                        ("graspgait run --out out",
                         "graspgait run --alpha 20 --rotation 45 --switches auto --spawn"))
    _add_plan_options(r)
    r.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out)")
    r.add_argument("--spawn", action="store_true", help="open a Rerun viewer on the recording if possible")
    r.add_argument("--video", action="store_true", help=_VIDEO_HELP)
    _add_sim_options(r)
    m = _command_parser(sub, "robustness", "Monte Carlo study of a plan under model error; robustness.json + "
                                           "robustness.png (with --envelope: envelope.json + envelope.png)",
                        "Replay a plan in many perturbed MuJoCo models (docs/formats.md lists the distributions) "
                        "and score\neach trial by report.json's thresholds. With --envelope, set one factor at a "
                        "time to each given\nmagnitude instead, the rest drawn from the distribution.",
                        ("graspgait robustness plan.json --trials 200 --out robustness",
                         "graspgait robustness plan.json --control tracking --distribution bench "
                         "--envelope loop_delay_s=0.001,0.002,0.004"))
    m.add_argument("plan", type=Path, metavar="PLAN.json")
    m.add_argument("--trials", type=_count(), default=200, metavar="N",
                   help="number of trials (default 200); with --envelope, trials per value of each factor")
    m.add_argument("--distribution", choices=("nominal", "bench"), default="nominal",
                   help="nominal (default: the model errors of a well-identified simulator) or bench (adds "
                        "sensor noise, a 1-2 ms delay inside the loop, motor lag, the disk's machining errors "
                        "and wider model errors)")
    m.add_argument("--envelope", action="append", default=[], metavar="FACTOR=V1,V2,...",
                   help="one factor at a time: FACTOR (a perturbation field, e.g. position_noise_m, loop_delay_s, "
                        "friction_factor; SI units) set to each value, --trials trials per value, the rest drawn "
                        "from --distribution; repeat for more factors; writes envelope.json + envelope.png")
    m.add_argument("--seed", type=_count(), default=0, metavar="S",
                   help="seed: trial i draws from numpy default_rng([S, i]) (default 0)")
    m.add_argument("--out", type=Path, default=Path("robustness"), metavar="DIR",
                   help="output folder (default robustness)")
    m.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local processes (default) or a Ray cluster (pip install 'graspgait[ray]')")
    m.add_argument("--address", metavar="auto|ray://HOST:PORT",
                   help="with --executor ray: join a running cluster (default: start a private local one)")
    m.add_argument("--workers", type=_count(1), default=None, metavar="K",
                   help="worker processes (default: the core count); the results do not depend on it")
    _add_connect_timeout(m)
    m.add_argument("--task-timeout", type=_number(" of seconds"), metavar="S",
                   help="record a trial that runs longer as failed (timed out)")
    _add_sim_options(m)
    w = _command_parser(sub, "sweep", "plan (and replay) every task of a grid; sweep.parquet + sweep.png",
                        "Plan every task of a grid of options, optionally replay each plan, on local processes or a "
                        "Ray\ncluster; the table (sweep.parquet) and its figure (sweep.png) go into --out.",
                        ("graspgait sweep --grid alpha=15:30:5 --grid rotation=30,60 --grid switches=auto",
                         "graspgait sweep --grid alpha=15,20 --grid friction=0.5,1 --simulate feedforward "
                         "--workers 2 --out sweep"))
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
    w.add_argument("--workers", type=_count(1), metavar="K", help="worker processes (default: the core count)")
    _add_connect_timeout(w)
    w.add_argument("--task-timeout", type=_number(" of seconds"), metavar="S", help="record a task that runs longer as timed out")
    w.add_argument("--resume", action="store_true", help="keep the finished rows in --out and run only the rest")
    b = _command_parser(sub, "bench", "benchmark planning and replay; --json for machine-readable output",
                        "Time the planner, the replay, sweeps and studies on this machine (medians of --runs; "
                        "docs/performance.md\nkeeps the measured history). --json prints one object "
                        "(docs/formats.md) to compare versions.",
                        ("graspgait bench --only plan,replay --runs 5",
                         "graspgait bench --json --trials 0 > bench.json"))
    b.add_argument("--json", action="store_true", help="print one JSON object (docs/formats.md) instead of a table")
    b.add_argument("--runs", type=_count(), default=5,
                   help="solves per configuration, >= 5 for a median (default 5)")
    b.add_argument("--elements", type=_count(), nargs="+", default=[30, 60, 120], metavar="N",
                   help="elements per phase to benchmark (default 30 60 120)")
    b.add_argument("--trials", type=_count(), default=200, metavar="N",
                   help="trials of the robustness-study row (default 200; 0 skips it)")
    b.add_argument("--workers", type=_count(1), default=None, metavar="K",
                   help="workers of the robustness-study row (default: the core count)")
    b.add_argument("--only", metavar="PART,...",
                   help="run only these parts, comma-separated: plan, process, reuse, solvers, replay, sweep, "
                        "tracking, robustness (default: all)")
    c = _command_parser(sub, "cache", "the planner's compiled kernels and transcriptions on disk: info (default) or "
                                      "clear",
                        "Show where the planner keeps its compiled kernels and transcription snapshots and what "
                        "they hold,\nor remove them (GRASPGAIT_CACHE moves the folder).",
                        ("graspgait cache info", "graspgait cache clear"))
    c.add_argument("action", nargs="?", choices=("info", "clear"), default="info",
                   help="info: where the cache is and what it holds; clear: remove every compiled library and "
                        "transcription snapshot (only names the cache makes: a folder holding anything else is "
                        "refused)")
    for command in sub.choices.values():
        command.add_argument("-q", "--quiet", action="store_true",
                             help="no progress and no chatter on stderr (results and errors are still printed)")
    return top


def _command_parser(sub, name: str, help: str, description: str, examples: tuple[str, ...]):
    """A subcommand's parser: a one-line `help` (the command list), a `description` and examples (its --help)."""
    return sub.add_parser(name, help=help, description=description,
                          epilog="examples:\n" + "\n".join(f"  {e}" for e in examples),
                          formatter_class=argparse.RawDescriptionHelpFormatter)


# --- checking what was asked, before any work ---------------------------------------------------------------
def _option_error(field: str | None, a, low=None, high=None, low_open=False, high_open=False, why="",
                  fallback: str = "") -> CliError:
    """The one-line error for an option out of range, in the option's own units (degrees for angles)."""
    from graspgait.planner.options import OPTION_OF_FIELD

    o = OPTION_OF_FIELD.get(field or "")
    if o is None or getattr(a, o.dest, None) is None:
        return CliError(fallback, EXIT_BAD_INPUT)
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {o.from_field(low):.6g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {o.from_field(high):.6g}")
    value = getattr(a, o.dest)
    shown = repr(value) if isinstance(value, float) else str(value)  # the value as given (10.00005, not 10)
    return CliError(f"{o.flag} must be {' and '.join(parts)}{o.unit_text}{f' ({why})' if why else ''}, got {shown}",
                    EXIT_BAD_INPUT)


def _task_and_options(a):
    """(Task, PlannerOptions) from the command line's plan options (the option table's converters), with
    the grid checked against the memory budget for every switch count tried."""
    from graspgait.models.limits import LimitError, check_planner_size
    from graspgait.models.task import MAX_SWITCHES, TaskError
    from graspgait.planner.grasp import AUTO_EXTRA_COUNTS, planning_task
    from graspgait.planner.options import OPTIONS, task_and_options

    try:
        task, options, _ = task_and_options({o.name: getattr(a, o.dest) for o in OPTIONS})
    except TaskError as e:
        raise _option_error(e.field, a, e.low, e.high, e.low_open, e.high_open, e.why, fallback=str(e)) from None
    if options.elements < 2:
        raise CliError(f"--elements must be >= 2, got {options.elements}", EXIT_BAD_INPUT)
    if a.switches == "auto":
        first = planning_task(task, options).min_switches()
        most = MAX_SWITCHES if first is None else min(first + AUTO_EXTRA_COUNTS, MAX_SWITCHES)
    else:
        most = task.n_switches
    try:
        check_planner_size(options.elements, most + 1, options.transcription, options.solver)
    except LimitError as e:
        raise CliError(f"--elements {options.elements} {e.reason}", EXIT_BAD_INPUT) from None
    from graspgait.planner.grasp import check_force_scale
    from graspgait.planner.options import OPTION_OF_FIELD

    try:
        check_force_scale(planning_task(task, options), options)  # forces the solver cannot resolve
    except LimitError as e:
        o = OPTION_OF_FIELD.get(e.field)
        given = getattr(a, o.dest, None) if o is not None else None
        what = (f"{o.flag} {given!r}" if given is not None else
                f"{o.flag} {o.from_field(e.value):g} (the default)" if o is not None else f"{e.field} = {e.value!r}")
        raise CliError(f"{what} {e.reason}", EXIT_BAD_INPUT) from None
    return task, options


def _replay_steps(duration_s: float, subject: str, timestep_s: float) -> None:
    """Refuse, before any work, a duration the replay cannot run (not whole steps, or beyond the budget)."""
    from graspgait.models.limits import LimitError, replay_steps

    try:
        replay_steps(duration_s, timestep_s)
    except LimitError as e:
        raise CliError(f"{subject} {e.reason}", EXIT_BAD_INPUT) from None


_DISPLAY = NULL
"""The running command's progress display (`_dispatch` opens it; -q makes it silent)."""


def _say(msg: str, expected_s: float | None = None) -> None:
    """Chatter on stderr (off with -q), with a heartbeat until the next line or result."""
    _DISPLAY.say(msg, expected_s)


def _out(text: str) -> None:
    """A result on stdout (printed with -q too); the progress line ends first."""
    _DISPLAY.idle()
    print(text)


def _plan_progress(m: str) -> None:
    """The planner's status lines: each switch count "auto" tried, a first compile (with its usual time)."""
    if m[:1].isdigit():
        _say(f"  tried {m}")
    elif m.startswith("compiling"):
        _say(m, _compile_expected_s())
    else:
        _say(m)


def _compile_expected_s() -> float | None:
    """The median compile time the cache recorded for its libraries, s (None if it holds none)."""
    import statistics

    from graspgait.planner import cache

    try:
        times = [e["compile_s"] for e in cache.info()["libraries"] if e.get("compile_s")]
    except Exception:  # an estimate only: never a reason to fail
        return None
    return statistics.median(times) if times else None


def _lstat(path):
    """os.lstat, or None if nothing is there; other failures (a parent that is a file, ...) one line."""
    import errno

    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        if e.errno == errno.ENOTDIR:
            raise CliError(f"--out {str(path)!r} cannot be created: a parent of it is not a directory",
                           EXIT_BAD_INPUT) from None
        raise CliError(f"--out {str(path)!r} cannot be used: {e.strerror}", EXIT_BAD_INPUT) from None


def _check_writable_dir(directory, shown: str) -> None:
    """The directory (or, if it does not exist yet, its deepest existing ancestor) must take new files:
    checked by creating and removing an empty probe file, which is what the atomic writers will do."""
    import secrets
    import stat
    from pathlib import Path

    from graspgait.planner.planfile import file_kind

    base = Path(directory).absolute()
    while True:
        st = _lstat(base)
        if st is not None:
            break
        base = base.parent
    try:
        st = os.stat(base)  # the ancestor may be a symlink to a directory: that is fine for a parent
    except OSError as e:
        raise CliError(f"--out {shown!r} cannot be created: {str(base)!r} is unusable ({e.strerror})",
                       EXIT_BAD_INPUT) from None
    if not stat.S_ISDIR(st.st_mode):
        raise CliError(f"--out {shown!r} cannot be created: {str(base)!r} is {file_kind(st.st_mode)}, not a "
                       f"directory", EXIT_BAD_INPUT)
    probe = base / f".graspgait-probe-{secrets.token_hex(6)}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
    except OSError as e:
        raise CliError(f"--out {shown!r} cannot be written: {str(base)!r} does not take new files "
                       f"({e.strerror}); choose another --out", EXIT_BAD_INPUT) from None
    finally:
        try:
            os.unlink(probe)
        except OSError:
            pass


def _check_out_file(path) -> None:
    """plan --out: absent or a regular file (replaced atomically), in a directory that takes new files.

    A symlink is refused: replacing it would destroy the link, not write its target; so are directories,
    FIFOs, devices and sockets (writing there would replace them with a regular file).
    """
    import stat

    from graspgait.planner.planfile import file_kind

    shown = str(path)
    st = _lstat(path)
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise CliError(f"--out {shown!r} is a symlink; graspgait replaces its output file and would replace "
                           f"the link, not its target: give the target's path or a new name", EXIT_BAD_INPUT)
        if stat.S_ISDIR(st.st_mode):
            raise CliError(f"--out {shown!r} is a directory; give a file path such as "
                           f"{os.path.join(shown, 'plan.json')!r}", EXIT_BAD_INPUT)
        if not stat.S_ISREG(st.st_mode):
            raise CliError(f"--out {shown!r} is {file_kind(st.st_mode)}, not a regular file; graspgait will not "
                           f"replace it: give a file path", EXIT_BAD_INPUT)
    _check_writable_dir(os.path.dirname(os.path.abspath(path)), shown)


def _check_out_dir(path, names: tuple[str, ...]) -> None:
    """simulate/run --out: absent or a directory (a symlink to one is followed: files are created inside
    it, nothing replaces the link) that takes new files, and each file to be written absent or a regular
    file. Nothing is created."""
    import errno
    import stat

    from graspgait.planner.planfile import file_kind

    shown = str(path)
    st = _lstat(path)
    if st is None:
        _check_writable_dir(path, shown)
        return
    if stat.S_ISLNK(st.st_mode):
        try:
            st = os.stat(path)
        except OSError as e:
            what = "a symlink loop" if e.errno == errno.ELOOP else "a broken symlink"
            raise CliError(f"--out {shown!r} is {what}; give a directory for the run's files", EXIT_BAD_INPUT) from None
    if not stat.S_ISDIR(st.st_mode):
        raise CliError(f"--out {shown!r} is {file_kind(st.st_mode)}, not a directory; give a directory for the "
                       f"run's files", EXIT_BAD_INPUT)
    for name in names:
        inner = _lstat(os.path.join(path, name))
        if inner is not None and not stat.S_ISREG(inner.st_mode):
            kind = "a symlink" if stat.S_ISLNK(inner.st_mode) else file_kind(inner.st_mode)
            raise CliError(f"--out {shown!r} holds {name!r}, which is {kind}; graspgait replaces its outputs with "
                           f"regular files: remove it or choose another --out", EXIT_BAD_INPUT)
    _check_writable_dir(path, shown)


def _check_finite_report(report) -> None:
    """A replay whose metrics are not finite is a plan the simulator could not run (nothing is written)."""
    import math

    bad = sorted(k for k, v in report.metrics.items() if isinstance(v, float) and not math.isfinite(v))
    if bad:
        raise CliError(f"the simulator cannot run this plan: the replay gave non-finite {', '.join(bad[:3])}"
                       f"{' ...' if len(bad) > 3 else ''}", EXIT_BAD_INPUT)


# --- the commands -------------------------------------------------------------------------------------------
def _plan(a, task, options):
    """Plan in memory (nothing written)."""
    from graspgait.planner.grasp import InfeasibleTaskError, plan

    if options.constraints == "paper":
        _say("paper constraint set: bilateral contact, no friction limit, point fingers (r = R)")
    import math

    switches = task.n_switches if a.switches is None else a.switches
    _say(f"planning: alpha = {math.degrees(task.workspace_half_angle_rad):g}°, rotation "
         f"{math.degrees(task.rotation_rad):g}°, "
         f"{switches + ' switches' if switches == 'auto' else plural(switches, 'switch', 'switches')}, "
         f"{options.transcription} × {options.elements} elements/phase, {options.solver} ...")
    if options.solver == "auglag":
        _say("augmented Lagrangian with Newton steps: about 10 s on the default task ...")
    try:
        # "auto" reports each switch count it tried; a first compile says what it does
        p = plan(task, options, switches=a.switches if a.switches == "auto" else None,
                 progress=_plan_progress)
    except InfeasibleTaskError as e:
        raise CliError(f"infeasible: {e}", EXIT_NO_PLAN) from None
    SIGNALS.check()
    if not p.ok:
        raise CliError(f"no plan: {p.message} (try more --elements, another --transcription, or "
                       f"--switches auto)", EXIT_NO_PLAN)
    if a.switches == "auto":
        _say(f"auto: chose {plural(p.task.n_switches, 'switch', 'switches')}")
    if p.defect and p.defect.get("within_tolerance") is False:
        _say(f"warning: the plan may not execute open loop as planned: {p.message}")
    return p


def _defect_text(p) -> str:
    """The summary line's words on the plan's integration defect (docs/formats.md, "The integration defect")."""
    d = p.defect
    if not d or d.get("tolerance") is None:
        return ""
    shift = max(ld["touch_shift_s"] for ld in d["landings"]) * 1e3
    refined = p.planner.refinements
    mesh = f", mesh refined {refined}× to {'/'.join(map(str, p.planner.phase_elements))} elements" if refined else ""
    if d["within_tolerance"]:
        return f"; integration defect within tolerance (touch ≤ {shift:.2g} ms off{mesh})"
    return f"; integration defect EXCEEDS its tolerance (touch up to {shift:.2g} ms off{mesh}; see the message)"


def _plan_line(p, out_path) -> str:
    """The plan's summary line (and its sensitivities on a second line)."""
    s = p.solver
    sw = ", ".join(f"{v:.3f} s" for v in p.switch_times) or "none"
    line = (f"plan: {s['status']} in {s['solve_time_s']:.3f} s ({s['iterations']} iterations, {s['name']}); "
            f"modes {'-'.join(p.modes)}; switch times {sw}; cost {p.cost:.6g} N²s; "
            f"max violation {p.max_violation:.1e}{_defect_text(p)}"
            + (f" -> {out_path}" if out_path is not None else "")
            + f"; {time.monotonic() - _STARTED_S:.1f} s wall")
    if p.sensitivity:
        line += "\n" + _sensitivity_text(p.sensitivity)
    return line


def _sensitivity_text(sensitivity: dict[str, float]) -> str:
    """The cost's sensitivities per unit of each option as the command line takes it (per degree for the
    angles; the plan keeps dJ/d(field) in SI units)."""
    from graspgait.planner.options import OPTION_OF_FIELD

    parts = []
    for field, v in sensitivity.items():
        o = OPTION_OF_FIELD.get(field)
        if o is None:
            parts.append(f"{field} {v:+.4g} per SI unit")
            continue
        per_unit = o.to_field(1.0) - o.to_field(0.0)  # field units per option unit (the converters are linear)
        unit = {"deg": "degree"}.get(o.unit, o.unit)
        parts.append(f"{o.flag} {v * per_unit:+.4g}{f' per {unit}' if unit else ''}")
    return "sensitivity of the cost, N²s per unit of each option: " + ", ".join(parts)


def do_plan(a, out_path):
    """Check everything, plan, write plan.json to out_path (if given), print the summary line."""
    from graspgait.planner.planfile import save_plan

    if out_path is not None:
        _check_out_file(out_path)
    task, options = _task_and_options(a)
    # a plan `simulate` would refuse is not written either: its duration must be whole simulator steps of the
    # default timestep, within the replay's memory budget
    from graspgait.models.sim_settings import SimSettings

    _replay_steps(task.duration_s, f"--duration {task.duration_s!r}" if a.duration is None else
                  f"--duration {a.duration!r}", SimSettings().timestep_s)
    p = _plan(a, task, options)
    if out_path is not None:
        save_plan(p, out_path)
    _out(_plan_line(p, out_path))
    return p


def _simulate(plan, control: str = "feedforward", settings=None):
    """Replay `plan` in memory; a plan the simulator cannot run is bad input (exit 2)."""
    import warnings

    from graspgait.planner.planfile import PlanFileError
    from graspgait.validate.replay import ReplayDivergedError, ReplayInputError
    from graspgait.validate.simulate import simulate

    import mujoco

    said: list[str] = []  # MuJoCo's own warnings (it would print them): the first goes into the error line
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: said.append(" ".join(str(msg).split())))
    try:
        with warnings.catch_warnings(record=True) as caught:  # numerical warnings are not the user's to read
            warnings.simplefilter("always")
            try:
                report = simulate(plan, control=control, settings=settings, progress=_say)
            except (ReplayInputError, PlanFileError) as e:
                raise CliError(str(e), EXIT_BAD_INPUT) from None
            except ReplayDivergedError as e:
                raise CliError(f"the simulator cannot run this plan: {e}" + (f" (MuJoCo: {said[0]})" if said else ""),
                               EXIT_BAD_INPUT) from None
    finally:
        mujoco.set_mju_user_warning(previous)
    SIGNALS.check()
    try:
        _check_finite_report(report)
    except CliError as e:
        first = next((str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)), None)
        raise CliError(f"{e}{f' ({first})' if first else ''}", e.code) from None
    return report


def _check_tracking_step(control: str, settings) -> None:
    """A tracking replay runs its 1 kHz controller on whole simulator steps: refuse a timestep that does
    not divide its tick, before any work."""
    import math

    from graspgait.validate.control import BenchSpec

    if control != "tracking":
        return
    tick = BenchSpec().tick_s
    n = round(tick / settings.timestep_s)
    if n < 1 or not math.isclose(n * settings.timestep_s, tick, rel_tol=1e-9):
        raise CliError(f"--control tracking runs its controller every {tick * 1e3:g} ms, which must be a whole number "
                       f"of --timestep {settings.timestep_s:g} s steps (e.g. --timestep 0.0001 or 0.0005)",
                       EXIT_BAD_INPUT)


def _replayable(plan, settings) -> None:
    """What the replay will refuse, said before anything is simulated or written."""
    if not plan.ok:
        raise CliError(f"plan status is {plan.status.value!r} ({plan.message or 'no message'}): only a solved plan "
                       f"can be replayed; plan again with graspgait plan", EXIT_BAD_INPUT)
    _replay_steps(plan.task.duration_s, f"the plan's duration_s = {plan.task.duration_s!r} s", settings.timestep_s)
    rho = settings.point_tip_radius_m
    if rho is not None and plan.task.tip_radius_m > 0:
        raise CliError(f"--tip-radius is for point-finger plans (tip radius 0, --constraints paper); this plan's tips "
                       f"have tip_radius_m = {plan.task.tip_radius_m:g} m: leave --tip-radius out", EXIT_BAD_INPUT)
    if rho is not None and rho >= plan.task.disk_radius_m:
        raise CliError(f"--tip-radius {rho:g} must be below the disk radius {plan.task.disk_radius_m:g} m, e.g. 0.001",
                       EXIT_BAD_INPUT)


def _check_video() -> None:
    """--video: refuse before any work when no OpenGL backend or no encoder is here (exit 2, one line)."""
    from graspgait.validate.video import VideoError, check_video_possible

    try:
        check_video_possible()
    except VideoError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None


def _write_outputs(report, out_dir, spawn: bool, plan_line: str | None = None, video: bool = False) -> int:
    """Write the command's files into out_dir as one set (`models.files.OutputSet`): staged, then moved
    into place together once every one is written; on an error or an interrupt nothing of them remains and
    out_dir holds what it held before. A replay.mp4 of an earlier run that this one does not make goes with
    the set it belonged to."""
    import stat
    from pathlib import Path

    from graspgait.models.files import OutputSet
    from graspgait.planner.planfile import save_plan
    from graspgait.validate.logs import open_instructions, write_logs
    from graspgait.validate.metrics import summary_table

    names = (OUTPUT_NAMES if plan_line is not None else OUTPUT_NAMES[1:]) + ((VIDEO_NAME,) if video else ())
    old_video = _lstat(Path(out_dir) / VIDEO_NAME)
    remove = (VIDEO_NAME,) if not video and old_video is not None and stat.S_ISREG(old_video.st_mode) else ()
    _say("writing " + ", ".join(names) + " ...")
    with OutputSet(out_dir, names, remove=remove, critical=SIGNALS.deferred) as stage:
        if plan_line is not None:
            save_plan(report.plan, stage / "plan.json")
        staged = write_logs(report, stage)
        if video:
            from graspgait.validate.video import VideoError, write_video

            try:
                staged["video"] = write_video(report, stage / VIDEO_NAME, progress=_DISPLAY.counter("video frames"))
            except VideoError as e:
                raise CliError(str(e), EXIT_BAD_INPUT) from None
        SIGNALS.check()
    paths = {k: Path(out_dir) / v.name for k, v in staged.items()}
    if plan_line is not None:
        _out(plan_line() if callable(plan_line) else plan_line)  # a callable: says how long the command took
    _out(summary_table(report))
    _out(f"report: {paths['report']}")
    for line in open_instructions(paths):
        _out(line)
    if spawn:
        from graspgait.validate.rerun_log import spawn_viewer

        _out(spawn_viewer(paths["rrd"]))
    return EXIT_OK if report.passed else EXIT_VALIDATION_FAILED


def do_simulate(plan, out_dir, spawn: bool = False, video: bool = False, a=None) -> int:
    """Replay `plan` (a Plan or a plan.json path) in MuJoCo; write report.json and the logs (and with
    `video` replay.mp4) into out_dir once the replay worked; print the summary."""
    from graspgait.planner.planfile import Plan, PlanFileError, load_plan

    _check_out_dir(out_dir, OUTPUT_NAMES[1:] + ((VIDEO_NAME,) if video else ()))
    settings = _settings_from_args(a)
    _check_tracking_step(a.control, settings)
    if video:
        _check_video()
    if not isinstance(plan, Plan):
        try:
            plan = load_plan(plan)
        except PlanFileError as e:
            raise CliError(str(e), EXIT_BAD_INPUT) from None
    _replayable(plan, settings)
    report = _simulate(plan, a.control, settings)
    return _write_outputs(report, out_dir, spawn, video=video)


def do_run(a) -> int:
    """Check everything (task, options, sizes, --out), plan in memory, replay that plan, then write."""
    from pathlib import Path

    if a.constraints == "paper":
        raise CliError("run: --constraints paper plans the paper's point fingers (r = R), which a MuJoCo "
                       "sphere cannot represent; plan with `graspgait plan --constraints paper --out plan.json`, "
                       "then replay on small sphere tips: `graspgait simulate plan.json --tip-radius 0.001`",
                       EXIT_BAD_INPUT)
    _check_out_dir(a.out, OUTPUT_NAMES + ((VIDEO_NAME,) if a.video else ()))
    settings = _settings_from_args(a)
    _check_tracking_step(a.control, settings)
    if a.video:
        _check_video()
    task, options = _task_and_options(a)
    _replay_steps(task.duration_s, f"--duration {task.duration_s!r}" if a.duration is None else
                  f"--duration {a.duration!r}", settings.timestep_s)
    p = _plan(a, task, options)
    _replayable(p, settings)
    report = _simulate(p, a.control, settings)
    return _write_outputs(report, a.out, a.spawn, plan_line=lambda: _plan_line(p, Path(a.out) / "plan.json"),
                          video=a.video)


def do_bench(a) -> int:
    import json

    from graspgait.models.limits import LimitError, check_planner_size
    from graspgait.pipeline.bench import format_table, run_bench

    if a.runs < 1 or any(n < 2 for n in a.elements) or a.trials < 0 or (a.workers is not None and a.workers < 1):
        raise CliError("--runs must be >= 1, --elements >= 2, --trials >= 0 and --workers >= 1", EXIT_BAD_INPUT)
    for n in a.elements:
        try:
            check_planner_size(n, 3, "hermite-simpson")  # the bench plans the default two-switch task
        except LimitError as e:
            raise CliError(f"--elements {n} {e.reason}", EXIT_BAD_INPUT) from None
    from graspgait.pipeline.bench import BENCH_SECTIONS

    sections = BENCH_SECTIONS
    if a.only is not None:
        sections = tuple(x.strip() for x in a.only.split(",") if x.strip())
        bad = [x for x in sections if x not in BENCH_SECTIONS]
        if bad or not sections:
            raise CliError(f"--only {a.only!r}: unknown part {', '.join(bad) or '(none given)'}; "
                           f"allowed: {','.join(BENCH_SECTIONS)}", EXIT_BAD_INPUT)
    res = run_bench(runs=a.runs, elements=tuple(a.elements), progress=_say, trials=a.trials,
                    workers=a.workers, sections=sections)
    if a.json:
        _out(json.dumps(res, indent=1))
    else:
        _out(format_table(res))
    return EXIT_OK


def do_cache(a) -> int:
    """`graspgait cache info|clear`: the planner's compiled kernels and transcription snapshots on disk."""
    from graspgait.planner import cache

    try:
        if a.action == "clear":
            n, snaps = cache.clear()
            also = f" and {snaps} transcription snapshot{'' if snaps == 1 else 's'}" if snaps else ""
            _out(f"removed {n} compiled kernel librar{'y' if n == 1 else 'ies'}{also} from {cache.cache_dir()}")
            return EXIT_OK
        d = cache.info()
    except cache.CacheError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    _out(f"folder: {d['folder']}  (set GRASPGAIT_CACHE to move it)")
    if not d["used"]:
        _out(f"not used: {d['problem']} (the planner plans without it)")
    _out(f"compiler: {d['compiler'] or 'none found (the planner uses its uncompiled kernels)'}; "
          f"compiling {'on' if d['compile_enabled'] else 'off (GRASPGAIT_COMPILE)'}")
    _out(f"{len(d['libraries'])} librar{'y' if len(d['libraries']) == 1 else 'ies'}, {d['transcriptions']} "
          f"transcription snapshot{'' if d['transcriptions'] == 1 else 's'}, {d['bytes'] / 1e6:.1f} MB")
    if d["foreign"]:
        _out(f"{len(d['foreign'])} other entr{'y' if len(d['foreign']) == 1 else 'ies'} the cache did not write "
              f"(never read; `cache clear` refuses this folder): {', '.join(d['foreign'][:5])}"
              f"{' ...' if len(d['foreign']) > 5 else ''}")
    for e in d["libraries"]:
        st = e["structure"]
        what = (f"{'-'.join(st.get('phases', []))} {st.get('transcription', '?')} x "
                f"{st.get('elements_per_phase', ['?'])[0]} elements/phase, {st.get('n_variables', '?')} variables")
        stale = "" if e["current"] else "  (from another graspgait version: unused)"
        _out(f"  {e['key']}  {e['bytes'] / 1e6:5.1f} MB  compiled in {e['compile_s'] or float('nan'):.1f} s  "
              f"{what}{stale}")
    return EXIT_OK


def do_sweep(a) -> int:
    """`graspgait sweep`: parse the grid, run it on the chosen executor, print where the files are."""
    from graspgait.validate.executor import ExecutorError, make_executor
    from graspgait.validate.grid import Grid, GridError, SweepSpec, load_toml, parse_axis
    from graspgait.validate.sweep import CONTROLS, SWEEP_NAMES, SweepError, check_out_dir, resumable_rows, run_sweep

    try:
        axes, extra = (load_toml(a.config) if a.config else ([], {}))
        axes = [*axes, *(parse_axis(g) for g in a.grid)]
        grid = Grid(tuple(axes))
        simulate = a.simulate if a.simulate is not None else extra.get("simulate", [])
        simulate = [s.strip() for s in (simulate.split(",") if isinstance(simulate, str) else simulate) if s.strip()]
        bad = [s for s in simulate if s not in CONTROLS]
        if bad:
            raise GridError(f"--simulate {','.join(bad)}: use a comma-separated list of {', '.join(CONTROLS)}")
        if len(set(simulate)) != len(simulate):
            raise GridError(f"--simulate {','.join(simulate)}: a control mode is repeated")
        fig_axes = a.axes.split(",") if a.axes else extra.get("axes")
        if fig_axes is not None and (len(fig_axes) != 2 or any(n not in grid.names for n in fig_axes)):
            raise GridError(f"--axes {fig_axes}: give two of the grid's axes ({', '.join(grid.names)}), e.g. "
                            f"--axes {','.join(grid.names[:2])}")
        timeout = a.task_timeout if a.task_timeout is not None else extra.get("task_timeout_s")
        if timeout is not None and not timeout > 0:
            raise GridError(f"--task-timeout must be > 0 s, got {timeout}")
        if not 0 < a.connect_timeout <= MAX_CONNECT_TIMEOUT_S:
            raise GridError(f"--connect-timeout must be > 0 and <= {MAX_CONNECT_TIMEOUT_S:g} s, got {a.connect_timeout}")
        spec = SweepSpec(grid, tuple(simulate), tuple(fig_axes) if fig_axes else None, timeout)
        _check_out_dir(a.out, SWEEP_NAMES)
        check_out_dir(a.out, a.resume)
        if a.resume:
            resumable_rows(spec, a.out)  # what it would keep, checked before any worker starts
        executor = make_executor(a.executor, workers=a.workers, address=a.address, connect_timeout_s=a.connect_timeout)
    except (GridError, SweepError, ExecutorError) as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    _say(f"sweep: {plural(grid.size, 'task')} ({' × '.join(f'{n} {len(v)}' for n, v in grid.axes)}), "
         f"replay: {', '.join(simulate) or 'none'}; executor {executor.describe()}")
    try:
        from graspgait.planner.grasp import plan

        res = run_sweep(spec, a.out, executor, planner=plan, resume=a.resume, progress=_DISPLAY.counter("sweep tasks"),
                        critical=SIGNALS.deferred)
    except SweepError as e:  # the folder changed since it was checked
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    finally:
        executor.close()
    solved = sum(r.get("status") == "solved" for r in res.rows)
    retried = sum(bool(r.get("retried")) for r in res.rows)
    errors = sum(r.get("status") == "error" for r in res.rows)
    _out(f"sweep: {plural(len(res.rows), 'task')} ({res.n_run} run now), {solved} solved, {plural(errors, 'error')}, "
         f"{retried} retried"
          f" -> {res.table}")
    _out(f"figure: {res.figure}")
    return EXIT_OK


def _envelope_spec(items: list[str]) -> dict:
    """{factor: values} from the --envelope options, checked (one line says what is wrong)."""
    import math

    from graspgait.validate.perturb import PerturbationError
    from graspgait.validate.study import envelope_factors

    spec: dict = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise CliError(f"--envelope {item!r}: give FACTOR=V1,V2,... (e.g. loop_delay_s=0.001,0.002,0.004)",
                           EXIT_BAD_INPUT)
        values = []
        for v in text.split(","):
            try:
                x = float(v)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise CliError(f"--envelope {item!r}: each value must be a finite number, got {v.strip()!r}",
                               EXIT_BAD_INPUT)
            values.append(x)
        if name in spec:
            raise CliError(f"--envelope: factor {name} given twice", EXIT_BAD_INPUT)
        spec[name] = values
    try:
        return envelope_factors(spec)
    except PerturbationError as e:
        raise CliError(f"--envelope: {e}", EXIT_BAD_INPUT) from None


def do_robustness(a) -> int:
    """`graspgait robustness`: the Monte Carlo study (or the envelope) of one plan on the chosen executor."""
    from graspgait.validate.executor import ExecutorError, make_executor
    from graspgait.validate.study import (ENVELOPE_FIGURE, ENVELOPE_JSON, FIGURE_NAME, JSON_NAME, envelope_summary,
                                          run_envelope, run_study, summary_text, write_envelope, write_study)
    from graspgait.planner.planfile import PlanFileError, load_plan

    if a.trials < 1:
        raise CliError(f"--trials must be >= 1, got {a.trials}", EXIT_BAD_INPUT)
    if a.seed < 0:
        raise CliError(f"--seed must be an integer >= 0, got {a.seed}", EXIT_BAD_INPUT)
    if a.task_timeout is not None and not a.task_timeout > 0:
        raise CliError(f"--task-timeout must be > 0 s, got {a.task_timeout}", EXIT_BAD_INPUT)
    if not 0 < a.connect_timeout <= MAX_CONNECT_TIMEOUT_S:
        raise CliError(f"--connect-timeout must be > 0 and <= {MAX_CONNECT_TIMEOUT_S:g} s, got {a.connect_timeout}",
                       EXIT_BAD_INPUT)
    factors = _envelope_spec(a.envelope)
    names = (ENVELOPE_JSON, ENVELOPE_FIGURE) if factors else (JSON_NAME, FIGURE_NAME)
    _check_out_dir(a.out, names)
    settings = _settings_from_args(a)
    _check_tracking_step(a.control, settings)
    try:
        plan = load_plan(a.plan)
    except PlanFileError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    _replayable(plan, settings)
    try:
        engine = make_executor(a.executor, workers=a.workers, address=a.address,  # checks Ray before any work
                               connect_timeout_s=a.connect_timeout)
        what = engine.describe()
        engine.close()
    except ExecutorError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    common = dict(seed=a.seed, control=a.control, workers=a.workers, executor=a.executor, address=a.address,
                  connect_timeout_s=a.connect_timeout, task_timeout_s=a.task_timeout,
                  distribution=a.distribution, settings=settings,
                  plan_name=a.plan.name)
    try:
        if factors:
            n = a.trials * sum(len(v) for v in factors.values())
            _say(f"envelope: {plural(len(factors), 'factor')}, {plural(a.trials, 'trial')} per value "
                 f"({plural(n, 'trial')}) of {a.plan.name} ({a.control}, {a.distribution} distribution), seed {a.seed}; "
                 f"executor {what}")
            env = run_envelope(plan, factors=factors, trials=a.trials, progress=_DISPLAY.counter("trials"), **common)
        else:
            _say(f"robustness: {plural(a.trials, 'trial')} of {a.plan.name} ({a.control}, {a.distribution} distribution), "
                 f"seed {a.seed}; executor {what}")
            study = run_study(plan, trials=a.trials, progress=_DISPLAY.counter("trials"), **common)
    except ExecutorError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    SIGNALS.check()
    from pathlib import Path

    from graspgait.models.files import OutputSet

    with OutputSet(a.out, names, critical=SIGNALS.deferred) as stage:
        staged = write_envelope(env, stage) if factors else write_study(study, stage)
    paths = {k: Path(a.out) / v.name for k, v in staged.items()}
    if factors:
        _out(envelope_summary(env))
        _out(f"envelope: {paths['json']}  (figure: {paths['figure']}); {env.wall_time_s:.1f} s, executor {what}")
        return EXIT_OK
    _out(summary_text(study))
    _out(f"study: {paths['json']}  (figure: {paths['figure']}); {study.wall_time_s:.1f} s, executor {what}")
    return EXIT_OK


_OTHER_NUMERIC_OPTIONS = ("runs", "timestep", "contact-timeconst", "contact-dampratio", "trials", "seed")
"""Numeric options beyond the plan options of the table (`graspgait.planner.options.OPTIONS`)."""


def _numeric_options() -> dict[str, str]:
    """{argparse dest: option} of every numeric option."""
    from graspgait.planner.options import OPTIONS

    names = [o.name for o in OPTIONS if o.kind in ("float", "int")] + list(_OTHER_NUMERIC_OPTIONS)
    return {n.replace("-", "_"): f"--{n}" for n in names}


def _check_cache_env(command: str | None) -> None:
    """An empty GRASPGAIT_CACHE is an error (it is not taken for the current folder), said before any work."""
    if command not in ("plan", "run", "sweep", "bench", "cache"):
        return
    from graspgait.planner.cache import CacheError, check_env

    try:
        check_env()
    except CacheError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None


def _dispatch(argv: list[str] | None) -> int:
    from graspgait.models.limits import LimitError, memory_budget_bytes

    parser = build_parser()
    a = parser.parse_args(argv)
    for dest, option in _numeric_options().items():  # argparse hands `--alpha=--` over as [] without its type
        v = getattr(a, dest, 0.0)
        if v is None:  # not given: the field's default
            continue
        if isinstance(v, list) and dest == "elements" and a.command == "bench":
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CliError(f"{option} must be a number, got {v!r}", EXIT_BAD_INPUT)
    try:
        memory_budget_bytes()
    except LimitError as e:
        raise CliError(str(e), EXIT_BAD_INPUT) from None
    _check_cache_env(a.command)
    if a.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    global _DISPLAY
    with Display(enabled=not getattr(a, "quiet", False)) as _DISPLAY:
        try:
            return _command(a)
        finally:
            _DISPLAY = NULL


def _command(a) -> int:
    """Run the parsed command (inside the command's progress display)."""
    if a.command == "plan":
        do_plan(a, a.out)
        return EXIT_OK
    if a.command == "simulate":
        return do_simulate(a.plan, a.out, a.spawn, a.video, a)
    if a.command == "run":
        return do_run(a)
    if a.command == "controls":
        return do_controls(a)
    if a.command == "cache":
        return do_cache(a)
    if a.command == "sweep":
        return do_sweep(a)
    if a.command == "robustness":
        return do_robustness(a)
    return do_bench(a)


def run(argv: list[str] | None) -> int:
    """One command with every failure mapped to its exit status and one line on stderr (SIGNALS must be
    installed: `main` or the console script does it)."""
    try:
        try:
            code = _dispatch(argv)
            SIGNALS.check()
            return code
        except CliError as e:
            SIGNALS.check()
            print(f"error: {e}", file=sys.stderr)
            return e.code
        except OSError as e:  # an output that cannot be written: say which of the user's files and why
            SIGNALS.check()
            from graspgait.models.files import target_of

            where = f" {str(target_of(e.filename))!r}" if e.filename else ""
            print(f"error: cannot write{where}: {e.strerror or e} (choose another --out)", file=sys.stderr)
            return EXIT_BAD_INPUT
        except Exception as e:  # a bug in graspgait: still one line, and a way to see the traceback
            SIGNALS.check()
            if os.environ.get("GRASPGAIT_TRACEBACK"):
                raise
            text = str(e).splitlines()[0] if str(e) else ""
            print(f"error: internal error: {type(e).__name__}: {text} (a bug in graspgait; "
                  f"GRASPGAIT_TRACEBACK=1 shows where)", file=sys.stderr)
            return EXIT_INTERNAL
        except SystemExit as e:  # argparse's --help and --version
            return e.code if isinstance(e.code, int) else EXIT_OK
    except KeyboardInterrupt:
        if SIGNALS.signum is None:  # a KeyboardInterrupt nobody's signal raised: count it as Ctrl-C
            import signal

            SIGNALS.signum = signal.SIGINT
        write_line(INTERRUPTED_LINE)
        return SIGNALS.exit_status()


def main(argv: list[str] | None = None) -> int:
    """Run one `graspgait` command in this process; returns its exit status.

    SIGINT and SIGTERM are handled for the call (the previous handlers are back afterwards): the command
    stops, its atomic writers remove their temporary files, and it returns 130 / 143 after printing
    `interrupted`.
    """
    SIGNALS.reset()
    SIGNALS.install()
    try:
        return run(argv)
    finally:
        SIGNALS.restore()


if __name__ == "__main__":
    sys.exit(main())
