"""Augmented-Lagrangian NLP solver with Newton subproblems (Žefran & Kumar §2), on CasADi derivatives.

Problem (the same dict IPOPT gets through ``casadi.nlpsol``)::

    min_w f(w, p)   s.t.   lbg <= g(w, p) <= ubg,   lbx <= w <= ubx.

Rows with ``lbg == ubg`` are equalities; the others are one- or two-sided inequalities (±inf allowed).

Method
------
*General constraints → Powell–Hestenes–Rockafellar augmented Lagrangian.* The paper turns inequalities
into equalities with slack variables and applies the augmented Lagrangian; minimising the slacks out in
closed form gives the PHR function. For one row l <= g <= u with multiplier y (IPOPT/CasADi sign,
L = f + y·g) and penalty ρ > 0, with v = g + y/ρ and r = max(v − u, 0) + min(v − l, 0) = v − clip(v, l, u):

    ψ(g; y, ρ) = (ρ/2) r² − y²/(2ρ)

This single formula covers all cases: for an equality (l = u) it is y·c + (ρ/2)c² with c = g − l; for
h = g − u <= 0 it is exactly (1/2ρ)(max(0, y + ρh)² − y²), and for l <= g the mirror image. The
sub-problem objective is Φ(w) = f + Σψ; its gradient is ∇f + Jᵀ(ρ r), so the first-order multiplier
update is y ← ρ r (= y + ρ(g − clip(v, l, u)), i.e. λ ← λ + ρc for equalities and μ ← max(0, μ + ρh)
for inequalities), and ∇Φ at the sub-problem solution *is* the gradient of the Lagrangian with the
updated multipliers — which is what the outer loop tests for stationarity. Infinite bounds are replaced
by ±1e20 inside the CasADi function (r is then identically 0 for that side).

*Bounds lbx <= w <= ubx → projection (projected Newton, Bertsekas 1982), not penalties.* Reasons:
(1) every iterate satisfies the bounds exactly, so the model is never evaluated where the planner's
bounds are meant to keep it sane (phase durations > 0, finger radii > 0 — the dynamics divide by r);
(2) bound violation of the result is exactly 0 rather than "≈ tol"; (3) bounds add no multipliers and
no penalty ill-conditioning; (4) the cost is tiny — an ε-active set A = {i : w_i within ε of a bound and
the gradient pushes outward} with ε = min(active_eps, ‖w − P(w − ∇Φ)‖∞); Newton on the free variables
(rows/cols of A replaced by the identity, so the sparsity pattern — and therefore the symbolic
factorisation — never changes), a diagonally scaled gradient step on A, then the projected Armijo arc
search Φ(w) − Φ(P(w + αd)) >= σ(α(−∇Φ_Fᵀd_F) + ∇Φ_Aᵀ(w_A − P(w + αd)_A)). Bound multipliers are
reported as ``lam_x`` (−∂L/∂w on variables sitting at a bound, 0 elsewhere).

*Newton on Φ.* The exact Hessian of Φ in w is built once with ``ca.hessian`` on the symbolic AL with
(p, y, ρ, lbg, ubg) as parameters; fmax/fmin make it piecewise smooth (generalised/semismooth Newton —
it contains ρ·JᵀJ over the rows currently "active" in the PHR sense). Its sparsity pattern (united with
the diagonal) is fixed, so the linear solver is CasADi's native sparse LDLᵀ (``Linsol`` plugin
``"ldl"``), whose symbolic analysis (fill-reducing ordering) is done once in ``__init__``; each Newton
step is one numeric factorisation. The LDLᵀ gives the inertia (``neig``/``rank``), which is used as the
positive-definiteness test for the regularisation: try δ = 0, otherwise IPOPT's rule (δ from
delta_init or δ_last/3, times 100 first then 8) until H_FF + δI is nonsingular with no negative pivots
*and* the direction is a descent direction (−∇Φᵀd >= descent_eps·‖∇Φ‖‖d‖); if δ passes delta_max the
step falls back to steepest descent. (This LDLᵀ does no numerical pivoting: it is used only to accept
PD matrices, for which it is stable; a zero/tiny pivot simply rejects the trial δ.) The Hessian stays
a sparse CasADi DM from evaluation to factorisation (masking/δ applied by a small SX function), and the
value/gradient functions are evaluated zero-copy through ``Function.buffer`` — numpy↔DM conversion of
the ~1e5 Hessian nonzeros would otherwise cost more than the factorisation itself.

*Outer loop* (ALGENCAN / Birgin–Martínez rule, Bertsekas-style tolerance tightening): after each
sub-problem, y ← clip(ρr, ±mult_max); the feasibility–complementarity measure V = ‖g − clip(g + y/ρ, l,
u)‖∞ (with the *old* y) is compared with its previous value and ρ ← rho_growth·ρ only when
V > rho_decrease_ratio·V_prev; the sub-problem tolerance is ω_{k+1} = max(tol_optimality,
omega_factor·ω_k). Stop "solved" when max violation <= tol_constraint, ‖P(w − ∇L) − w‖∞ <=
tol_optimality and complementarity min(|y_i|, |g_i − bound_i|) <= tol_constraint (bound_i = the
side y_i's sign says is active — a row with a nonzero multiplier must sit on its bound). Stop "failed"
when ρ is at rho_max and V has stopped decreasing for stall_outer outer iterations (a locally infeasible
problem ends here), on non-finite values, or on repeated sub-problem breakdown; "max_iterations" on
max_outer / max_newton_total / max_time_s. The last iterate is always returned.

ε-active set: ``active_eps`` = 1e-8. A wide ε leaves variables that sit just off a bound (a free finger
skimming its clearance bound, say) in the ε-active set, where they only take scaled gradient steps, and
the solve creeps without certifying stationarity (docs/performance.md, "The augmented Lagrangian").

Default ρ0 (``rho0=None``): ALGENCAN's 10·max(1, |f(w0)|)/max(1, ½‖viol(w0)‖²) clipped to
[rho0_min, rho0_max] = [1e-2, 1e3] — for the planner's O(1–10) costs and O(1) SI-unit defects this
starts with a penalty comparable to the cost and lets the ρ-update rule raise it (to ~1e4–1e8 for
1e-8 feasibility), rather than starting ill-conditioned.

Limitations: on nonconvex problems the Newton sub-problems at the ρ increases take tens of damped steps
along curved penalty valleys, so it needs many times IPOPT's time (docs/performance.md, "The augmented
Lagrangian"); convex / mildly nonlinear collocation is on par with IPOPT.
Local method (like IPOPT) — converges to a local KKT point from a given start, with no
feasibility-restoration phase; the optimality test is absolute (no IPOPT-style scaling), so very large
multipliers make tol_optimality relatively tighter; convergence in the final outer iterations is linear
in 1/ρ (typical of AL methods), so it needs more (cheap, warm-started) Newton steps than IPOPT.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import math
import time

import casadi as ca
import numpy as np

_LOG = logging.getLogger("graspgait.auglag")  # option verbose=True logs each iteration at INFO
_BIG = 1e20  # stand-in for ±inf inside the CasADi functions
_EPS = np.finfo(float).eps

DEFAULT_OPTIONS: dict = {
    "tol_constraint": 1e-8,  # max constraint violation and complementarity (bounds are exact)
    "tol_optimality": 1e-6,  # ‖projected gradient of the Lagrangian‖∞ (absolute)
    "max_outer": 50,  # augmented-Lagrangian (multiplier) iterations
    "max_newton": 60,  # Newton steps per sub-problem
    "max_newton_total": 3000,  # Newton steps over the whole solve
    "max_time_s": math.inf,
    "rho0": None,  # None → ALGENCAN rule (see module docstring), clipped to [rho0_min, rho0_max]
    "rho0_min": 1e-2,
    "rho0_max": 1e3,
    "rho_growth": 10.0,  # ρ ← rho_growth·ρ ...
    "rho_decrease_ratio": 0.25,  # ... when V > rho_decrease_ratio·V_prev
    "rho_max": 1e10,
    "mult_max": 1e12,  # multiplier safeguard |y| <= mult_max
    "omega0": 1e-2,  # first sub-problem tolerance on ‖projected ∇Φ‖∞
    "omega_factor": 0.1,  # ω ← max(tol_optimality, omega_factor·ω)
    "armijo": 1e-4,  # sufficient-decrease constant σ
    "backtrack": 0.5,  # step reduction factor
    "max_backtracks": 50,
    "active_eps": 1e-8,  # ε of the ε-active bound set (Bertsekas' projected Newton); see module docstring
    "descent_eps": 1e-12,  # required cosine between −∇Φ_F and d_F
    "delta_init": 1e-4,  # Hessian regularisation (IPOPT-like schedule)
    "delta_min": 1e-20,
    "delta_max": 1e40,
    "stall_outer": 3,  # outer iterations without V decrease at rho_max before "failed"
    "lam_g0": None,  # optional initial multipliers (m,)
    "verbose": False,
}


@dataclasses.dataclass(frozen=True)
class AugLagResult:
    x: np.ndarray  # (n,) last iterate (kept also on failure)
    f: float  # objective at x
    g: np.ndarray  # (m,) constraint values at x
    lam_g: np.ndarray  # (m,) multiplier estimates, IPOPT/CasADi sign: L = f + lam_g·g
    status: str  # "solved" | "max_iterations" | "failed"
    message: str  # one line: why it stopped
    outer_iterations: int
    newton_iterations: int  # total Newton steps over all subproblems
    max_violation: float  # max constraint/bound violation at x
    solve_time_s: float
    lam_x: np.ndarray | None = None  # (n,) bound multipliers (same sign convention), extra


class _Buffered:
    """Zero-copy evaluation of a CasADi Function on numpy arrays (Function.buffer); returns copies."""

    def __init__(self, fn: ca.Function):
        self._buf, self._eval = fn.buffer()
        self._ins = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self._ins):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._outs):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args):
        for dst, src in zip(self._ins, args):
            dst[:] = src
        self._eval()
        return [o.copy() for o in self._outs]


class AugLagSolver:
    """Augmented-Lagrangian / Newton solver; build once for an NLP, call :meth:`solve` repeatedly."""

    def __init__(self, nlp: dict, options: dict | None = None):
        unknown = set(options or {}) - set(DEFAULT_OPTIONS)
        if unknown:
            raise ValueError(f"unknown AugLagSolver options: {sorted(unknown)}")
        self.options = {**DEFAULT_OPTIONS, **(options or {})}
        w = nlp["x"]
        if not w.is_column():
            raise ValueError("nlp['x'] must be a column vector")
        sym = type(w)
        p = nlp.get("p", sym(0, 1))
        f = nlp["f"]
        g = nlp.get("g", sym(0, 1))
        g = ca.vec(g)
        self.n, self.m, self.np_ = w.numel(), g.numel(), p.numel()
        y = sym.sym("y", self.m)
        rho = sym.sym("rho", self.m)
        lo = sym.sym("lo", self.m)
        up = sym.sym("up", self.m)
        v = g + y / rho
        r = ca.fmax(v - up, 0) + ca.fmin(v - lo, 0)
        phi = f + ca.sum1(rho / 2 * r**2 - y**2 / (2 * rho)) if self.m else f
        hess, grad = ca.hessian(phi, w)
        sp = hess.sparsity() + ca.Sparsity.diag(self.n)  # fixed pattern incl. full diagonal
        if not sp.is_symmetric():  # should not happen for a Hessian; be safe
            sp = sp + sp.T
        ins = [w, p, y, rho, lo, up]
        names = ["w", "p", "y", "rho", "lo", "up"]
        self._f_val = _Buffered(ca.Function("al_val", ins, [phi, f, g], names, ["phi", "f", "g"]))
        self._f_grad = _Buffered(ca.Function("al_grad", ins, [phi, grad, f, g], names, ["phi", "grad", "f", "g"]))
        # Hessian stays a sparse DM end to end (numpy <-> DM conversion of ~1e5 nonzeros costs more than
        # the factorisation); the active-set masking and δI are applied by a second, tiny SX function.
        self._f_hess = ca.Function("al_hess", ins, [ca.project(hess, sp)], names, ["h"])
        hs = ca.SX.sym("h", sp)
        act = ca.SX.sym("act", self.n)
        dlt = ca.SX.sym("delta")
        keep = 1 - act
        a_mod = ca.project(ca.diag(keep) @ hs @ ca.diag(keep) + ca.diag(act + dlt * keep), sp)
        self._f_mod = ca.Function(
            "al_hmod", [hs, act, dlt], [a_mod, ca.diag(hs), ca.sum1(ca.fabs(hs.nz[:]))], ["h", "act", "delta"],
            ["a", "hdiag", "habs"],
        )
        self._sp = sp
        self._linsol = ca.Linsol("auglag_ldl", "ldl", sp)
        self._linsol.sfact(ca.DM(sp, np.ones(sp.nnz())))  # symbolic analysis once
        self._delta_last = 0.0

    # ------------------------------------------------------------------ helpers
    def _log(self, msg: str) -> None:
        if self.options["verbose"]:
            _LOG.info(msg)

    @staticmethod
    def _proj(w, lbx, ubx):
        return np.minimum(np.maximum(w, lbx), ubx)

    def _newton_direction(self, hess, active, grad):
        """Regularised Newton direction on the free variables (identity rows on the active set)."""
        o = self.options
        act = active.astype(float)
        rhs = np.where(active, 0.0, -grad)
        rhs_dm = ca.DM(rhs)
        gfree_norm = np.linalg.norm(rhs)
        delta, first = 0.0, True
        while True:
            a_dm = self._f_mod(hess, act, delta)[0]
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                self._linsol.nfact(a_dm)
                ok = self._linsol.rank(a_dm) == self.n and self._linsol.neig(a_dm) == 0
                d = self._linsol.solve(a_dm, rhs_dm).full().ravel() if ok else None
            if ok and np.all(np.isfinite(d)):
                slope = float(rhs @ d)  # = −∇Φ_Fᵀ d_F
                if slope >= o["descent_eps"] * gfree_norm * np.linalg.norm(d) and (slope > 0 or gfree_norm == 0):
                    if delta > 0:
                        self._delta_last = delta
                    return d, delta
            if first:
                delta = o["delta_init"] if self._delta_last == 0 else max(o["delta_min"], self._delta_last / 3)
                first = False
            else:
                delta *= 100.0 if self._delta_last == 0 else 8.0
            if delta > o["delta_max"]:
                return rhs.copy(), math.inf  # steepest descent fallback

    def _subproblem(self, w, args, lbx, ubx, omega, budget, deadline):
        """Projected Newton on Φ(·; y, ρ) over the box. Returns (w, phi, grad, f, g, steps, flag)."""
        o = self.options
        steps = 0
        phi, grad, f, g = self._eval_grad(w, args)
        while True:
            pg = w - self._proj(w - grad, lbx, ubx)
            pgn = float(np.max(np.abs(pg))) if pg.size else 0.0
            if pgn <= omega:
                return w, phi, grad, f, g, steps, "converged"
            if steps >= budget:
                return w, phi, grad, f, g, steps, "budget"
            if time.perf_counter() > deadline:
                return w, phi, grad, f, g, steps, "time"
            eps = min(o["active_eps"], pgn)
            active = ((w <= lbx + eps) & (grad > 0)) | ((w >= ubx - eps) & (grad < 0))
            hess = self._f_hess(w, *args)
            _, hdiag, habs = self._f_mod(hess, np.zeros(self.n), 0.0)
            if not np.isfinite(float(habs)):
                return w, phi, grad, f, g, steps, "nonfinite"
            d, delta = self._newton_direction(hess, active, grad)
            if np.any(active):
                hdiag = hdiag.full().ravel()[active]
                d[active] = -grad[active] / np.maximum(hdiag, 1e-12)
            free = ~active
            slope_free = float(-grad[free] @ d[free])
            alpha, accepted = 1.0, False
            tiny = 100 * _EPS * max(1.0, abs(phi))
            for _ in range(o["max_backtracks"]):
                w_new = self._proj(w + alpha * d, lbx, ubx)
                phi_new, f_new, g_new = self._eval_val(w_new, args)
                pred = alpha * slope_free + float(grad[active] @ (w[active] - w_new[active]))
                if np.isfinite(phi_new) and (
                    phi - phi_new >= o["armijo"] * pred or (pred <= tiny and phi_new <= phi + tiny)
                ):
                    accepted = True
                    break
                alpha *= o["backtrack"]
            steps += 1
            if not accepted:
                return w, phi, grad, f, g, steps, "linesearch"
            if o["verbose"]:
                n_clip = int(np.sum(w_new[free] != (w + alpha * d)[free]))
                self._log(
                    f"      newton {steps:3d} phi={phi_new:.10e} |pg|={pgn:.2e} alpha={alpha:.1e} "
                    f"delta={delta:.1e} active={int(active.sum())} clipped={n_clip}"
                )
            w = w_new
            phi, grad, f, g = self._eval_grad(w, args)
            if not (np.isfinite(phi) and np.all(np.isfinite(grad))):
                return w, phi, grad, f, g, steps, "nonfinite"

    def _eval_val(self, w, args):
        phi, f, g = self._f_val(w, *args)
        return float(phi[0]), float(f[0]), g

    def _eval_grad(self, w, args):
        phi, grad, f, g = self._f_grad(w, *args)
        return float(phi[0]), grad, float(f[0]), g

    # ------------------------------------------------------------------ main entry
    def solve(self, x0, lbx, ubx, lbg, ubg, p=None) -> AugLagResult:
        t0 = time.perf_counter()
        o = self.options
        n, m = self.n, self.m

        def vec(a, size, name, fill=None):
            if a is None:
                if fill is None:
                    raise ValueError(f"{name} is required")
                return np.full(size, fill, dtype=float)
            a = np.asarray(a, dtype=float).ravel()
            if a.size == 1 and size != 1:
                a = np.full(size, a.item())
            if a.size != size:
                raise ValueError(f"{name} has size {a.size}, expected {size}")
            return a

        lbx, ubx = vec(lbx, n, "lbx", -np.inf), vec(ubx, n, "ubx", np.inf)
        lbg, ubg = vec(lbg, m, "lbg", -np.inf), vec(ubg, m, "ubg", np.inf)
        pv = vec(p, self.np_, "p", 0.0 if self.np_ == 0 else None)
        if np.any(lbx > ubx) or np.any(lbg > ubg):
            raise ValueError("lower bound above upper bound")
        lo, up = np.clip(lbg, -_BIG, _BIG), np.clip(ubg, -_BIG, _BIG)
        w = self._proj(vec(x0, n, "x0"), lbx, ubx)
        y = np.zeros(m) if o["lam_g0"] is None else vec(o["lam_g0"], m, "lam_g0").copy()
        self._delta_last = 0.0
        deadline = t0 + o["max_time_s"]

        def violation(gv):
            if m == 0:
                return 0.0
            return float(np.max(np.maximum(np.maximum(lbg - gv, gv - ubg), 0.0)))

        # initial penalty
        f0, g0 = self._eval_val(w, [pv, y, np.ones(m), lo, up])[1:]
        if o["rho0"] is None:
            viol0 = np.maximum(np.maximum(lbg - g0, g0 - ubg), 0.0) if m else np.zeros(0)
            rho_s = 10.0 * max(1.0, abs(f0)) / max(1.0, 0.5 * float(viol0 @ viol0))
            if not np.isfinite(rho_s):
                rho_s = 1.0
            rho_s = float(np.clip(rho_s, o["rho0_min"], o["rho0_max"]))
        else:
            rho_s = float(o["rho0"])
        omega = max(o["omega0"], o["tol_optimality"])
        v_prev = math.inf
        newton_total, outer, stall, breakdowns = 0, 0, 0, 0
        status, message = "max_iterations", f"reached max_outer={o['max_outer']}"
        f, g, grad = f0, g0, np.zeros(n)
        y_new = y
        while outer < o["max_outer"]:
            outer += 1
            rho = np.full(m, rho_s)
            args = [pv, y, rho, lo, up]
            budget = min(o["max_newton"], o["max_newton_total"] - newton_total)
            w, phi, grad, f, g, steps, flag = self._subproblem(w, args, lbx, ubx, omega, budget, deadline)
            newton_total += steps
            if not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(grad))):
                status, message = "failed", f"non-finite function values at outer iteration {outer}"
                break
            # multiplier update y ← ρ r  (∇Φ = ∇f + Jᵀ y_new)
            vv = g + y / rho
            z = np.clip(vv, lo, up)
            y_new = np.clip(rho * (vv - z), -o["mult_max"], o["mult_max"])
            V = float(np.max(np.abs(g - z))) if m else 0.0
            viol = violation(g)
            pg = w - self._proj(w - grad, lbx, ubx)
            stat = float(np.max(np.abs(pg))) if n else 0.0
            side = np.where(y_new > 0, ubg, np.where(y_new < 0, lbg, g))
            compl = float(np.max(np.minimum(np.abs(y_new), np.abs(g - side)))) if m else 0.0
            self._log(
                f"outer {outer:3d} rho={rho_s:.1e} viol={viol:.2e} V={V:.2e} stat={stat:.2e} "
                f"compl={compl:.2e} f={f:.10e} newton={steps} ({flag}) omega={omega:.1e}"
            )
            y = y_new
            if viol <= o["tol_constraint"] and stat <= o["tol_optimality"] and compl <= o["tol_constraint"]:
                status = "solved"
                message = (
                    f"converged: violation {viol:.1e} <= {o['tol_constraint']:.0e}, "
                    f"complementarity {compl:.1e} <= {o['tol_constraint']:.0e}, stationarity {stat:.1e} <= {o['tol_optimality']:.0e}"
                )
                break
            if flag == "nonfinite":
                status, message = "failed", f"non-finite values in sub-problem at outer iteration {outer}"
                break
            if flag == "time":
                status, message = "max_iterations", f"reached max_time_s={o['max_time_s']} (violation {viol:.1e})"
                break
            if newton_total >= o["max_newton_total"]:
                status = "max_iterations"
                message = f"reached max_newton_total={o['max_newton_total']} (violation {viol:.1e}, stationarity {stat:.1e})"
                break
            breakdowns = breakdowns + 1 if (flag == "linesearch" and steps <= 1) else 0
            if breakdowns >= 3:
                status = "failed"
                message = f"line search failed in 3 consecutive sub-problems (violation {viol:.1e}, stationarity {stat:.1e})"
                break
            if V > o["rho_decrease_ratio"] * v_prev:
                if rho_s >= o["rho_max"]:
                    stall += 1
                    if stall >= o["stall_outer"]:
                        status = "failed"
                        message = (
                            f"constraint violation stalled at {viol:.3e} with rho at rho_max={o['rho_max']:.0e}: "
                            "problem looks locally infeasible"
                        )
                        break
                rho_s = min(o["rho_max"], rho_s * o["rho_growth"])
            else:
                stall = 0
            v_prev = V
            omega = max(o["tol_optimality"], o["omega_factor"] * omega)

        lam_x = np.zeros(n)
        at_bound = ((w <= lbx) & (grad > 0)) | ((w >= ubx) & (grad < 0))
        lam_x[at_bound] = -grad[at_bound]
        max_viol = max(violation(g), float(np.max(np.maximum(np.maximum(lbx - w, w - ubx), 0.0))) if n else 0.0)
        res = AugLagResult(
            x=w.copy(),
            f=float(f),
            g=g.copy(),
            lam_g=y.copy(),
            status=status,
            message=message,
            outer_iterations=outer,
            newton_iterations=newton_total,
            max_violation=max_viol,
            solve_time_s=time.perf_counter() - t0,
            lam_x=lam_x,
        )
        self._log(f"auglag: {status}: {message} ({outer} outer, {newton_total} Newton, {res.solve_time_s:.3f} s)")
        return res
