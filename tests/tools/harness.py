"""The measurement harness: `graspgait run` over many option sets, in parallel, tabulated.

Each case is a `graspgait run` option string (exactly what a user types); it is planned and replayed
the way `graspgait run` does it, and the row records pass/fail, the thresholds missed, the key metrics
and, per planned landing and lift-off, the radial position and velocity error of the finger (the
figures the landing and lift-off margins are derived from).

    python -m tools.harness grid   [--control tracking] [--workers K] [--json out.json]
    python -m tools.harness family --n 50 --seed 1 [...]

`GRID` is 20 option sets across the task space; `random_family(n, seed)` draws valid tasks over the ranges below
(every draw is reachable with `--switches auto`, so a case that fails is the pipeline's failure).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
from typing import Any

import numpy as np

GRID = (
    "", "--alpha 18 --switches auto", "--alpha 35 --switches auto", "--alpha 20 --switches 3",
    "--rotation 30 --switches auto", "--rotation 100 --switches auto", "--duration 6", "--duration 15",
    "--duration 25", "--friction 0.5", "--friction 1.2", "--inertia 0.5", "--inertia 2",
    "--min-normal-force 0.3", "--elements 20", "--elements 45", "--switches 4",
    "--alpha 28 --rotation 50 --duration 8 --friction 0.6 --switches auto",
    "--alpha 16 --rotation 110 --duration 18 --inertia 1.5 --switches auto", "--alpha 24 --duration 12",
)
"""20 `graspgait run` option sets: the paper's task, single options varied, and a few combinations."""

FAMILY_RANGES = {
    "alpha": (12.0, 40.0),  # deg
    "rotation": (15.0, 130.0),  # deg (redrawn until reachable with at most 6 switches)
    "duration": (4.0, 30.0),  # s, rounded to 0.1 s
    "inertia": (0.3, 3.0),  # kg·m², log-uniform
    "friction": (0.4, 1.5),
    "min_normal_force": (0.2, 1.0),  # N
    "elements": (15, 50),
}
"""Ranges of the random task family (uniform unless noted)."""

LANDING_PROBE_S = (0.05, 0.01)
"""Before each planned landing, the finger's radial error is read this long before it (if not yet in
contact): the error the landing design must absorb."""
LIFTOFF_PROBE_S = 0.02
"""After each planned lift-off, the finger's radial velocity error is read this long after it."""


def random_family(n: int, seed: int) -> list[str]:
    """`n` random valid `graspgait run` option strings, reproducible from `seed`."""
    from graspgait.models.task import Task, TaskError

    rng = np.random.default_rng(seed)
    out = []
    lo = FAMILY_RANGES
    while len(out) < n:
        alpha = rng.uniform(*lo["alpha"])
        rot = rng.uniform(*lo["rotation"])
        dur = round(rng.uniform(*lo["duration"]), 1)
        inertia = float(np.exp(rng.uniform(*np.log(lo["inertia"]))))
        mu = rng.uniform(*lo["friction"])
        fmin = rng.uniform(*lo["min_normal_force"])
        el = int(rng.integers(lo["elements"][0], lo["elements"][1] + 1))
        try:
            need = Task(workspace_half_angle_rad=math.radians(alpha), rotation_rad=math.radians(rot)).min_switches()
        except TaskError:
            continue
        if need is None or need > 6:
            continue
        out.append(f"--alpha {alpha:.2f} --rotation {rot:.2f} --duration {dur:.1f} --inertia {inertia:.3f} "
                   f"--friction {mu:.3f} --min-normal-force {fmin:.3f} --elements {el} --switches auto")
    return out


def _radial_errors(report) -> dict[str, list[float]]:
    """Per planned landing: r_sim − r_plan (µm) and ṙ_sim − ṙ_plan (µm/s) LANDING_PROBE_S before it, if
    the finger is not yet in contact; per lift-off: the radial velocity error LIFTOFF_PROBE_S after."""
    from graspgait.models.state import FINGER

    rep, plan = report.replay, report.plan
    t, xs, xp = rep.t, rep.x_sim, rep.x_plan
    out: dict[str, list[float]] = {f"landing_dr_um@{int(p * 1e3)}ms": [] for p in LANDING_PROBE_S}
    out.update({f"landing_drdot_um_s@{int(p * 1e3)}ms": [] for p in LANDING_PROBE_S})
    out["liftoff_drdot_um_s"] = []
    for e in report.switch_events:
        f = FINGER[e["finger"]]
        col = e["finger"] - 1
        if e["kind"] == "make":
            for probe in LANDING_PROBE_S:
                k = int(round((e["planned_time_s"] - probe) / rep.timestep_s))
                if k <= 0 or k >= len(t):
                    continue
                # not yet in contact since its lift-off: a probe of the free flight
                k0 = max(0, k - int(round(0.2 / rep.timestep_s)))
                if rep.in_contact[k0:k + 1, col].any():
                    continue
                out[f"landing_dr_um@{int(probe * 1e3)}ms"].append(float((xs[k, f.r] - xp[k, f.r]) * 1e6))
                out[f"landing_drdot_um_s@{int(probe * 1e3)}ms"].append(float((xs[k, f.r_dot] - xp[k, f.r_dot]) * 1e6))
        elif e["planned_time_s"] > 0:
            k = int(round((e["planned_time_s"] + LIFTOFF_PROBE_S) / rep.timestep_s))
            if k < len(t):
                out["liftoff_drdot_um_s"].append(float((xs[k, f.r_dot] - xp[k, f.r_dot]) * 1e6))
    return out


def open_loop_growth(plan) -> float:
    """Σ_j λ_j·T_j over the contact phases: the e-foldings by which an open-loop replay amplifies an error.

    A finger that pushes the disk with a world-fixed force F toward the axis is unstable in rolling: turned
    by δ with the disk, the force gains a tangential part F·δ, so (R+ρ)·(m + I/R²)·δ̈ = F·δ, growth rate
    λ = sqrt(F / ((R+ρ)(m + I/R²))) with F the planned push (−u·e_r, its mean over the phase).
    """
    from graspgait.models.state import FINGER, PolarFrame

    task = plan.task
    bounds = np.concatenate([[0.0], plan.switch_times, [task.duration_s]])
    total = 0.0
    for j in range(task.n_switches + 1):
        c = task.contact_finger(j)
        f = FINGER[c]
        m = plan.phase == j
        u_r, _ = PolarFrame(plan.x[m, f.theta]).to_polar(plan.u[m, f.ux], plan.u[m, f.uy])
        push = max(float(np.mean(-u_r)), 0.0)
        inertia = task.finger_mass_kg[c - 1] + task.disk_inertia_kgm2 / task.disk_radius_m**2
        total += math.sqrt(push / (task.contact_radius_m * inertia)) * (bounds[j + 1] - bounds[j])
    return total


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """Plan and replay one case {"args": "...", "control": "feedforward"|"tracking", "settings": {...}}
    as `graspgait run` would; a row of figures (module docstring). Picklable, for the executor."""
    import time

    from graspgait.pipeline import cli
    from graspgait.planner.grasp import InfeasibleTaskError, plan
    from graspgait.validate.simulate import simulate

    args = case["args"]
    log = case.get("log")
    if log:
        with open(log, "a") as f:
            f.write(f"start {args}\n")
    a = cli.build_parser().parse_args(["run", *shlex.split(args)])
    task, options = cli._task_and_options(a)
    if case.get("max_solve_s"):  # a measurement budget: a solve that needs more counts as "no plan"
        options = dataclasses.replace(options, solver_options=(("ipopt.max_cpu_time", float(case["max_solve_s"])),))
    row: dict[str, Any] = {"args": args, "control": case.get("control", "feedforward")}
    t0 = time.perf_counter()
    try:
        p = plan(task, options, switches=a.switches)
    except InfeasibleTaskError as e:
        return {**row, "status": "infeasible", "passed": False, "failed": ["plan"], "message": str(e)}
    row["plan_s"] = time.perf_counter() - t0
    row["n_switches"] = p.task.n_switches
    row["open_loop_growth"] = open_loop_growth(p) if p.ok else None
    if not p.ok:
        return {**row, "status": "no plan", "passed": False, "failed": ["plan"], "message": p.message}
    kw = {}
    if case.get("control", "feedforward") != "feedforward":
        kw["control"] = case["control"]
    if case.get("settings"):
        from graspgait.models.sim_settings import SimSettings

        kw["settings"] = SimSettings(**case["settings"])
    t1 = time.perf_counter()
    report = simulate(p, **kw)
    row["simulate_s"] = time.perf_counter() - t1
    m = report.metrics
    keep = ("final_angle_error_deg", "max_angle_error_deg", "finger_position_error_max_mm", "max_slip_mm",
            "max_penetration_mm", "n_spurious_contact_events", "n_missing_contact_events",
            "liftoff_timing_error_max_ms", "landing_timing_error_max_ms", "max_friction_usage_ratio")
    row.update(status="replayed", passed=report.passed, failed=report.failed, metrics={k: m.get(k) for k in keep},
               events=[(e["finger"], e["kind"], e["error_ms"]) for e in report.switch_events],
               radial=_radial_errors(report), duration_s=p.task.duration_s)
    if log:
        with open(log, "a") as f:
            f.write(f"done {'pass' if report.passed else 'FAIL'} {row['plan_s']:.1f}+{row['simulate_s']:.1f} s {args}\n")
            f.write("row " + json.dumps(row) + "\n")
    return row


def sweep(args_list: list[str], control: str = "feedforward", settings: dict | None = None,
          workers: int | None = None, progress=None, log: str | None = None,
          max_solve_s: float | None = None) -> list[dict[str, Any]]:
    """Run every option string of `args_list`; rows in order (a crashing case has "status": "error")."""
    from graspgait.validate.executor import LocalExecutor

    cases = [{"args": a, "control": control, "settings": settings or {}, "log": log, "max_solve_s": max_solve_s}
             for a in args_list]
    rows = []
    for c, o in zip(cases, LocalExecutor(workers).map(run_case, cases, progress=progress)):
        rows.append(o.value if o.ok else {"args": c["args"], "control": control, "status": "error",
                                          "passed": False, "failed": ["error"], "message": o.error})
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """One line per case and a pass count."""
    lines = [f"{'ok':<4} {'final°':>8} {'land ms':>8} {'lift ms':>8} {'spur':>4} {'miss':>4} {'slip mm':>8}  "
             f"option set / failed"]
    for r in rows:
        m = r.get("metrics") or {}

        def g(k, fmt):
            v = m.get(k)
            return "-" if v is None else format(v, fmt)
        lines.append(f"{'pass' if r['passed'] else 'FAIL':<4} {g('final_angle_error_deg', '.4f'):>8} "
                     f"{g('landing_timing_error_max_ms', '.1f'):>8} {g('liftoff_timing_error_max_ms', '.1f'):>8} "
                     f"{g('n_spurious_contact_events', 'd'):>4} {g('n_missing_contact_events', 'd'):>4} "
                     f"{g('max_slip_mm', '.3f'):>8}  {r['args'] or '(default)'}"
                     + ("" if r["passed"] else f"  [{', '.join(r['failed'])}{' ' + r['message'][:120] if r.get('message') else ''}]"))
    n = sum(r["passed"] for r in rows)
    lines.append(f"passed {n} of {len(rows)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.harness", description=__doc__.split("\n")[0])
    ap.add_argument("which", choices=("grid", "family"))
    ap.add_argument("--n", type=int, default=50, help="family size")
    ap.add_argument("--seed", type=int, default=1, help="family seed")
    ap.add_argument("--control", default="feedforward")
    ap.add_argument("--settings", default="", help="SimSettings fields as JSON, e.g. '{\"timestep_s\": 0.001}'")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", default=None, help="write the rows here")
    ap.add_argument("--log", default=None, help="append a line per case started and finished to this file")
    ap.add_argument("--max-solve-s", type=float, default=None, help="IPOPT CPU-time budget per solve, s")
    a = ap.parse_args(argv)
    cases = list(GRID) if a.which == "grid" else random_family(a.n, a.seed)

    def bar(done, total):
        print(f"\r{done}/{total}", end="", file=sys.stderr, flush=True)
    rows = sweep(cases, a.control, json.loads(a.settings) if a.settings else None, a.workers, bar, a.log,
                 a.max_solve_s)
    print(file=sys.stderr)
    if a.json:
        from graspgait.models.files import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=1) + "\n")
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
