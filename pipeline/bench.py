"""`graspgait bench`: planning time per transcription and grid, replay throughput, and run stages.

Every figure is a median over repeated runs (these machines are shared and noisy); none is asserted
by a test.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

from graspgait.models.task import Task
from graspgait.planner.grasp import PlannerOptions, build_problem

TRANSCRIPTIONS = ("hermite-simpson", "trapezoid")


def bench_plan(transcription: str, elements: int, runs: int = 5, task: Task = Task()) -> dict:
    """Median build (transcription + solver setup with derivatives) and IPOPT solve time, s."""
    build, solve, iters = [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        nlp = build_problem(task, PlannerOptions(transcription=transcription, elements=elements)).transcribe(
            transcription)
        solver = nlp.ipopt_solver()
        t1 = time.perf_counter()
        sol = solver(x0=nlp.w0, lbx=nlp.lbw, ubx=nlp.ubw, lbg=nlp.lbg, ubg=nlp.ubg)
        t2 = time.perf_counter()
        st = solver.stats()
        if not st["success"]:
            raise RuntimeError(f"bench solve failed: {st['return_status']}")
        build.append(t1 - t0)
        solve.append(t2 - t1)
        iters.append(int(st["iter_count"]))
        del sol
    return {"transcription": transcription, "elements_per_phase": elements,
            "build_s_median": statistics.median(build), "solve_s_median": statistics.median(solve),
            "iterations": int(statistics.median(iters)), "runs": runs}


def bench_solvers(runs: int = 5, task: Task = Task()) -> dict:
    """IPOPT beside the paper's augmented Lagrangian on the default problem: median solve s, iterations."""
    from graspgait.planner.grasp import plan_grasp_gait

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
    of mj_step over the same trajectory on the same model.
    """
    from graspgait.models.mjcf import compile_model
    from graspgait.planner.grasp import plan_grasp_gait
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


def bench_tracking(runs: int = 5) -> dict:
    """Tracking replay throughput beside the feedforward replay's, same plan and model, steps/s
    (medians; each replay alone, without metrics)."""
    from graspgait.planner.grasp import plan_grasp_gait
    from graspgait.validate.replay import replay

    plan = plan_grasp_gait(Task())
    rates = {"feedforward": [], "tracking": []}
    for _ in range(runs):
        for mode in rates:  # interleaved, so load changes hit both alike
            rep = replay(plan, control=mode)
            rates[mode].append((len(rep.t) - 1) / rep.wall_time_s)
    med = statistics.median
    ff, tr = med(rates["feedforward"]), med(rates["tracking"])
    return {"feedforward_steps_per_s": ff, "tracking_steps_per_s": tr, "tracking_to_feedforward_ratio": tr / ff,
            "runs": runs}


def bench_robustness(trials: int = 200, workers: int | None = None, serial_trials: int = 5) -> dict:
    """A robustness study of the default plan on K workers beside K-way ideal scaling of one trial.

    trial_s_median is the median wall time of one trial (`run_trial`: model build, replay, metrics) run
    serially in this process, the first `serial_trials` trials of the same study; the study's ideal
    time is trials × trial_s_median / K and `overhead_ratio` is the study's time over it.
    """
    from graspgait.pipeline.executor import default_workers
    from graspgait.pipeline.robustness import run_study, run_trial
    from graspgait.planner.grasp import plan_grasp_gait
    from graspgait.validate.control import resolve_control
    from graspgait.validate.perturb import DEFAULT_DISTRIBUTION
    from graspgait.models.mjcf import SimSettings

    plan = plan_grasp_gait(Task())
    k = workers or default_workers()
    settings = SimSettings()
    ctl = resolve_control("tracking", plan.task)
    serial = []
    for i in range(serial_trials):
        job = {"plan": plan, "control": ctl, "settings": settings,
               "perturbation": DEFAULT_DISTRIBUTION.sample(0, i, settings.timestep_s)}
        t0 = time.perf_counter()
        run_trial(job)
        serial.append(time.perf_counter() - t0)
    one = statistics.median(serial)
    study = run_study(plan, trials=trials, seed=0, control="tracking", workers=k)
    ideal = trials * one / k
    return {"trials": trials, "workers": k, "control": "tracking", "study_s": study.wall_time_s,
            "trial_s_median": one, "ideal_s": ideal, "overhead_ratio": study.wall_time_s / ideal,
            "success_rate": study.success_rate}


def run_bench(runs: int = 5, elements: tuple[int, ...] = (30, 60, 120),
              progress: Callable[[str], None] | None = None, trials: int = 200,
              workers: int | None = None) -> dict:
    """The benchmark object `graspgait bench --json` prints (docs/formats.md)."""
    say = progress or (lambda _m: None)
    plan_rows = []
    for tr in TRANSCRIPTIONS:
        for n in elements:
            say(f"bench: planning {tr} × {n} elements/phase, {runs} runs ...")
            plan_rows.append(bench_plan(tr, n, runs))
    say(f"bench: IPOPT and augmented Lagrangian on the default task, {runs} runs each ...")
    solvers = bench_solvers(runs)
    say(f"bench: replay and run stages, {runs} runs ...")
    replay, stages = bench_replay(runs)
    say(f"bench: tracking against feedforward replay, {runs} runs ...")
    tracking = bench_tracking(runs)
    out = {"plan": plan_rows, "solvers": solvers, "replay": replay, "run_stages_s": stages, "tracking": tracking}
    if trials > 0:
        say(f"bench: robustness study, {trials} trials ...")
        out["robustness"] = bench_robustness(trials, workers)
    return out


def format_table(res: dict) -> str:
    """A table a person reads at a glance."""
    lines = [f"{'transcription':<16} {'elements':>8} {'build s':>9} {'solve s':>9} {'iters':>6} {'runs':>5}"]
    for r in res["plan"]:
        lines.append(f"{r['transcription']:<16} {r['elements_per_phase']:>8} {r['build_s_median']:>9.3f} "
                     f"{r['solve_s_median']:>9.3f} {r['iterations']:>6} {r['runs']:>5}")
    lines.append("")
    for name, r in res["solvers"].items():
        newton = f", {r['newton_iterations']} Newton steps" if r.get("newton_iterations") else ""
        lines.append(f"solver {name:<7} default task: solve {r['solve_s_median']:.3f} s, {r['iterations']} iterations"
                     f"{newton}; switch times {', '.join(f'{v:.4f}' for v in r['switch_times_s'])} s; "
                     f"cost {r['cost']:.8g}")
    rp = res["replay"]
    lines.append("")
    lines.append(f"replay: {rp['replay_steps_per_s']:,.0f} steps/s with metrics vs bare mj_step "
                 f"{rp['mj_step_steps_per_s']:,.0f} steps/s (ratio {rp['replay_steps_per_s'] / rp['mj_step_steps_per_s']:.2f}); "
                 f"replay {rp['replay_s']:.3f} s, logging sim.mcap + session.rrd {rp['logging_s']:.3f} s "
                 f"({rp['logging_s'] / rp['replay_s']:.2f}× replay), figure5.png {rp['figure_s']:.3f} s")
    st = res["run_stages_s"]
    lines.append("run stages (median s): " + ", ".join(f"{k} {v:.3f}" for k, v in st.items()))
    tr = res.get("tracking")
    if tr:
        lines.append(f"tracking replay: {tr['tracking_steps_per_s']:,.0f} steps/s vs feedforward "
                     f"{tr['feedforward_steps_per_s']:,.0f} steps/s (ratio {tr['tracking_to_feedforward_ratio']:.2f})")
    rb = res.get("robustness")
    if rb:
        lines.append(f"robustness: {rb['trials']} {rb['control']} trials on {rb['workers']} workers in "
                     f"{rb['study_s']:.1f} s; one trial {rb['trial_s_median']:.3f} s, ideal {rb['ideal_s']:.1f} s "
                     f"(ratio {rb['overhead_ratio']:.2f}); success {100 * rb['success_rate']:.1f} %")
    return "\n".join(lines)
