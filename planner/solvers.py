"""Solver adapters for a transcribed NLP, and the optimal cost's sensitivities from the multipliers.

Two solvers: IPOPT through CasADi (the default) and the paper's augmented Lagrangian with Newton steps
(`graspgait.planner.auglag`). A solver is built once per NLP and option set and reused for every
parameter value. The general settings here are the planner's own; a problem family adds what it
measured to work best for it (the grasp gait: `graspgait.planner.grasp.IPOPT_OPTIONS`).
"""

from __future__ import annotations

import time
from typing import Sequence

import casadi as ca
import numpy as np

from graspgait.models.limits import SOLVER_CONSTRAINT_TOL
from graspgait.planner.interrupts import solver_interrupts
from graspgait.planner.problem import OCPResult, ProblemError
from graspgait.planner.status import SOLVED_VIOLATION_TOL, Status


IPOPT_DEFAULTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                  "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": SOLVER_CONSTRAINT_TOL, "ipopt.max_iter": 500,
                  "ipopt.mu_strategy": "adaptive"}
"""IPOPT settings of every solve (tolerances tight enough for sensitivities from the multipliers)."""


def ipopt_settings(options: dict | None = None) -> dict:
    """IPOPT's settings for a solve: `IPOPT_DEFAULTS`, then `options`."""
    opts = dict(IPOPT_DEFAULTS)
    opts.update(options or {})
    return opts


def ipopt_solver(nlp, options: dict | None = None) -> ca.Function:
    """IPOPT on this NLP, built once per option set and reused for every parameter value."""
    opts = ipopt_settings(options)
    key = repr(sorted(opts.items()))
    if key in nlp._solvers:
        return nlp._solvers[key]
    t0 = time.perf_counter()
    if nlp.assembly == "flat":
        w, p, f, g = nlp.flat_functions()
        S = ca.nlpsol("ocp", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
    else:
        fns = nlp.functions()
        S = ca.nlpsol("ocp", "ipopt", fns["gg_nlp"], {**opts, "grad_f": fns["gg_grad_f"],
                                                      "jac_g": fns["gg_jac_g"], "hess_lag": fns["gg_hess_l"]})
    nlp.setup_time_s += time.perf_counter() - t0
    nlp._solvers[key] = S
    return S


def solve(nlp, solver: str = "ipopt", options: dict | None = None, w0: np.ndarray | None = None,
          p: Sequence[float] | None = None) -> OCPResult:
    """Solve a transcribed NLP from its built-in guess (or `w0`) at parameter values `p` (default: the
    problem's); the result keeps the last iterate on failure, and says why (`OCPResult.message`).

    Args:
        nlp: a `graspgait.planner.transcription.NLP`.
        solver: "ipopt" (CasADi's IPOPT) or "auglag" (the paper's augmented Lagrangian with Newton steps).
        options: solver settings (IPOPT's "ipopt.*" names, or `AugLagSolver`'s), after `IPOPT_DEFAULTS`.
        w0: (nw,) initial decision vector.
        p: (np,) parameter values.
    """
    pv = nlp.parameter_vector(p)
    w0 = nlp.initial_guess(p=pv) if w0 is None else np.asarray(w0, float)
    lbw, ubw = nlp.bounds(pv)
    setup0 = nlp.setup_time_s
    t0 = time.perf_counter()
    lam_g = lam_x = lam_p = None
    if solver == "ipopt":
        S = ipopt_solver(nlp, options)
        t1 = time.perf_counter()
        with solver_interrupts():  # Ctrl-C stops the solve instead of failing it
            sol = S(x0=w0, p=pv, lbx=lbw, ubx=ubw, lbg=nlp.lbg, ubg=nlp.ubg)
        solve_s = time.perf_counter() - t1
        st = S.stats()
        w = np.asarray(sol["x"]).ravel()
        g = np.asarray(sol["g"]).ravel()
        f = float(sol["f"])
        lam_g, lam_x = np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel()
        if nlp.assembly == "kernels":
            # the parameters' multipliers from the kernels' own reverse derivative (compiled or not:
            # the same arithmetic, so every path gives the same sensitivities to the last bit)
            adj_p = nlp.functions()["adj1_gg_nlp"](w, pv, f, g, 1.0, lam_g)[1]
            lam_p = -np.asarray(adj_p).ravel()
        else:
            lam_p = np.asarray(sol["lam_p"]).ravel()
        rs = st.get("return_status", "")
        iters = int(st.get("iter_count", -1))
        status = {"Solve_Succeeded": Status.SOLVED, "Solved_To_Acceptable_Level": Status.SOLVED,
                  "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
                  "Infeasible_Problem_Detected": Status.INFEASIBLE,
                  "Local_Infeasibility": Status.INFEASIBLE}.get(rs, Status.FAILED)
        message = f"IPOPT: {rs}"
        extra = {"t_proc_nlp_f_s": st.get("t_proc_nlp_f", 0.0), "t_proc_nlp_g_s": st.get("t_proc_nlp_g", 0.0),
                 "t_proc_nlp_jac_g_s": st.get("t_proc_nlp_jac_g", 0.0),
                 "t_proc_nlp_hess_l_s": st.get("t_proc_nlp_hess_l", 0.0),
                 "t_proc_nlp_grad_f_s": st.get("t_proc_nlp_grad_f", 0.0)}
    elif solver == "auglag":
        from graspgait.planner.auglag import AugLagSolver

        # Paper §2: inequalities become equalities through slack variables, g_i(w) − s_i = 0 with
        # lbg_i <= s_i <= ubg_i (bounds kept by projection), so every augmented-Lagrangian term is
        # a smooth quadratic.
        wsym, psym, fexpr, gexpr = nlp.flat_functions()
        ineq = nlp.lbg != nlp.ubg
        eq_rows, in_rows = np.flatnonzero(~ineq).tolist(), np.flatnonzero(ineq).tolist()
        slack = ca.SX.sym("s", len(in_rows))
        g_all = ca.Function("g_all", [wsym, psym], [gexpr])
        s0 = np.clip(np.asarray(g_all(w0, pv)).ravel()[in_rows], nlp.lbg[in_rows], nlp.ubg[in_rows])
        g2 = ca.vertcat(gexpr[eq_rows] - nlp.lbg[eq_rows], gexpr[in_rows] - slack)
        S = AugLagSolver({"x": ca.vertcat(wsym, slack), "p": psym, "f": fexpr, "g": g2}, dict(options or {}))
        nlp.setup_time_s += time.perf_counter() - t0
        with solver_interrupts():
            r = S.solve(np.concatenate([w0, s0]), np.concatenate([lbw, nlp.lbg[in_rows]]),
                        np.concatenate([ubw, nlp.ubg[in_rows]]), np.zeros(g2.numel()), np.zeros(g2.numel()),
                        p=pv)
        n = nlp.nw
        w, f, solve_s = r.x[:n], r.f, r.solve_time_s
        g = np.asarray(g_all(w, pv)).ravel()
        status = {"solved": Status.SOLVED, "max_iterations": Status.MAX_ITERATIONS}.get(r.status, Status.FAILED)
        message = f"augmented Lagrangian: {r.message}"
        iters = r.outer_iterations
        extra = {"newton_iterations": r.newton_iterations}
    else:
        raise ProblemError(f"unknown solver {solver!r}; use 'ipopt' or 'auglag'")
    viol, worst = nlp.violations(w, g, pv)
    if status is Status.SOLVED and viol > SOLVED_VIOLATION_TOL:
        status = Status.FAILED
        message += f"; {nlp.describe_violation(worst)}"
    elif status is not Status.SOLVED and worst:
        message += f"; worst {nlp.describe_violation(worst)}"
    sens = {}
    if status is Status.SOLVED and lam_p is not None:
        sens = sensitivity(nlp, lam_p, lam_x, pv)
    stats = {"name": solver, "status": status.value, "message": message, "iterations": iters,
             "solve_time_s": solve_s, "setup_time_s": nlp.setup_time_s - setup0, "build_time_s": nlp.build_time_s,
             "transcription": nlp.transcription.value,
             "elements_per_phase": [ph.elements for ph in nlp.problem.phases],
             "n_variables": int(nlp.nw), "n_constraints": int(nlp.ng),
             "max_constraint_violation": viol, "assembly": nlp.assembly,
             "compiled": bool(nlp.compiled), "kernel_cache": nlp.cache_event, "nlp_restored": nlp.restored,
             **extra}
    return nlp.result(w, f, viol, status, message, stats, pv=pv, sensitivity=sens, worst=worst)


def sensitivity(nlp, lam_p: np.ndarray, lam_x: np.ndarray, p: np.ndarray) -> dict:
    """d(cost)/d(parameter) at a solution: −lam_p (CasADi's multiplier of the parameters: the
    parameters' share through the objective and constraint rows) plus their share through the
    active variable bounds (d cost/d bound = −lam_x on the active side)."""
    d = -np.asarray(lam_p, float).copy()
    # lam_x > 0: the upper bound is active, < 0: the lower; d bound/d p is sparse (few bounds read p)
    for m, side, idx in zip(nlp._bounds_jac_fn(p), (lam_x < 0, lam_x > 0), (nlp._lb_idx, nlp._ub_idx)):
        m = ca.DM(m)
        rows, cols = (np.asarray(v, int) for v in m.sparsity().get_triplet())
        rows = idx[rows]  # the parameter-dependent bounds' variables
        vals = np.asarray(m.nonzeros(), float)
        on = side[rows]
        np.add.at(d, cols[on], -vals[on] * lam_x[rows[on]])
    return {name: float(v) for name, v in zip(nlp.problem.parameter_names, d)}
