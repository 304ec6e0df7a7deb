"""`graspgait bench`: planning time per transcription and grid, fresh-process planning (old path, cold
and warm kernel cache), in-process solver reuse, replay throughput, and run stages.

Every figure is a median over repeated runs (these machines are shared and noisy) and every comparison
is made inside one run; none is asserted by a test. The "old path" is the planner without its kernels:
one flat expression graph differentiated by CasADi, built afresh in every process
(GRASPGAIT_ASSEMBLY=flat, GRASPGAIT_COMPILE=0).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from graspgait.models.task import Task
from graspgait.planner.grasp import PlannerOptions, clear_solver_cache, plan_grasp_gait

TRANSCRIPTIONS = ("hermite-simpson", "trapezoid")
MUMPS_ORDERS = {"auto": 7, "qamd": 6, "amd": 0, "metis": 5}
"""MUMPS fill-reducing orderings compared on every Hermite–Simpson grid (ICNTL(7) values)."""
REUSE_TASKS = 10  # tasks of one structure planned in one process for the reuse figure


def command() -> list[str]:
    """The argv of a fresh `graspgait` process on this interpreter: what the installed console script
    runs (`graspgait.pipeline.console.console`), so timing it times the command a user types (teardown skipped and all)."""
    return [sys.executable, "-c", "import sys; from graspgait.pipeline.console import console; sys.exit(console())"]

def machine_info() -> dict:
    """The machine, Python and library versions a benchmark ran on."""
    import casadi
    import mujoco

    from graspgait import __version__
    from graspgait.planner import cache

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cc = cache.compiler()
    cc_version = None
    if cc:
        try:
            cc_version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=10).stdout.splitlines()[0]
        except (OSError, subprocess.SubprocessError, IndexError):
            cc_version = None
    versions = {"graspgait": __version__, "casadi": casadi.__version__, "numpy": np.__version__,
                "mujoco": mujoco.__version__}
    for mod in ("rerun", "mcap"):
        try:
            versions[mod] = __import__(mod).__version__
        except (ImportError, AttributeError):
            pass
    return {"platform": platform.platform(), "cpu": cpu, "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "python_implementation": platform.python_implementation(),
            "versions": versions, "compiler": cc, "compiler_version": cc_version,
            "compiler_flags": list(cache.CFLAGS)}


def _solve_once(task: Task, opts: PlannerOptions, solver_options: tuple = ()):
    """(build s, solve s, iterations) of one plan from a fresh in-process state (disk cache as it is)."""
    clear_solver_cache()
    o = dataclasses.replace(opts, solver_options=solver_options)
    t0 = time.perf_counter()
    plan = plan_grasp_gait(task, o)
    total = time.perf_counter() - t0
    if not plan.ok:
        raise RuntimeError(f"bench solve failed: {plan.message}")
    solve = plan.solver["solve_time_s"]
    return total - solve, solve, plan.solver["iterations"], plan


def bench_plan(transcription: str, elements: int, runs: int = 5, task: Task = Task(),
               orders: bool = True) -> dict:
    """Median build (transcription + solver set-up, kernels loaded from the disk cache) and IPOPT solve
    time, s, beside the old flat-graph path; for Hermite–Simpson also per MUMPS ordering."""
    opts = PlannerOptions(transcription=transcription, elements=elements)
    t0 = time.perf_counter()
    _solve_once(task, opts)  # fills the disk cache (compiles if it must)
    first_s = time.perf_counter() - t0
    build, solve, iters, fbuild, fsolve = [], [], [], [], []
    for _ in range(runs):
        b, s, it, _p = _solve_once(task, opts)
        build.append(b)
        solve.append(s)
        iters.append(it)
        os.environ["GRASPGAIT_ASSEMBLY"] = "flat"
        try:
            b, s, _it, _p = _solve_once(task, opts)
        finally:
            os.environ.pop("GRASPGAIT_ASSEMBLY", None)
        fbuild.append(b)
        fsolve.append(s)
    med = statistics.median
    row = {"transcription": transcription, "elements_per_phase": elements,
           "build_s_median": med(build), "solve_s_median": med(solve),
           "iterations": int(med(iters)), "runs": runs,
           "flat_build_s_median": med(fbuild), "flat_solve_s_median": med(fsolve),
           "first_plan_s": first_s, "n_variables": _p.solver["n_variables"]}
    if orders and transcription == "hermite-simpson":
        row["mumps_order_solve_s_median"] = {}
        for name, code in MUMPS_ORDERS.items():
            ts = [_solve_once(task, opts, (("ipopt.mumps_pivot_order", code),))[1] for _ in range(runs)]
            row["mumps_order_solve_s_median"][name] = med(ts)
    return row


def _fresh_plan(args: list[str], env: dict) -> float:
    """Wall seconds of one `graspgait plan` in a fresh process."""
    with tempfile.TemporaryDirectory() as d:
        cmd = [*command(), "plan", "--out", str(Path(d) / "plan.json"), *args]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"bench: {' '.join(cmd[3:])} exited {r.returncode}: {r.stderr.strip()[-300:]}")
    return wall


def _await_compiles(folder: Path) -> None:
    """Wait until no detached compile is under way in the cache folder (`planner.cache`)."""
    from graspgait.planner import cache

    deadline = time.monotonic() + cache.COMPILE_TIMEOUT_S
    while cache.background_compiles(folder) and time.monotonic() < deadline:
        time.sleep(0.2)


def bench_process(runs: int = 5, args: tuple[str, ...] = ()) -> dict:
    """`graspgait plan` wall time in fresh processes: the old flat-graph path (no disk cache), a cold
    cache (the transcription included; the compile runs detached and is waited for before the warm
    run), a warm one (transcription snapshot and kernels
    on disk), and the kernels without a compiler (snapshot on disk); runs interleaved."""
    with tempfile.TemporaryDirectory() as cache_dir:
        base = {"GRASPGAIT_CACHE": cache_dir}
        old = {**base, "GRASPGAIT_ASSEMBLY": "flat", "GRASPGAIT_COMPILE": "0"}
        nocc = {**base, "GRASPGAIT_COMPILE": "0"}
        cold, warm, flat, uncompiled = [], [], [], []
        for _ in range(runs):
            for f in Path(cache_dir).iterdir():
                f.unlink()
            cold.append(_fresh_plan(list(args), base))
            _await_compiles(Path(cache_dir))  # the cold plan's detached compile fills the cache for the warm one
            warm.append(_fresh_plan(list(args), base))
            flat.append(_fresh_plan(list(args), old))
            uncompiled.append(_fresh_plan(list(args), nocc))
    med = statistics.median
    return {"args": list(args), "old_path_s_median": med(flat), "cold_cache_s_median": med(cold),
            "warm_cache_s_median": med(warm), "uncompiled_kernels_s_median": med(uncompiled),
            "warm_to_old_ratio": med(warm) / med(flat), "uncompiled_to_old_ratio": med(uncompiled) / med(flat),
            "runs": runs}


def random_tasks(n: int, seed: int = 0) -> list[Task]:
    """Tasks of the default structure (two switches, the default 10 s: the guarded landings' grid is
    sized from the duration): α 14–20°, rotation 45–65°, inertia 0.7–1.5 kg·m², μ 0.8–1.2, f_min
    0.3–0.7 N (each reachable with two switches)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        out.append(Task(workspace_half_angle_rad=np.radians(rng.uniform(14, 20)),
                        rotation_rad=np.radians(rng.uniform(45, 65)),
                        disk_inertia_kgm2=rng.uniform(0.7, 1.5), friction_coefficient=rng.uniform(0.8, 1.2),
                        min_normal_force_N=rng.uniform(0.3, 0.7)))
    return out


def _reuse_child(n_tasks: int) -> None:
    """In this process: plan `n_tasks` random tasks of one structure, then the first one again; print
    per-task seconds (wall, transcription, IPOPT solve) as JSON."""
    out = []
    tasks = random_tasks(n_tasks)
    for task in [*tasks, tasks[0]]:
        t0 = time.perf_counter()
        p = plan_grasp_gait(task)
        out.append({"s": time.perf_counter() - t0, "ok": p.ok, "iterations": p.solver["iterations"],
                    "transcription_s": p.solver["build_time_s"], "solve_s": p.solver["solve_time_s"]})
    print(json.dumps(out))


REUSE_CASES = {"cold_cache": "a new node: no disk cache, the first task transcribes and compiles the kernels",
               "warm_cache": "snapshot and kernels on disk: the first task restores its transcription and loads them"}
"""The two first-task situations `bench_reuse` measures (labels of the table and JSON keys)."""


def bench_reuse(n_tasks: int = REUSE_TASKS) -> dict:
    """Per-task cost of planning many tasks of one structure in one fresh process: the first (which
    transcribes, and compiles or loads the kernels) against the later ones (solver reused).

    Two fresh processes share one empty disk cache: the first meets the structure with no compiled
    kernels or transcription snapshot (`cold_cache`, as a new cluster node does), the second with both on
    disk (`warm_cache`).
    Each plans `n_tasks` different tasks, then the first task again (`same_task_again_s`: the same
    work as the first with the solver reused, so its ratio to the first is what reuse saves without
    the task-to-task spread of IPOPT's iteration counts). The first task's transcription and IPOPT
    seconds are kept beside its wall time so what dominates it is visible.
    """
    res = {}
    with tempfile.TemporaryDirectory() as cache_dir:
        for label in REUSE_CASES:
            r = subprocess.run([sys.executable, "-c", f"from graspgait.pipeline.bench import _reuse_child; "
                                f"_reuse_child({n_tasks})"], env={**os.environ, "GRASPGAIT_CACHE": cache_dir},
                               capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"bench reuse child failed: {r.stderr.strip()[-300:]}")
            rows = json.loads(r.stdout.strip().splitlines()[-1])
            again, rows = rows[-1], rows[:-1]
            first, later = rows[0], [x["s"] for x in rows[1:]]
            later_s = statistics.median(later)
            res[label] = {"first_s": first["s"], "first_transcription_s": first["transcription_s"],
                          "first_solve_s": first["solve_s"], "later_s_median": later_s,
                          "later_solve_s_median": statistics.median(x["solve_s"] for x in rows[1:]),
                          "later_to_first_ratio": later_s / first["s"], "same_task_again_s": again["s"],
                          "same_task_to_first_ratio": again["s"] / first["s"],
                          "solved": sum(x["ok"] for x in rows), "tasks": len(rows)}
    return res


def bench_solvers(runs: int = 5, task: Task = Task()) -> dict:
    """IPOPT beside the paper's augmented Lagrangian on the default problem: median solve s, iterations."""
    out = {}
    for solver in ("ipopt", "auglag"):
        times, stats = [], None
        for _ in range(runs):
            plan = plan_grasp_gait(task, PlannerOptions(solver=solver))
            if not plan.ok:
                raise RuntimeError(f"bench solve with {solver} failed: {plan.message}")
            times.append(plan.solver["solve_time_s"])
            stats = plan.solver
        out[solver] = {"solve_s_median": statistics.median(times), "iterations": stats["iterations"],
                       "newton_iterations": stats.get("newton_iterations"), "cost": plan.cost,
                       "switch_times_s": [float(v) for v in plan.switch_times], "runs": runs}
    return out


def bench_replay(runs: int = 5) -> tuple[dict, dict]:
    """Replay throughput beside bare mj_step throughput, logging cost, and `graspgait run` stages.

    replay_s is the MuJoCo replay with its metrics (`replay` + `compute_report`); logging_s is writing
    sim.mcap and session.rrd; figure_s (matplotlib) is reported apart; the bare baseline is a Python loop
    of mj_step over the same trajectory on the same model. The plan stage is in-process (its solver
    reused after the first run).
    """
    from graspgait.models.mjcf import compile_model
    from graspgait.planner.planfile import save_plan
    from graspgait.validate.figure import write_figure5
    from graspgait.validate.logs import write_logs
    from graspgait.validate.metrics import compute_report
    from graspgait.validate.replay import mj_step_rate, replay

    stages = {"plan": [], "simulate": [], "log": [], "total": []}
    rates, bare, replay_s, log_s, fig_s = [], [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(runs):
            t0 = time.perf_counter()
            plan = plan_grasp_gait(Task())
            save_plan(plan, Path(d) / "plan.json")
            t1 = time.perf_counter()
            rep = replay(plan)
            report = compute_report(plan, rep)
            t2 = time.perf_counter()
            write_logs(report, Path(d), figure=False)  # report.json and the two recordings
            t3 = time.perf_counter()
            write_figure5(plan, rep, Path(d) / "figure5.png")
            t4 = time.perf_counter()
            stages["plan"].append(t1 - t0)
            stages["simulate"].append(t2 - t1)
            stages["log"].append(t4 - t2)
            stages["total"].append(t4 - t0)
            fig_s.append(t4 - t3)
            n = len(rep.t) - 1
            replay_s.append(t2 - t1)
            rates.append(n / (t2 - t1))
            log_s.append(t3 - t2)
            bare.append(mj_step_rate(compile_model(plan.task), n, plan=plan))
    med = statistics.median
    return ({"replay_steps_per_s": med(rates), "mj_step_steps_per_s": med(bare), "logging_s": med(log_s),
             "replay_s": med(replay_s), "logging_to_replay_ratio": med(log_s) / med(replay_s),
             "figure_s": med(fig_s), "runs": runs},
            {k: med(v) for k, v in stages.items()})


SWEEP_BENCH_GRID = ("alpha=14:21:1", "rotation=40:65:5", "switches=2")
"""The plan-only sweep `graspgait bench` times: 48 tasks (the size of the sweep tests' grid) of one NLP
structure (two switches reach every rotation here, and one duration keeps the guarded landings' grid),
so each worker builds its solver once and reuses it."""


def _sweep_items() -> list:
    """The run_point inputs of SWEEP_BENCH_GRID (plan only)."""
    from graspgait.planner.grasp import plan
    from graspgait.validate.grid import Grid, parse_axis

    return [(p, (), plan) for p in Grid(tuple(parse_axis(a) for a in SWEEP_BENCH_GRID)).points()]


CEILING_LOOP_ITERATIONS = 10_000_000
"""Iterations of the pure-CPU loop that measures the machine's own parallel ceiling (~1 s)."""


def _spin(n: int) -> float:
    """Seconds a pure-Python integer loop of n iterations takes here (no memory traffic, no libraries)."""
    t0 = time.perf_counter()
    acc = 0
    for i in range(n):
        acc += i * i % 7
    return time.perf_counter() - t0


def _steal_s() -> float | None:
    """CPU seconds the hypervisor has taken from this virtual machine's cores since boot (the "steal"
    column of Linux's /proc/stat, summed over cores), or None where it is not reported. Time stolen
    while a batch runs slows it without showing in its own CPU time."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK") if fields[0] == "cpu" and len(fields) > 8 else None
    except (OSError, ValueError, IndexError):
        return None


def _stolen(s0: float | None) -> float | None:
    s1 = _steal_s()
    return None if s0 is None or s1 is None else s1 - s0


def _children_cpu_s() -> float:
    t = os.times()
    return t.children_user + t.children_system


def bench_sweep(runs: int = 5, workers: tuple[int, ...] = (1, 2)) -> dict:
    """Tasks per second of a plan-only sweep on the local executor with 1 and with 2 workers.

    The wall time is what a user's sweep pays: starting the workers (spawn, imports) and each worker's
    first task of the structure (its transcription, kernels loaded from the disk cache, which is filled
    first) included. Each run times every worker count back to back, in alternating order, so a run's
    ratio compares figures taken under the same machine load; the speed-up is the median of the runs'
    ratios. Beside it: the workers' CPU seconds per task (higher with more workers when the cores run
    slower all busy: shared caches, memory bandwidth, clock, or a host's other guests), the seconds to
    the first result (start-up), and the 1-minute load average before and after. The machine's own
    ceiling is measured in each run too: the speed-up a pure-CPU loop with nothing shared gets from
    running on k workers at once against one (each loop timed inside its worker, start-up excluded);
    on a virtual machine whose cores are shared with other guests it is below k, and a CPU-bound
    sweep cannot expect more.
    """
    from graspgait.validate.executor import LocalExecutor
    from graspgait.validate.sweep import run_point
    from graspgait.planner.grasp import plan

    items = _sweep_items()
    plan(Task())  # fills the disk cache for the structure (the parent's own solver is not used below)
    rate: dict[int, list[float]] = {k: [] for k in workers}
    cpu: dict[int, list[float]] = {k: [] for k in workers}
    first: dict[int, list[float]] = {k: [] for k in workers}
    stolen: dict[int, list[float]] = {k: [] for k in workers}
    ceiling: dict[int, list[float]] = {k: [] for k in workers if k != 1}
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    for run in range(runs):
        for k in (workers if run % 2 == 0 else workers[::-1]):
            first_at: list[float] = []
            c0, s0 = _children_cpu_s(), _steal_s()
            t0 = time.perf_counter()
            res = LocalExecutor(k).map(run_point, items,
                                       on_result=lambda _r: first_at or first_at.append(time.perf_counter()))
            wall = time.perf_counter() - t0
            if not all(r.ok and r.value["status"] == "solved" for r in res):
                raise RuntimeError("bench sweep: a task did not solve")
            rate[k].append(len(items) / wall)
            cpu[k].append((_children_cpu_s() - c0) / len(items))  # the workers are joined (reaped) by now
            first[k].append(first_at[0] - t0)
            st = _stolen(s0)
            if st is not None:
                stolen[k].append(st / wall)
        alone = LocalExecutor(1).map(_spin, [CEILING_LOOP_ITERATIONS])[0].value
        for k in ceiling:
            together = statistics.mean(r.value for r in LocalExecutor(k).map(_spin, [CEILING_LOOP_ITERATIONS] * k))
            ceiling[k].append(k * alone / together)
    med = statistics.median
    out = {"tasks": len(items), "grid": list(SWEEP_BENCH_GRID), "runs": runs,
           "tasks_per_s_median": {str(k): med(v) for k, v in rate.items()},
           "worker_cpu_s_per_task_median": {str(k): med(v) for k, v in cpu.items()},
           "first_result_s_median": {str(k): med(v) for k, v in first.items()},
           "load_avg_1min": [load_before, os.getloadavg()[0] if hasattr(os, "getloadavg") else None],
           "stolen_cores_median": {str(k): med(v) for k, v in stolen.items() if v} or None,
           "cpu_count": os.cpu_count()}
    if 1 in rate and len(rate) > 1:
        per_run = {str(k): [a / b for a, b in zip(rate[k], rate[1])] for k in rate if k != 1}
        out["speedup_per_run"] = per_run
        out["speedup_median"] = {k: med(v) for k, v in per_run.items()}
    out["machine_ceiling_speedup_per_run"] = {str(k): v for k, v in ceiling.items()}
    out["machine_ceiling_speedup_median"] = {str(k): med(v) for k, v in ceiling.items()}
    return out


def bench_tracking(runs: int = 5) -> dict:
    """Tracking replay throughput (the bench controller in the loop, `validate.tracking`) beside the
    feedforward replay's, same plan, steps/s (medians; each replay alone, without metrics): in the
    nominal model (no sensor noise, the one-step loop delay) and on the bench distribution's trial 0."""
    from graspgait.planner.grasp import plan_grasp_gait
    from graspgait.validate.control import resolve_control
    from graspgait.validate.perturb import BENCH
    from graspgait.validate.replay import replay

    plan = plan_grasp_gait(Task())
    tracking = resolve_control("tracking", plan)  # designed once, as a study does
    draw = BENCH.sample(0, 0, 1e-4)
    rates = {"feedforward": [], "tracking": [], "tracking_bench": []}
    for _ in range(runs):  # interleaved, so load changes hit all alike
        for mode, kw in (("feedforward", {}), ("tracking", {"control": tracking}),
                         ("tracking_bench", {"control": tracking, "perturbation": draw})):
            rep = replay(plan, **kw)
            rates[mode].append((len(rep.t) - 1) / rep.wall_time_s)
    med = statistics.median
    ff, tr, tb = med(rates["feedforward"]), med(rates["tracking"]), med(rates["tracking_bench"])
    return {"feedforward_steps_per_s": ff, "tracking_steps_per_s": tr, "tracking_to_feedforward_ratio": tr / ff,
            "tracking_bench_draw_steps_per_s": tb, "tracking_bench_draw_to_feedforward_ratio": tb / ff,
            "runs": runs}


def bench_robustness(trials: int = 200, workers: int | None = None, serial_trials: int = 5) -> dict:
    """A robustness study of the default plan on K workers beside K-way ideal scaling of one trial.

    trial_s_median is the median wall time of one trial (`run_trial`: model build, replay, metrics) run
    serially in this process, the first `serial_trials` trials of the same study; the study's ideal
    time is trials × trial_s_median / K and `overhead_ratio` is the study's time over it.
    """
    from graspgait.validate.executor import default_workers
    from graspgait.validate.study import run_study, run_trial
    from graspgait.planner.grasp import plan_grasp_gait
    from graspgait.validate.control import resolve_control
    from graspgait.validate.perturb import DEFAULT_DISTRIBUTION
    from graspgait.models.sim_settings import SimSettings

    plan = plan_grasp_gait(Task())
    k = workers or default_workers()
    settings = SimSettings()
    ctl = resolve_control("tracking", plan)
    serial = []
    for i in range(serial_trials):
        job = {"plan": plan, "control": ctl, "settings": settings,
               "perturbation": DEFAULT_DISTRIBUTION.sample(0, i, settings.timestep_s)}
        t0 = time.perf_counter()
        run_trial(job)
        serial.append(time.perf_counter() - t0)
    one = statistics.median(serial)
    s0 = _steal_s()
    study = run_study(plan, trials=trials, seed=0, control="tracking", workers=k)
    st = _stolen(s0)
    ideal = trials * one / k
    return {"trials": trials, "workers": k, "control": "tracking", "study_s": study.wall_time_s,
            "trial_s_median": one, "ideal_s": ideal, "overhead_ratio": study.wall_time_s / ideal,
            "stolen_cores": None if st is None else st / study.wall_time_s, "success_rate": study.success_rate}


BENCH_SECTIONS = ("plan", "process", "reuse", "solvers", "replay", "sweep", "tracking", "robustness")
"""The parts of `run_bench`, in the order they run (`graspgait bench --only`)."""


def run_bench(runs: int = 5, elements: tuple[int, ...] = (30, 60, 120),
              progress: Callable[[str], None] | None = None, trials: int = 200,
              workers: int | None = None, sections: tuple[str, ...] = BENCH_SECTIONS) -> dict:
    """The benchmark object `graspgait bench --json` prints (docs/formats.md): the parts in `sections`
    (default all; a part left out is absent from the object)."""
    unknown = set(sections) - set(BENCH_SECTIONS)
    if unknown:
        raise ValueError(f"unknown bench sections {sorted(unknown)}; known: {', '.join(BENCH_SECTIONS)}")
    say = progress or (lambda _m: None)
    out: dict = {}
    if "plan" in sections:
        out["plan"] = []
        for tr in TRANSCRIPTIONS:
            for n in elements:
                say(f"bench: planning {tr} × {n} elements/phase, {runs} runs (kernels and old path) ...")
                out["plan"].append(bench_plan(tr, n, runs))
    if "process" in sections:
        say(f"bench: `graspgait plan` in fresh processes (old path, cold and warm cache), {runs} runs each ...")
        out["plan_process"] = bench_process(runs)
    if "reuse" in sections:
        say(f"bench: {REUSE_TASKS} tasks of one structure in one process (cold and warm cache) ...")
        out["reuse"] = bench_reuse()
    if "solvers" in sections:
        say(f"bench: IPOPT and augmented Lagrangian on the default task, {runs} runs each ...")
        out["solvers"] = bench_solvers(runs)
    if "replay" in sections:
        say(f"bench: replay and run stages, {runs} runs ...")
        out["replay"], out["run_stages_s"] = bench_replay(runs)
    if "sweep" in sections:
        say(f"bench: a plan-only sweep of {len(_sweep_items())} tasks on 1 and 2 local workers, {runs} runs each ...")
        out["sweep"] = bench_sweep(runs)
    if "tracking" in sections:
        say(f"bench: tracking against feedforward replay, {runs} runs ...")
        out["tracking"] = bench_tracking(runs)
    if "robustness" in sections and trials > 0:
        say(f"bench: robustness study, {trials} tracking trials ...")
        out["robustness"] = bench_robustness(trials, workers)
    out["machine"] = machine_info()
    return out


def format_table(res: dict) -> str:
    """A table a person reads at a glance."""
    m = res.get("machine", {})
    lines = []
    if m:
        v = m["versions"]
        lines.append(f"machine: {m['cpu']}, {m['cpu_count']} cores, {m['platform']}; Python {m['python']}; "
                     + ", ".join(f"{k} {x}" for k, x in v.items()) + f"; compiler {m['compiler_version'] or 'none'}")
        lines.append("")
    if res.get("plan"):
        lines.append(f"{'transcription':<16} {'elements':>8} {'build s':>9} {'solve s':>9} {'iters':>6} {'runs':>5}"
                     f" {'old build s':>12} {'old solve s':>12}")
    for r in res.get("plan", []):
        lines.append(f"{r['transcription']:<16} {r['elements_per_phase']:>8} {r['build_s_median']:>9.3f} "
                     f"{r['solve_s_median']:>9.3f} {r['iterations']:>6} {r['runs']:>5} "
                     f"{r.get('flat_build_s_median', float('nan')):>12.3f} {r.get('flat_solve_s_median', float('nan')):>12.3f}")
    orders = [r for r in res.get("plan", []) if "mumps_order_solve_s_median" in r]
    if orders:
        lines.append("")
        lines.append("MUMPS ordering, solve s (Hermite–Simpson): " + "; ".join(
            f"{r['elements_per_phase']} el.: " + ", ".join(f"{k} {v:.3f}" for k, v in r["mumps_order_solve_s_median"].items())
            for r in orders))
    pp = res.get("plan_process")
    if pp:
        lines.append("")
        lines.append(f"`graspgait plan`, fresh process (median of {pp['runs']}): old path {pp['old_path_s_median']:.3f} s; "
                     f"cold cache (compiles) {pp['cold_cache_s_median']:.3f} s; warm cache {pp['warm_cache_s_median']:.3f} s "
                     f"({pp['warm_to_old_ratio']:.2f}× old); uncompiled kernels {pp['uncompiled_kernels_s_median']:.3f} s "
                     f"({pp['uncompiled_to_old_ratio']:.2f}× old)")
    ru = res.get("reuse")
    if ru:
        n = next(iter(ru.values()))["tasks"]
        lines.append(f"solver reuse: one fresh process plans {n} tasks of one structure (later = tasks 2..{n}):")
        for k, v in ru.items():
            split = (f" (transcription {v['first_transcription_s']:.3f} s, IPOPT {v['first_solve_s']:.3f} s)"
                     if "first_transcription_s" in v else "")
            again = (f"; the first task again {v['same_task_again_s']:.3f} s ({v['same_task_to_first_ratio']:.2f}×)"
                     if "same_task_again_s" in v else "")
            lines.append(f"  {k.replace('_', ' ')} ({REUSE_CASES.get(k, '')}): first {v['first_s']:.3f} s{split}, "
                         f"later {v['later_s_median']:.3f} s median = {v['later_to_first_ratio']:.2f}× first{again}; "
                         f"{v['solved']}/{v['tasks']} solved")
    lines.append("")
    for name, r in res.get("solvers", {}).items():
        newton = f", {r['newton_iterations']} Newton steps" if r.get("newton_iterations") else ""
        lines.append(f"solver {name:<7} default task: solve {r['solve_s_median']:.3f} s, {r['iterations']} iterations"
                     f"{newton}; switch times {', '.join(f'{v:.4f}' for v in r['switch_times_s'])} s; "
                     f"cost {r['cost']:.8g}")
    rp = res.get("replay")
    if rp:
        lines.append("")
        lines.append(f"replay: {rp['replay_steps_per_s']:,.0f} steps/s with metrics vs bare mj_step "
                     f"{rp['mj_step_steps_per_s']:,.0f} steps/s (ratio {rp['replay_steps_per_s'] / rp['mj_step_steps_per_s']:.2f}); "
                     f"replay {rp['replay_s']:.3f} s, logging sim.mcap + session.rrd {rp['logging_s']:.3f} s "
                     f"({rp['logging_s'] / rp['replay_s']:.2f}× replay), figure5.png {rp['figure_s']:.3f} s")
    sw = res.get("sweep")
    if sw:
        rates = ", ".join(f"{k} worker{'s' if k != '1' else ''} {v:.2f} tasks/s" for k, v in sw["tasks_per_s_median"].items())
        sp = ", ".join(f"{v:.2f}× with {k} (runs: {', '.join(f'{x:.2f}' for x in sw.get('speedup_per_run', {}).get(k, []))})"
                       for k, v in sw.get("speedup_median", {}).items())
        lines.append(f"sweep ({sw['tasks']} plan-only tasks, local executor, start-up included, median of {sw['runs']}): "
                     f"{rates}; speed-up {sp}")
        if sw.get("machine_ceiling_speedup_median"):
            lines.append("  this machine's ceiling (a pure-CPU loop on k workers at once against one, same runs): "
                         + ", ".join(f"{v:.2f}× with {k} (runs: "
                                     + ", ".join(f"{x:.2f}" for x in sw.get("machine_ceiling_speedup_per_run", {}).get(k, []))
                                     + ")" for k, v in sw["machine_ceiling_speedup_median"].items()))
        if "worker_cpu_s_per_task_median" in sw:
            load = sw.get("load_avg_1min") or [None, None]
            lines.append("  worker CPU s per task: " + ", ".join(
                f"{k} worker{'s' if k != '1' else ''} {v:.3f}" for k, v in sw["worker_cpu_s_per_task_median"].items())
                + "; first result after: " + ", ".join(f"{v:.2f} s" for v in sw["first_result_s_median"].values())
                + (f"; load average {load[0]:.2f} -> {load[1]:.2f} on {sw['cpu_count']} cores" if None not in load else ""))
        if sw.get("stolen_cores_median"):
            lines.append("  cores taken by the hypervisor while the sweep ran (steal): " + ", ".join(
                f"{k} worker{'s' if k != '1' else ''} {v:.3f}" for k, v in sw["stolen_cores_median"].items()))
    st = res.get("run_stages_s")
    if st:
        lines.append("run stages (median s): " + ", ".join(f"{k} {v:.3f}" for k, v in st.items()))
    tr = res.get("tracking")
    if tr:
        lines.append(f"tracking replay: {tr['tracking_steps_per_s']:,.0f} steps/s vs feedforward "
                     f"{tr['feedforward_steps_per_s']:,.0f} steps/s (ratio {tr['tracking_to_feedforward_ratio']:.2f}); "
                     f"on a bench draw {tr['tracking_bench_draw_steps_per_s']:,.0f} steps/s "
                     f"(ratio {tr['tracking_bench_draw_to_feedforward_ratio']:.2f})")
    rb = res.get("robustness")
    if rb:
        lines.append(f"robustness: {rb['trials']} {rb['control']} trials on {rb['workers']} workers in "
                     f"{rb['study_s']:.1f} s; one trial {rb['trial_s_median']:.3f} s, ideal {rb['ideal_s']:.1f} s "
                     f"(ratio {rb['overhead_ratio']:.2f}); success {100 * rb['success_rate']:.1f} %"
                     + (f"; hypervisor steal {rb['stolen_cores']:.3f} cores" if rb.get("stolen_cores") is not None else ""))
    return "\n".join(lines)

