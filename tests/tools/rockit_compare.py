"""graspgait beside rockit on the default grasp-gait task: time to plan in a fresh process.

    python -m tools.rockit_compare [--runs N] [--elements N] [--json]

needs the optional extra ``rockit`` (``pip install 'graspgait[rockit]'``, which installs rockit-meco).
Both planners run in fresh processes, interleaved, in one run of this script: `graspgait plan
--elements N` as the installed console script runs it (`console.command`), with a warm cache (its
bytecode, kernels and transcription are cached once before timing, as an installed graspgait has them
after its first plan of that structure), and the same task posed in rockit as three free-time stages,
each Radau collocation of degree 3 on N intervals, solved by IPOPT (MUMPS) with the same tolerances
and MUMPS settings (`planner.ocp`: QAMD ordering, workspace), and the monotone barrier rule, which
suits rockit's NLP better: rockit gets the better of each choice measured on its NLP.

What differs between the two NLPs (rockit cannot pose the grasp gait identically):
- controls: rockit's are piecewise constant per interval, graspgait's Hermite–Simpson inputs are
  quadratic per element (so the optima differ slightly);
- path constraints: rockit imposes them at the interval starts and the stage end (its control grid),
  graspgait at every knot and element midpoint, and it also bounds each element's cubic through its
  Bézier points;
- stages: rockit stitches the stages by equality rows between separate state variables and its
  stage times t0, T are free variables linked by tf_j = t0_{j+1}; graspgait shares the switch knot and
  carries the switch times themselves;
- the clearance bound and the unloading ramp read the phase fraction (t − t0)/T in both.
- landings: both plan the paper's no-impact landings (`--landing-speed 0`); rockit's unload floor is
  graspgait's first-solve floor (graspgait may solve once more with the floor of its plan's peak input,
  and its time includes that solve);
Everything else is the same: eqs. 17–18 with the sticking contact force, ½∫|u|² dt, the landing,
workspace, friction-cone, normal-force and hold conditions, the same initial guess and switch guess.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from graspgait.pipeline.console import command


def rockit_child(elements: int) -> dict:
    """Build and solve the default task in rockit in this process; return timings and the optimum."""
    t_import = time.perf_counter()
    import casadi as ca
    import numpy as np
    import rockit

    from graspgait.models.state import CONE_AXIS_RAD, FINGER, FINGERS, NX, PHI, PHI_DOT, normal_tangential, other
    from graspgait.models.task import Task
    from graspgait.models.dynamics import finger_disk_rhs, sticking_contact_force
    from graspgait.planner.grasp import (LINEAR_SOLVER_OPTIONS, MIN_PHASE_FRACTION, PlannerOptions, contact_floor_N,
                                         initial_guess, initial_state)
    from graspgait.planner.solvers import ipopt_settings

    import rockit.direct_collocation as rdc

    if not hasattr(rdc, "kron"):  # rockit 0.6.7's DirectCollocation.set_initial calls kron without importing it
        rdc.kron = ca.kron
    t0 = time.perf_counter()
    task, opts = Task(landing_speed_m_s=0.0), PlannerOptions()  # no-impact landings (rockit has no reset map here)
    R, Rc, alpha = task.disk_radius_m, task.contact_radius_m, task.workspace_half_angle_rad
    mu, fmin = task.friction_coefficient * opts.friction_margin, task.min_normal_force_N
    # the floor of graspgait's first solve (f_min as the peak-input estimate); graspgait may solve once more
    # with the floor of the plan's own peak input, which its timing includes
    f_lift, w_unload = min(contact_floor_N(task, opts, fmin), fmin), opts.unload_fraction
    guesses, switch_guess = initial_guess(task)
    bt = np.concatenate([[0.0], switch_guess, [task.duration_s]])
    ocp = rockit.Ocp()
    stages = []
    for j in range(task.n_switches + 1):
        st = ocp.stage(t0=rockit.FreeTime(bt[j]), T=rockit.FreeTime(bt[j + 1] - bt[j]))
        x, u = st.state(NX), st.control(4)
        c = task.contact_finger(j)
        fr = other(c)
        F = sticking_contact_force(task, x, u, c)
        st.set_der(x, finger_disk_rhs(task, x, u, F))
        st.add_objective(st.integral(0.5 * ca.sumsqr(u)))
        st.subject_to(st.T >= MIN_PHASE_FRACTION * task.duration_s)
        tau = (st.t - st.t0) / st.T
        fc = FINGER[c]
        # a stage's last point is the next stage's first (stitched by equality rows): constraints on
        # the state alone hold there once, as in graspgait (duplicates make the active set degenerate)
        end = j == task.n_switches
        for i in FINGERS:
            th = x[FINGER[i].theta]
            st.subject_to(CONE_AXIS_RAD[i] - alpha <= (th <= CONE_AXIS_RAD[i] + alpha), include_last=end)
        fn_, ft = normal_tangential(x[fc.theta], F[fc.fx], F[fc.fy])
        lifts = j < task.n_switches
        lower = f_lift + (fmin - f_lift) * ca.fmin(1, (1 - tau) / w_unload) if lifts else fmin
        hold = opts.contact_hold_factor * task.finger_mass_kg[c - 1] * x[fc.r] * x[fc.theta_dot] ** 2
        st.subject_to(fn_ >= lower)
        st.subject_to(-mu * fn_ <= (ft <= mu * fn_))
        st.subject_to(fn_ >= hold)
        st.subject_to(x[FINGER[fr].r] >= Rc + task.clearance_m * (4 * tau * (1 - tau)) ** 2,
                      include_first=False, include_last=False)
        if j > 0:
            st.subject_to(st.at_t0(x[fc.r]) == Rc)
            st.subject_to(st.at_t0(x[fc.r_dot]) == 0)
            st.subject_to(st.at_t0(Rc * x[fc.theta_dot] - R * x[PHI_DOT]) == 0)
        st.method(rockit.DirectCollocation(N=elements, M=1, degree=3, scheme="radau"))
        # the guess as a function of time (rockit 0.6.7's collocation cannot take a matrix for states)
        tg = np.linspace(0, 1, 4 * elements + 1)
        xg, ug, _ = guesses[j](tg)
        for var, val in ((x, xg), (u, ug)):
            interp = ca.interpolant(f"guess{j}_{var.numel()}", "linear", [tg], val.ravel().tolist())
            st.set_initial(var, interp(tau))
        stages.append((st, x, u))
    first, last = stages[0], stages[-1]
    ocp.subject_to(first[0].t0 == 0)
    ocp.subject_to(first[0].at_t0(first[1]) == initial_state(task))
    for (a, xa, _), (b, xb, _) in zip(stages[:-1], stages[1:]):
        ocp.subject_to(a.tf == b.t0)
        ocp.subject_to(b.at_t0(xb) == a.at_tf(xa))
    ocp.subject_to(last[0].tf == task.duration_s)
    f_last = FINGER[other(task.contact_finger(task.n_switches))]
    xl = last[1]
    ocp.subject_to(last[0].at_tf(ca.vertcat(xl[PHI], xl[PHI_DOT], xl[f_last.r], xl[f_last.r_dot],
                                           xl[f_last.theta_dot])) == ca.vertcat(task.rotation_rad, 0, Rc, 0, 0))
    # graspgait's tolerances and MUMPS settings: QAMD takes rockit far fewer iterations than IPOPT's
    # automatic ordering on both hosts measured (README, Performance); the workspace changes no arithmetic
    ipopt = {k.split(".", 1)[1]: v for k, v in ipopt_settings(LINEAR_SOLVER_OPTIONS).items() if k.startswith("ipopt.")}
    # IPOPT's own barrier rule: on rockit's NLP the adaptive rule graspgait uses took 307 iterations at
    # 60 intervals, the monotone one 89 (measured once each); rockit gets the better of the two
    ipopt["mu_strategy"] = "monotone"
    # expanded to SX, as graspgait's kernels are: without it rockit built in 11.8 s but solved in 47 s
    # (113 iterations; measured once beside a 16.6 s build + 2.7 s solve expanded)
    ocp.solver("ipopt", {"expand": True, "print_time": False, "ipopt": ipopt})
    t1 = time.perf_counter()
    sol = ocp.solve_limited()  # rockit builds its NLP and IPOPT's derivative functions here, then solves
    t2 = time.perf_counter()
    stats = ocp._method.opti.stats()
    ocp.solve_limited()  # the same solve again from the same guess, built already: the solve alone
    solve_s = time.perf_counter() - t2
    cost = float(sol.value(ocp._method.opti.f))
    switch = [float(sol.value(s.tf)) for s, _, _ in stages[:-1]]
    return {"import_s": t0 - t_import, "define_s": t1 - t0, "build_s": max((t2 - t1) - solve_s, 0.0), "solve_s": solve_s,
            "iterations": int(stats.get("iter_count", -1)), "status": stats.get("return_status"),
            "cost": cost, "switch_times_s": switch}


def _wall(cmd: list[str], env: dict) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... exited {r.returncode}: {r.stderr.strip()[-400:]}")
    return wall, r.stdout


def _compile_bytecode() -> None:
    """Write graspgait's bytecode (__pycache__), as `pip install` does for rockit's and every installed
    package: an editable install under PYTHONDONTWRITEBYTECODE would otherwise compile its modules in
    every timed process."""
    import compileall

    import graspgait

    root = Path(graspgait.__file__).resolve().parent
    compileall.compile_dir(root, maxlevels=0, quiet=1)
    for sub in ("models", "planner", "validate", "pipeline"):
        compileall.compile_dir(root / sub, maxlevels=0, quiet=1)


def compare(runs: int = 3, elements: int = 60, progress=None) -> dict:
    """Median fresh-process time to plan the default task: graspgait (warm cache) and rockit, their
    ratio, and each run's own ratio (`paired_ratios`: a graspgait plan and the rockit run just after it)."""
    say = progress or (lambda _m: None)
    out = {"elements_per_phase": elements, "runs": runs, "graspgait": {}, "rockit": {}}
    with tempfile.TemporaryDirectory() as d:
        env = {"GRASPGAIT_CACHE": str(Path(d) / "cache")}
        plan_path = Path(d) / "plan.json"
        gg = [*command(), "plan", "--elements", str(elements), "--landing-speed", "0",
              "--out", str(plan_path)]
        say(f"graspgait: compiling its bytecode and filling the kernel cache for {elements} elements/phase ...")
        _compile_bytecode()
        _wall(gg, env)
        rk = [sys.executable, "-m", "tools.rockit_compare", "--child", "--elements", str(elements)]
        g_walls, r_walls, r_rows = [], [], []
        for i in range(runs):
            say(f"run {i + 1}/{runs}: graspgait plan, then rockit ...")
            g_walls.append(_wall(gg, env)[0])
            wall, stdout = _wall(rk, {})
            row = json.loads(stdout.strip().splitlines()[-1])
            r_walls.append(wall - row["solve_s"])  # the child solves twice (to time the solve alone)
            r_rows.append(row)
        plan = json.loads(plan_path.read_text())
    med = statistics.median
    out["graspgait"] = {"wall_s_median": med(g_walls), "cost": plan["cost"], "switch_times_s": plan["switch_times"],
                        "iterations": plan["solver"]["iterations"], "solve_s": plan["solver"]["solve_time_s"]}
    out["rockit"] = {"wall_s_median": med(r_walls), "build_s_median": med(r["build_s"] for r in r_rows),
                     "solve_s_median": med(r["solve_s"] for r in r_rows), "cost": r_rows[-1]["cost"],
                     "switch_times_s": r_rows[-1]["switch_times_s"], "iterations": r_rows[-1]["iterations"],
                     "status": r_rows[-1]["status"]}
    out["graspgait_to_rockit_ratio"] = out["graspgait"]["wall_s_median"] / out["rockit"]["wall_s_median"]
    # each run's two timings are seconds apart: their ratio shows how much of the spread is the host's drift
    paired = [g / r for g, r in zip(g_walls, r_walls)]
    out["paired_ratios"] = {"median": med(paired), "min": min(paired), "max": max(paired), "runs": paired}
    out["graspgait"]["wall_s_runs"], out["rockit"]["wall_s_runs"] = g_walls, r_walls
    from importlib import metadata

    from graspgait.pipeline.bench import machine_info

    # the ratio depends on the host (rockit's build is CasADi's symbolic work, graspgait's plan mostly
    # MUMPS's factorisations), so the machine is part of the result
    out["machine"] = machine_info()
    try:
        rockit_version = metadata.version("rockit-meco")  # the module itself carries no __version__
    except metadata.PackageNotFoundError:
        rockit_version = None
    out["machine"]["versions"]["rockit"] = rockit_version
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.rockit_compare", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="fresh processes per planner (default 3)")
    ap.add_argument("--elements", type=int, default=60, help="elements (rockit: intervals) per phase (default 60)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    try:
        import rockit  # noqa: F401
    except ImportError:
        print("error: rockit is not installed; pip install 'graspgait[rockit]' (rockit-meco)", file=sys.stderr)
        return 2
    if a.child:
        print(json.dumps(rockit_child(a.elements)))
        return 0
    res = compare(a.runs, a.elements, progress=None if a.json else lambda m: print(m, file=sys.stderr))
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    g, r = res["graspgait"], res["rockit"]
    print(f"fresh process, {a.elements} elements (intervals) per phase, median of {a.runs}:")
    print(f"  graspgait plan (warm cache): {g['wall_s_median']:.3f} s; cost {g['cost']:.6f}, switch times "
          f"{', '.join(f'{v:.4f}' for v in g['switch_times_s'])} s, {g['iterations']} iterations")
    print(f"  rockit (Radau-3):            {r['wall_s_median']:.3f} s (build {r['build_s_median']:.2f} s, solve "
          f"{r['solve_s_median']:.2f} s); cost {r['cost']:.6f}, switch times "
          f"{', '.join(f'{v:.4f}' for v in r['switch_times_s'])} s, {r['iterations']} iterations, {r['status']}")
    m = res["machine"]
    print(f"  machine: {m['cpu']}, {m['cpu_count']} cores; Python {m['python']}, casadi {m['versions']['casadi']}, "
          f"rockit-meco {m['versions']['rockit']}")
    pr = res["paired_ratios"]
    print(f"  ratio graspgait / rockit: {res['graspgait_to_rockit_ratio']:.4f} (of the medians; each run's own "
          f"ratio: median {pr['median']:.4f}, {pr['min']:.4f}-{pr['max']:.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
