"""A general multi-phase variational planner: the method of Žefran & Kumar §2–§3.

A problem is a fixed sequence of phases (discrete states D_j), each with its own dynamics ẋ = F_j(x, u, z),
equality and inequality path constraints G_j = 0, H_j ≤ 0, and running cost L_j; the switch times
t_1 < … < t_N between phases are decision variables. Following §3.2 the switch times are made part of
the state (ṫ_i = 0, carried here as constant decision variables) and a new independent variable s is
introduced in which phase j occupies the fixed interval [j/(N+1), (j+1)/(N+1)], so that

    dx/ds = (N+1)(t_{j+1} − t_j) F_j(x, u, z),     Ĵ = ∫ (N+1)(t_{j+1} − t_j) L_j ds.

The problem is transcribed on equal elements in s, either with the paper's finite elements (piecewise-
linear shape functions, the dynamics integrated over each element: the trapezoid rule, eqs. 7–10) or with
Hermite–Simpson collocation (cubic states, quadratic inputs; the default, far more accurate per element).

Usage reads like the paper::

    ocp = Problem(state_names, input_names, algebraic_names, t_initial=0.0, t_final=10.0)
    p = ocp.add_phase("D1", dynamics=f, cost=L, elements=30)
    p.subject_to_path("contact", lambda pt: ..., kind="==")
    p.subject_to_path("friction", lambda pt: ..., kind="<=")
    ocp.link_phases()
    ocp.subject_to_initial(lambda x: x - x0); ocp.subject_to_final(lambda x: ...)
    result = ocp.solve()

Nothing here knows about fingers or contact; `planner.grasp` builds the grasp gait on it.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from graspgait.planner.interp import hermite_basis, sample_knots


# Hermite–Simpson elements are exported (and their state bounds checked) at this many equal
# sub-intervals: piecewise-linear u through them reproduces the quadratic inputs well enough that
# re-integrating the exported u(t) lands within a few thousandths of a degree of the plan.
HS_EXPORT_REFINE = 8


class Status(enum.Enum):
    """How a solve ended. Only SOLVED is a solution to use; the others keep the last iterate."""

    SOLVED = "solved"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


class Transcription(enum.Enum):
    TRAPEZOID = "trapezoid"  # the paper's piecewise-linear finite elements (eqs. 7–10)
    HERMITE_SIMPSON = "hermite-simpson"


class ProblemError(ValueError):
    """The problem is ill-posed as built (not a solver failure)."""


@dataclasses.dataclass
class Point:
    """Symbolic values at one collocation point, handed to constraint and cost callbacks.

    Attributes:
        x, u, z: state, input and algebraic vectors (CasADi SX column vectors).
        xdot: dx/dt = F(x, u, z) of the phase, in real time (not s).
        tau: the point's fraction of its phase, 0 at the phase start and 1 at its end.
        duration: t_{j+1} − t_j, the phase's length in seconds (symbolic).
    """

    x: ca.SX
    u: ca.SX
    z: ca.SX
    xdot: ca.SX
    tau: ca.SX
    duration: ca.SX
    names: dict

    def __getitem__(self, name: str) -> ca.SX:
        kind, i = self.names[name]
        return getattr(self, kind)[i]

    def dot(self, name: str) -> ca.SX:
        """Time derivative of a named state."""
        kind, i = self.names[name]
        if kind != "x":
            raise ProblemError(f"{name!r} is not a state; only states have a time derivative")
        return self.xdot[i]


PointFn = Callable[[Point], ca.SX]


@dataclasses.dataclass
class _Constraint:
    name: str
    fn: PointFn
    kind: str  # "==" (g = 0) or "<=" (h <= 0)
    interior: bool = False  # only at points strictly inside the phase
    when: Callable[[np.ndarray], np.ndarray] | None = None  # mask over the points' phase fractions


class Phase:
    """One discrete state D_j: its dynamics, cost, path and boundary constraints, and its grid."""

    def __init__(self, problem: "Problem", name: str, dynamics: Callable, cost: Callable | None, elements: int,
                 grid: Sequence[float] | None = None):
        if grid is not None:
            grid = np.asarray(grid, float)
            if grid.ndim != 1 or grid.size < 2 or grid[0] != 0.0 or grid[-1] != 1.0 or np.any(np.diff(grid) <= 0):
                raise ProblemError(f"phase {name!r}: grid must increase strictly from 0 to 1, got {grid}")
            elements = grid.size - 1
        if elements < 1:
            raise ProblemError(f"phase {name!r}: elements must be >= 1, got {elements}")
        self.problem, self.name, self.dynamics, self.cost, self.elements = problem, name, dynamics, cost, elements
        self.grid = np.linspace(0.0, 1.0, elements + 1) if grid is None else grid
        """(elements + 1,) element boundaries in the phase fraction tau (equal elements by default)."""
        self.path: list[_Constraint] = []
        self.start: list[_Constraint] = []
        self.end: list[_Constraint] = []
        self.bounds: dict[str, tuple[float, float]] = {}
        self.state_bounds: dict[str, tuple] = {}
        self.guess: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self.outputs: Callable | None = None

    def set_outputs(self, fn: Callable) -> "Phase":
        """Make the algebraic variables derived quantities z = fn(x, u) in this phase instead of free
        decision variables (e.g. contact forces that a holonomic contact determines): the NLP is then
        smaller, and z is still exported and usable in constraints."""
        self.outputs = fn
        return self

    def subject_to_path(self, name: str, fn: PointFn, kind: str = "==", interior: bool = False,
                        when: Callable[[np.ndarray], np.ndarray] | None = None) -> "Phase":
        """Impose fn(point) == 0 or <= 0 at every collocation point of the phase.

        With interior=True the phase's first and last points are left out: use it for a bound that
        meets a boundary condition at the switches (it would duplicate it there and make the active
        constraints linearly dependent). `when(tau) -> bool array` restricts it to some points.
        """
        self.path.append(_Constraint(name, fn, _check_kind(kind), interior, when))
        return self

    def subject_to_start(self, name: str, fn: PointFn, kind: str = "==") -> "Phase":
        """Impose a constraint at the phase's first point (e.g. conditions on entering D_j)."""
        self.start.append(_Constraint(name, fn, _check_kind(kind)))
        return self

    def subject_to_end(self, name: str, fn: PointFn, kind: str = "==") -> "Phase":
        """Impose a constraint at the phase's last point."""
        self.end.append(_Constraint(name, fn, _check_kind(kind)))
        return self

    def bound(self, name: str, lower: float | Callable = -np.inf, upper: float | Callable = np.inf) -> "Phase":
        """Simple bounds on a named variable in this phase (lower == upper fixes an input).

        For a state, lower/upper may also be functions of the phase fraction tau (array -> array); state
        bounds become variable bounds at the collocation points (cheap for the solver) and, for
        Hermite–Simpson, constant bounds also bound each element's cubic (through its Bézier points).
        """
        kind, _ = self.problem._names.get(name, (None, None))
        if kind is None:
            raise ProblemError(f"bound: unknown variable {name!r}")
        if kind == "x":
            self.state_bounds[name] = (lower, upper)
        else:
            self.bounds[name] = (float(lower), float(upper))
        return self

    def set_guess(self, fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]) -> "Phase":
        """Initial guess: fn(tau (n,)) -> (x (n, nx), u (n, nu), z (n, nz)) over the phase fraction tau."""
        self.guess = fn
        return self


def _check_kind(kind: str) -> str:
    if kind not in ("==", "<="):
        raise ProblemError(f"constraint kind must be '==' or '<=', got {kind!r}")
    return kind


@dataclasses.dataclass(frozen=True, eq=False)
class OCPResult:
    """Solution (or last iterate) of a multi-phase problem, as plain numpy arrays.

    Attributes:
        status, message: how the solve ended and why.
        t: (K,) s, point times (knots, and element midpoints for Hermite–Simpson), phase by phase;
            each switch time appears twice (end of one phase, start of the next).
        s: (K,) the independent variable of §3.2 at the same points.
        phase: (K,) int, phase index of each point.
        x, u, z: (K, nx), (K, nu), (K, nz) state, input and algebraic values.
        switch_times: (N,) s.
        cost: objective value.
        max_violation: largest violation of any constraint or bound at the returned point.
        stats: solver name, iterations, build/solve seconds, transcription, elements per phase, ...
    """

    status: Status
    message: str
    t: np.ndarray
    s: np.ndarray
    phase: np.ndarray
    x: np.ndarray
    u: np.ndarray
    z: np.ndarray
    switch_times: np.ndarray
    cost: float
    max_violation: float
    stats: dict
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    algebraic_names: tuple[str, ...]

    def sample(self, name: str, t: np.ndarray | float) -> np.ndarray:
        """Named column at time(s) t, s, interpolated linearly between points."""
        for names, arr in ((self.state_names, self.x), (self.input_names, self.u), (self.algebraic_names, self.z)):
            if name in names:
                return sample_knots(self.t, arr[:, names.index(name)], t)
        raise KeyError(f"unknown variable {name!r}")


class Problem:
    """A multi-phase variational problem with free switch times (paper Problem 1.1 and §3.2)."""

    def __init__(self, state_names: Sequence[str], input_names: Sequence[str], algebraic_names: Sequence[str] = (),
                 t_initial: float = 0.0, t_final: float = 1.0, min_phase_duration: float = 0.0):
        self.state_names, self.input_names = tuple(state_names), tuple(input_names)
        self.algebraic_names = tuple(algebraic_names)
        self._names = {n: ("x", i) for i, n in enumerate(self.state_names)}
        self._names.update({n: ("u", i) for i, n in enumerate(self.input_names)})
        self._names.update({n: ("z", i) for i, n in enumerate(self.algebraic_names)})
        if len(self._names) != len(self.state_names) + len(self.input_names) + len(self.algebraic_names):
            raise ProblemError("state, input and algebraic names must be distinct")
        if not t_final > t_initial:
            raise ProblemError(f"t_final ({t_final}) must exceed t_initial ({t_initial})")
        self.t_initial, self.t_final, self.min_phase_duration = float(t_initial), float(t_final), float(min_phase_duration)
        self.phases: list[Phase] = []
        self.initial: list[_Constraint] = []
        self.final: list[_Constraint] = []
        self.linked = False
        self.reset: Callable[[int, ca.SX], ca.SX] | None = None
        self.switch_guess: np.ndarray | None = None

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def nz(self) -> int:
        return len(self.algebraic_names)

    def add_phase(self, name: str, dynamics: Callable, cost: Callable | None = None, elements: int = 30,
                  grid: Sequence[float] | None = None) -> Phase:
        """Append phase D_j with ẋ = dynamics(x, u, z) and running cost cost(x, u, z) (None: no cost).

        `grid` optionally gives the element boundaries in the phase fraction tau (strictly increasing
        from 0 to 1; it then sets the element count), e.g. shorter elements where constraints act over a
        short window; default `elements` equal elements.
        """
        ph = Phase(self, name, dynamics, cost, elements, grid)
        self.phases.append(ph)
        return ph

    def link_phases(self, reset: Callable[[int, ca.SX], ca.SX] | None = None) -> "Problem":
        """Link every phase to the next at its switch: x(t_{j+1}⁺) = reset(j, x(t_{j+1}⁻)).

        Args:
            reset: the state jump of switch j (phase j → j+1) as a CasADi expression of the state at the
                end of phase j, e.g. an impact that zeroes a velocity; default identity (continuity,
                no impact). Components it returns unchanged (the same symbol) are continuous.
        """
        self.linked = True
        self.reset = reset
        return self

    def _reset_changes(self, j: int) -> np.ndarray:
        """(nx,) bool: the state components switch j's reset map changes (False: continuous)."""
        if self.reset is None:
            return np.zeros(self.nx, bool)
        x = ca.SX.sym("x", self.nx)
        xp = ca.vec(self.reset(j, x))
        if xp.numel() != self.nx:
            raise ProblemError(f"reset of switch {j} returns {xp.numel()} components, expected {self.nx}")
        return np.array([not ca.is_equal(xp[i], x[i]) for i in range(self.nx)])

    def subject_to_initial(self, fn: Callable[[ca.SX], ca.SX], name: str = "initial") -> "Problem":
        """Boundary condition α(x(t_0)) = 0 (paper eq. 4)."""
        self.initial.append(_Constraint(name, lambda pt: fn(pt.x), "=="))
        return self

    def subject_to_final(self, fn: Callable[[ca.SX], ca.SX], name: str = "final") -> "Problem":
        """Boundary condition β(x(t_1)) = 0 (paper eq. 4)."""
        self.final.append(_Constraint(name, lambda pt: fn(pt.x), "=="))
        return self

    def set_switch_guess(self, switch_times: Sequence[float]) -> "Problem":
        self.switch_guess = np.asarray(switch_times, float)
        return self

    # ------------------------------------------------------------------------------------------------
    def transcribe(self, transcription: Transcription | str = Transcription.HERMITE_SIMPSON) -> "NLP":
        """Build the nonlinear program (eq. 10 in s-time) for this problem."""
        return NLP(self, Transcription(transcription))

    def solve(self, transcription: Transcription | str = Transcription.HERMITE_SIMPSON, solver: str = "ipopt",
              options: dict | None = None) -> OCPResult:
        """Transcribe and solve. solver: "ipopt" (CasADi's IPOPT) or "auglag" (augmented Lagrangian–Newton)."""
        return self.transcribe(transcription).solve(solver, options)


class NLP:
    """The transcribed problem: decision vector, objective and constraints as CasADi SX, with bounds."""

    def __init__(self, problem: Problem, transcription: Transcription):
        t0 = time.perf_counter()
        if not problem.phases:
            raise ProblemError("the problem has no phases")
        self.problem, self.transcription = problem, transcription
        P = len(problem.phases)
        nx, nu, nz = problem.nx, problem.nu, problem.nz
        hs = transcription is Transcription.HERMITE_SIMPSON
        xs, us, zs = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("z", nz)
        tau_s, dur_s = ca.SX.sym("tau"), ca.SX.sym("dur")

        self._w: list[ca.SX] = []  # decision variable blocks
        self._lbw: list[np.ndarray] = []
        self._ubw: list[np.ndarray] = []
        self._w0: list[np.ndarray] = []
        self._g: list[ca.SX] = []
        self._lbg: list[np.ndarray] = []
        self._ubg: list[np.ndarray] = []
        self.constraint_names: list[tuple[str, int]] = []  # (name, count) blocks, for diagnostics

        N = P - 1
        T = ca.SX.sym("t_switch", N)
        if problem.switch_guess is not None and len(problem.switch_guess) != N:
            raise ProblemError(f"switch guess has {len(problem.switch_guess)} times for {N} switches")
        T_guess = problem.switch_guess if problem.switch_guess is not None else \
            problem.t_initial + (problem.t_final - problem.t_initial) * np.arange(1, P) / P
        self._add_var(T, np.full(N, problem.t_initial), np.full(N, problem.t_final), T_guess)
        self.T = T
        bounds_t = ca.vertcat(problem.t_initial, T, problem.t_final)
        gap = bounds_t[1:] - bounds_t[:-1]
        self._add_con("phase_duration", gap, problem.min_phase_duration, np.inf)

        self.points = []  # per phase: dict of symbolic point matrices and their tau and s
        cost = 0
        for j, ph in enumerate(problem.phases):
            n = ph.elements
            h_tau = np.diff(ph.grid)  # (n,) element lengths in the phase fraction
            h_s = ca.DM(h_tau / P).T  # (1, n) element lengths in s, broadcast over the state rows
            dur = bounds_t[j + 1] - bounds_t[j]
            dtds = P * dur  # paper §3.2: dt/ds = (N+1)(t_{j+1} - t_j)
            f = ca.Function("F", [xs, us, zs], [ph.dynamics(xs, us, zs)])
            Lf = ca.Function("L", [xs, us, zs], [ph.cost(xs, us, zs) if ph.cost else ca.SX(0)])
            # knot and midpoint variables, stored as (dim, n_points) matrices
            if hs:
                npts = 2 * n + 1  # knot, midpoint, knot, ..., interleaved in time order
            else:
                npts = n + 1
            if hs:  # knots at the grid, midpoints halfway
                tau = np.empty(npts)
                tau[0::2], tau[1::2] = ph.grid, 0.5 * (ph.grid[:-1] + ph.grid[1:])
            else:
                tau = ph.grid.copy()
            X = ca.SX.sym(f"X{j}", nx, npts)
            U = ca.SX.sym(f"U{j}", nu, npts)
            zfun = None
            if ph.outputs is not None and any(problem._names[b][0] == "z" for b in ph.bounds):
                raise ProblemError(f"phase {ph.name!r}: its algebraic variables are outputs; bound them "
                                   f"with path constraints instead")
            if ph.outputs is not None:
                zfun = ca.Function("z", [xs, us], [ph.outputs(xs, us)])
                Z = zfun.map(npts)(X, U)
            else:
                Z = ca.SX.sym(f"Z{j}", nz, npts)
            xg, ug, zg = self._phase_guess(ph, tau)
            lbu, ubu, lbz, ubz = self._phase_bounds(ph)
            lbx, ubx = self._state_bounds(ph, j, tau)
            for k in range(npts):  # variables interleaved per point keep the KKT matrix banded
                self._add_var(X[:, k], lbx[k], ubx[k], xg[k])
                self._add_var(U[:, k], lbu, ubu, ug[k])
                if zfun is None:
                    self._add_var(Z[:, k], lbz, ubz, zg[k])
            Fm = f.map(npts)(X, U, Z)
            G = dtds * Fm  # dx/ds
            Lm = dtds * Lf.map(npts)(X, U, Z)
            if hs:
                knot, mid, nxt = list(range(0, npts - 1, 2)), list(range(1, npts, 2)), list(range(2, npts, 2))
                Xk, Xm, Xk1 = X[:, knot], X[:, mid], X[:, nxt]
                Gk, Gm, Gk1 = G[:, knot], G[:, mid], G[:, nxt]
                hx = ca.repmat(h_s, nx, 1)
                self._add_con(f"{ph.name}.collocation_mid", ca.vec(Xm - (Xk + Xk1) / 2 - hx / 8 * (Gk - Gk1)), 0, 0)
                self._add_con(f"{ph.name}.collocation", ca.vec(Xk1 - Xk - hx / 6 * (Gk + 4 * Gm + Gk1)), 0, 0)
                Lk, Lmid, Lk1 = Lm[:, knot], Lm[:, mid], Lm[:, nxt]
                cost = cost + ca.sum2(h_s / 6 * (Lk + 4 * Lmid + Lk1))
            else:
                hx = ca.repmat(h_s, nx, 1)
                self._add_con(f"{ph.name}.defect", ca.vec(X[:, 1:] - X[:, :-1] - hx / 2 * (G[:, 1:] + G[:, :-1])), 0, 0)
                cost = cost + ca.sum2(h_s / 2 * (Lm[:, 1:] + Lm[:, :-1]))
            # path constraints at every point
            z_pt = zs if zfun is None else zfun(xs, us)
            pt_sym = Point(xs, us, z_pt, f(xs, us, z_pt), tau_s, dur_s, problem._names)
            if hs and ph.state_bounds:
                # A cubic lies within the convex hull of its Bézier control points, so a constant bound
                # that holds at them holds along the whole element (the exported sub-points included),
                # where two knots on a bound would otherwise let the cubic bulge past it.
                P1 = X[:, knot] + hx / 3 * G[:, knot]
                P2 = X[:, nxt] - hx / 3 * G[:, nxt]
                for name, (lo, hi) in ph.state_bounds.items():
                    i = problem._names[name][1]
                    for side, b, sign in (("lower", lo, -1.0), ("upper", hi, 1.0)):
                        if not callable(b) and np.isfinite(b):
                            self._add_kind(f"{ph.name}.{name}_{side}@bezier",
                                           sign * (ca.horzcat(P1[i, :], P2[i, :]) - b), "<=")
            prev_names = {c.name for c in problem.phases[j - 1].path} if j > 0 and problem.linked else set()
            jumps = problem._reset_changes(j - 1) if j > 0 and problem.linked else np.zeros(nx, bool)
            for c in ph.path:
                expr = ca.vec(c.fn(pt_sym))
                cf = ca.Function("c", [xs, us, zs, tau_s, dur_s], [expr])
                lo, hi = 0, npts
                if c.interior:
                    lo, hi = 1, npts - 1
                elif c.name in prev_names and not (ca.depends_on(expr, us) or ca.depends_on(expr, zs)) \
                        and not (jumps.any() and ca.depends_on(expr, xs[np.flatnonzero(jumps).tolist()])):
                    lo = 1  # a state-only constraint already holds at the previous phase's last point
                idx = [k for k in range(lo, hi) if c.when is None or bool(c.when(tau[k:k + 1])[0])]
                if not idx:
                    continue
                vals = cf.map(len(idx))(X[:, idx], U[:, idx], Z[:, idx], ca.DM(tau[idx]).T,
                                        ca.repmat(dur, 1, len(idx)))
                self._add_kind(f"{ph.name}.{c.name}", ca.vec(vals), c.kind)
            for cons, k in ((ph.start, 0), (ph.end, npts - 1)):
                for c in cons:
                    cf = ca.Function("c", [xs, us, zs, tau_s, dur_s], [ca.vec(c.fn(pt_sym))])
                    self._add_kind(f"{ph.name}.{c.name}", cf(X[:, k], U[:, k], Z[:, k], tau[k], dur), c.kind)
            s0 = j / P
            self.points.append(dict(X=X, U=U, Z=Z, tau=tau, s=s0 + tau / P, j=j, f=f, n=n, grid=ph.grid))
            if j == 0:
                for c in problem.initial:
                    self._add_kind(c.name, ca.vec(c.fn(Point(X[:, 0], U[:, 0], Z[:, 0], None, 0, dur, problem._names))), "==")
        if problem.linked:
            for j in range(P - 1):
                a, b = self.points[j]["X"][:, -1], self.points[j + 1]["X"][:, 0]
                if problem.reset is not None:
                    a = ca.vec(problem.reset(j, a))
                self._add_con(f"link_{j}_{j + 1}", a - b, 0, 0)
        last = self.points[-1]
        for c in problem.final:
            self._add_kind(c.name, ca.vec(c.fn(Point(last["X"][:, -1], None, None, None, 1, None, problem._names))), "==")

        self.w = ca.vertcat(*self._w)
        self.g = ca.vertcat(*self._g)
        self.f = cost
        self.lbw, self.ubw = np.concatenate(self._lbw), np.concatenate(self._ubw)
        self.w0 = np.concatenate(self._w0)
        self.lbg, self.ubg = np.concatenate(self._lbg), np.concatenate(self._ubg)
        # one function maps the decision vector to every point's values, for unpacking results
        outs = [T] + [ca.horzcat(p["X"].T, p["U"].T, p["Z"].T) for p in self.points]
        self._unpack = ca.Function("unpack", [self.w], outs)
        self.build_time_s = time.perf_counter() - t0

    # --- construction helpers -----------------------------------------------------------------------
    def _add_var(self, sym, lb, ub, x0):
        self._w.append(ca.vec(sym))
        n = sym.numel()
        self._lbw.append(np.broadcast_to(np.asarray(lb, float), (n,)).copy())
        self._ubw.append(np.broadcast_to(np.asarray(ub, float), (n,)).copy())
        self._w0.append(np.broadcast_to(np.asarray(x0, float), (n,)).copy())

    def _add_con(self, name, expr, lb, ub):
        expr = ca.vec(expr)
        n = expr.numel()
        if n == 0:
            return
        self._g.append(expr)
        self._lbg.append(np.full(n, lb, float))
        self._ubg.append(np.full(n, ub, float))
        self.constraint_names.append((name, n))

    def _add_kind(self, name, expr, kind):
        self._add_con(name, expr, 0.0 if kind == "==" else -np.inf, 0.0)

    def _phase_guess(self, ph: Phase, tau: np.ndarray):
        p = self.problem
        if ph.guess is None:
            return np.zeros((tau.size, p.nx)), np.zeros((tau.size, p.nu)), np.zeros((tau.size, p.nz))
        x, u, z = ph.guess(tau)
        return (np.asarray(x, float).reshape(tau.size, p.nx), np.asarray(u, float).reshape(tau.size, p.nu),
                np.asarray(z, float).reshape(tau.size, p.nz))

    def _state_bounds(self, ph: Phase, j: int, tau: np.ndarray):
        """(npts, nx) lower and upper state bounds at the phase's points."""
        p = self.problem
        lb, ub = np.full((tau.size, p.nx), -np.inf), np.full((tau.size, p.nx), np.inf)
        prev = p.phases[j - 1].state_bounds if j > 0 and p.linked else {}
        jumps = p._reset_changes(j - 1) if j > 0 and p.linked else np.zeros(p.nx, bool)
        for name, (lo, hi) in ph.state_bounds.items():
            i = p._names[name][1]
            lb[:, i] = np.broadcast_to(np.asarray(lo(tau) if callable(lo) else lo, float), tau.shape)
            ub[:, i] = np.broadcast_to(np.asarray(hi(tau) if callable(hi) else hi, float), tau.shape)
            if name in prev and not jumps[i]:  # already bounded at the previous phase's last point (same value)
                lb[0, i], ub[0, i] = -np.inf, np.inf
        return lb, ub

    def _phase_bounds(self, ph: Phase):
        p = self.problem
        lbu, ubu = np.full(p.nu, -np.inf), np.full(p.nu, np.inf)
        lbz, ubz = np.full(p.nz, -np.inf), np.full(p.nz, np.inf)
        for name, (lo, hi) in ph.bounds.items():
            kind, i = p._names[name]
            (lbu if kind == "u" else lbz)[i] = lo
            (ubu if kind == "u" else ubz)[i] = hi
        return lbu, ubu, lbz, ubz

    # --- solving ------------------------------------------------------------------------------------
    def max_violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """Largest violation of a constraint or variable bound at (w, g = g(w)), in the problem's units."""
        v = np.concatenate([np.maximum(self.lbg - g, 0), np.maximum(g - self.ubg, 0),
                            np.maximum(self.lbw - w, 0), np.maximum(w - self.ubw, 0)])
        return float(v.max()) if v.size else 0.0

    def worst_constraint(self, g: np.ndarray) -> tuple[str, float]:
        """(name, violation) of the constraint block that is violated most."""
        viol = np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)
        worst, name, i = -1.0, "", 0
        for nm, n in self.constraint_names:
            v = float(viol[i:i + n].max())
            if v > worst:
                worst, name = v, nm
            i += n
        return name, worst

    def ipopt_solver(self, options: dict | None = None) -> ca.Function:
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": 1e-10, "ipopt.max_iter": 500,
                "ipopt.mu_strategy": "adaptive"}
        opts.update(options or {})
        return ca.nlpsol("ocp", "ipopt", {"x": self.w, "f": self.f, "g": self.g}, opts)

    def solve(self, solver: str = "ipopt", options: dict | None = None, w0: np.ndarray | None = None) -> OCPResult:
        """Solve from the built-in guess (or `w0`) and return the result (the last iterate on failure)."""
        w0 = self.w0 if w0 is None else w0
        t0 = time.perf_counter()
        if solver == "ipopt":
            S = self.ipopt_solver(options)
            t_setup = time.perf_counter() - t0
            t1 = time.perf_counter()
            sol = S(x0=w0, lbx=self.lbw, ubx=self.ubw, lbg=self.lbg, ubg=self.ubg)
            solve_s = time.perf_counter() - t1
            st = S.stats()
            w = np.asarray(sol["x"]).ravel()
            g = np.asarray(sol["g"]).ravel()
            f = float(sol["f"])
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
            ineq = self.lbg != self.ubg
            eq_rows, in_rows = np.flatnonzero(~ineq).tolist(), np.flatnonzero(ineq).tolist()
            slack = ca.SX.sym("s", len(in_rows))
            g_all = ca.Function("g_all", [self.w], [self.g])
            s0 = np.clip(np.asarray(g_all(w0)).ravel()[in_rows], self.lbg[in_rows], self.ubg[in_rows])
            g2 = ca.vertcat(self.g[eq_rows] - self.lbg[eq_rows], self.g[in_rows] - slack)
            S = AugLagSolver({"x": ca.vertcat(self.w, slack), "f": self.f, "g": g2}, dict(options or {}))
            t_setup = time.perf_counter() - t0
            r = S.solve(np.concatenate([w0, s0]), np.concatenate([self.lbw, self.lbg[in_rows]]),
                        np.concatenate([self.ubw, self.ubg[in_rows]]), np.zeros(g2.numel()), np.zeros(g2.numel()))
            n = self.w.numel()
            w, f, solve_s = r.x[:n], r.f, r.solve_time_s
            g = np.asarray(g_all(w)).ravel()
            status = {"solved": Status.SOLVED, "max_iterations": Status.MAX_ITERATIONS}.get(r.status, Status.FAILED)
            message = f"augmented Lagrangian: {r.message}"
            iters = r.outer_iterations
            extra = {"newton_iterations": r.newton_iterations}
        else:
            raise ProblemError(f"unknown solver {solver!r}; use 'ipopt' or 'auglag'")
        viol = self.max_violation(w, g)
        if status is Status.SOLVED and viol > 1e-6:
            status = Status.FAILED
            name, v = self.worst_constraint(g)
            message += f"; constraint {name} violated by {v:.2e}"
        elif status is not Status.SOLVED:
            name, v = self.worst_constraint(g)
            message += f"; worst constraint {name} violated by {v:.2e}"
        stats = {"name": solver, "status": status.value, "message": message, "iterations": iters,
                 "solve_time_s": solve_s, "setup_time_s": t_setup, "build_time_s": self.build_time_s,
                 "transcription": self.transcription.value,
                 "elements_per_phase": [ph.elements for ph in self.problem.phases],
                 "n_variables": int(self.w.numel()), "n_constraints": int(self.g.numel()),
                 "max_constraint_violation": viol, **extra}
        return self.result(w, f, viol, status, message, stats)

    def result(self, w, f, viol, status, message, stats, refine: int | None = None) -> OCPResult:
        """Unpack a decision vector into an OCPResult.

        Hermite–Simpson points are exported `refine` per element (default 4): states from each element's
        cubic, inputs and algebraic variables from its quadratic, so that piecewise-linear interpolation
        between exported points reproduces the transcription's inputs closely. Trapezoid points are the
        knots (its inputs are piecewise linear already).
        """
        outs = self._unpack(w)
        T = np.asarray(outs[0]).ravel()
        p = self.problem
        nx, nu = p.nx, p.nu
        hs = self.transcription is Transcription.HERMITE_SIMPSON
        refine = (HS_EXPORT_REFINE if hs else 1) if refine is None else refine
        bt = np.concatenate([[p.t_initial], T, [p.t_final]])
        ts, ss, ph_idx, rows = [], [], [], []
        for j, (pts, val) in enumerate(zip(self.points, outs[1:])):
            val = np.asarray(val)
            tau = pts["tau"]
            if hs and refine != 2:
                val, tau = self._refine_hs(pts, val, bt[j + 1] - bt[j], refine)
            tj = bt[j] + tau * (bt[j + 1] - bt[j])
            # the phase's first and last points are exactly its switch times: bt[j] + 1·(bt[j+1] − bt[j])
            # can differ from bt[j+1] by an ulp and make the duplicated switch knot go backwards
            tj[0], tj[-1] = bt[j], bt[j + 1]
            ts.append(tj)
            ss.append(j / len(self.points) + tau / len(self.points))
            ph_idx.append(np.full(tau.size, j))
            rows.append(val)
        allv = np.vstack(rows)
        return OCPResult(status=status, message=message, t=np.concatenate(ts), s=np.concatenate(ss),
                         phase=np.concatenate(ph_idx), x=allv[:, :nx], u=allv[:, nx:nx + nu], z=allv[:, nx + nu:],
                         switch_times=T, cost=f, max_violation=viol, stats=stats, state_names=p.state_names,
                         input_names=p.input_names, algebraic_names=p.algebraic_names)

    def _refine_hs(self, pts: dict, val: np.ndarray, duration: float, refine: int):
        """Resample one Hermite–Simpson phase at `refine` equal sub-intervals per element."""
        p = self.problem
        nx, nu = p.nx, p.nu
        n = pts["n"]
        X, U, Z = val[:, :nx], val[:, nx:nx + nu], val[:, nx + nu:]
        Xd = np.asarray(pts["f"].map(X.shape[0])(X.T, U.T, Z.T)).T * duration  # dx/dτ
        k, m, k1 = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2), np.arange(2, 2 * n + 1, 2)
        sig = np.arange(refine) / refine  # fraction within an element, excluding its end
        grid = pts["grid"]
        h = np.diff(grid)[:, None, None]  # (n, 1, 1) element lengths in τ
        # cubic Hermite for states, quadratic Lagrange for inputs and algebraic variables
        h00, h10, h01, h11 = hermite_basis(sig)
        l0, lm, l1 = 2 * (sig - 0.5) * (sig - 1), -4 * sig * (sig - 1), 2 * sig * (sig - 0.5)
        xs = (h00[None, :, None] * X[k][:, None] + h10[None, :, None] * h * Xd[k][:, None]
              + h01[None, :, None] * X[k1][:, None] + h11[None, :, None] * h * Xd[k1][:, None])
        uz = val[:, nx:]
        uzs = l0[None, :, None] * uz[k][:, None] + lm[None, :, None] * uz[m][:, None] + l1[None, :, None] * uz[k1][:, None]
        out = np.concatenate([np.concatenate([xs, uzs], axis=2).reshape(n * refine, -1), val[-1:]], axis=0)
        tau = np.concatenate([(grid[:-1, None] + sig[None, :] * h[:, :, 0]).ravel(), [1.0]])
        return out, tau
