"""The declaration of a multi-phase variational problem: the method of Žefran & Kumar §2–§3.2.

A problem is a fixed sequence of phases (discrete states D_j), each with its own dynamics ẋ = F_j(x, u, z),
equality and inequality path constraints G_j = 0, H_j ≤ 0, and running cost L_j; the switch times
t_1 < … < t_N between phases are decision variables (paper Problem 1.1). Following §3.2 the switch
times are made part of the state (ṫ_i = 0, carried here as constant decision variables) and a new
independent variable s is introduced in which phase j occupies the fixed interval [j/(N+1), (j+1)/(N+1)]:

    dx/ds = (N+1)(t_{j+1} − t_j) F_j(x, u, z),     Ĵ = ∫ (N+1)(t_{j+1} − t_j) L_j ds.

The final time is fixed (a number or a parameter expression) or free (`FreeTime`: one more decision
variable, t_{N+1}). Usage reads like the paper::

    ocp = Problem(state_names, input_names, algebraic_names, t_initial=0.0, t_final=10.0)
    m = ocp.parameter("mass_kg", 1.0)              # a constant the NLP takes as a parameter
    p = ocp.add_phase("D1", dynamics=f, cost=L, elements=30)
    p.subject_to_path("contact", lambda pt: ..., kind="==")
    p.subject_to_path("friction", lambda pt: ..., kind="<=")
    ocp.link_phases()                              # or link_phases(reset=lambda j, x_minus: x_plus)
    ocp.subject_to_initial(lambda pt: pt.x - x0)   # boundary conditions get the named point too
    ocp.subject_to_final(lambda pt: pt["y"] - 1.0)
    result = solve(ocp)                            # graspgait.planner.ocp.solve

Constraints hold because of their values (see `graspgait.planner.transcription`). Nothing here knows
about fingers or contact; `graspgait.planner.grasp` builds the grasp gait on it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from graspgait.planner.interp import sample_knots
from graspgait.planner.status import Status, Transcription


class ProblemError(ValueError):
    """The problem is ill-posed as built (not a solver failure)."""


@dataclasses.dataclass
class Point:
    """Symbolic values at one collocation point, handed to constraint and cost callbacks.

    Path constraints get one at every point they act on; start, end and boundary conditions
    (`Problem.subject_to_initial`, `subject_to_final`) get the point they act on, so every callback reads
    its variables by name: ``pt["r1"]``, ``pt.dot("phi")``.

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


@dataclasses.dataclass(frozen=True, eq=False)
class ParametricGrid:
    """Element boundaries of a phase that move with the problem's parameters: τ_k = a_k + b_k·g, with g
    a scalar expression of the parameters (e.g. 1/duration, for elements sized in seconds).

    The element count, and which points a `when` mask selects, are decided at the parameter values the
    problem is built with; the boundaries follow the values it is solved at, so one transcription
    serves every value for which they still increase from 0 to 1 (the caller keeps to those).

    Attributes:
        a, b: (elements + 1,) the boundaries' constant part and their part per unit of g; a[0] = 0,
            a[-1] = 1 and b[0] = b[-1] = 0.
        g: the scalar expression (CasADi SX of the problem's parameter symbols).
    """

    a: np.ndarray
    b: np.ndarray
    g: ca.SX
Bound = "float | ca.SX | Callable[[np.ndarray], np.ndarray | ca.SX]"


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
                 grid: "Sequence[float] | ParametricGrid | None" = None):
        self.grid_parametric: ParametricGrid | None = None
        if isinstance(grid, ParametricGrid):
            a, b = np.asarray(grid.a, float), np.asarray(grid.b, float)
            if a.shape != b.shape or a.ndim != 1 or a[0] != 0.0 or a[-1] != 1.0 or b[0] != 0.0 or b[-1] != 0.0:
                raise ProblemError(f"phase {name!r}: a parametric grid needs a, b of one shape with a from 0 to 1 "
                                   f"and b zero at both ends")
            self.grid_parametric = ParametricGrid(a, b, ca.SX(grid.g))
            grid = a + b * problem.value(grid.g)  # at the values the problem is built with
            grid[0], grid[-1] = 0.0, 1.0
        if grid is not None:
            grid = np.array(grid, float)
            if grid.ndim != 1 or grid.size < 2 or grid[0] != 0.0 or grid[-1] != 1.0 or np.any(np.diff(grid) <= 0):
                raise ProblemError(f"phase {name!r}: grid must increase strictly from 0 to 1, got {grid}")
            elements = grid.size - 1
        if elements < 1:
            raise ProblemError(f"phase {name!r}: elements must be >= 1, got {elements}")
        self.problem, self.name, self.dynamics, self.cost, self.elements = problem, name, dynamics, cost, elements
        self.grid = np.linspace(0.0, 1.0, elements + 1) if grid is None else grid
        """(elements + 1,) element boundaries in the phase fraction tau (equal elements by default; a
        `ParametricGrid` at the parameter values the problem was built with)."""
        self.path: list[_Constraint] = []
        self.start: list[_Constraint] = []
        self.end: list[_Constraint] = []
        self.bounds: dict[str, tuple] = {}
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

    def bound(self, name: str, lower: Bound = -np.inf, upper: Bound = np.inf, interior: bool = False) -> "Phase":
        """Simple bounds on a named variable in this phase (lower == upper fixes an input).

        A bound is a number, a CasADi expression of the problem's parameters, or (states only) a
        function of the phase fraction tau (array (n,) -> numbers or a CasADi expression (n,)). State
        bounds become variable bounds at the collocation points (cheap for the solver) and, for
        Hermite–Simpson, bounds that do not depend on tau also bound each element's cubic (through its
        Bézier points). With interior=True a state bound leaves out the phase's first and last points
        (where boundary conditions hold instead).
        """
        kind, _ = self.problem._names.get(name, (None, None))
        if kind is None:
            raise ProblemError(f"bound: unknown variable {name!r}")
        if kind == "x":
            self.state_bounds[name] = (lower, upper, interior)
        else:
            if callable(lower) or callable(upper):
                raise ProblemError(f"bound {name!r}: only state bounds may depend on tau")
            self.bounds[name] = (lower, upper)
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
        status, message: how the solve ended and why (on failure: the worst violated constraint, its
            phase, time and size).
        t: (K,) s, point times (knots, and element midpoints for Hermite–Simpson), phase by phase,
            non-decreasing; each switch time appears twice (end of one phase, start of the next), both
            rows carrying exactly the switch time.
        s: (K,) the independent variable of §3.2 at the same points.
        phase: (K,) int, phase index of each point.
        x, u, z: (K, nx), (K, nu), (K, nz) state, input and algebraic values.
        switch_times: (N,) s.
        t_final: s, the final time (the solved one when it is free).
        cost: objective value.
        max_violation: largest violation of any constraint or bound at the returned point.
        stats: solver name, iterations, build/solve seconds, transcription, elements per phase, ...
        sensitivity: d(cost)/d(parameter) at the solution for every parameter of the problem, from the
            multipliers (empty when the solve did not converge or the solver gives no multipliers).
        worst: where the worst violation is: {"constraint", "phase", "phase_index", "time_s",
            "violation"} (empty when nothing is violated).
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
    sensitivity: dict = dataclasses.field(default_factory=dict)
    worst: dict = dataclasses.field(default_factory=dict)
    t_final: float = math.nan

    @property
    def ok(self) -> bool:
        return self.status is Status.SOLVED

    def __repr__(self) -> str:
        sw = ", ".join(f"{v:.6g}" for v in self.switch_times)
        return (f"OCPResult({self.status.value}, switch_times=[{sw}], t_final={self.t_final:.6g}, "
                f"cost={self.cost:.6g}, max_violation={self.max_violation:.1e})")

    def phase_guesses(self) -> list[Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]]:
        """This solution as an initial guess for a problem of the same phases on another grid: per phase
        fn(tau) -> (x, u, z) interpolated linearly in the phase fraction between the exported points
        (`Phase.set_guess`, `NLP.initial_guess`), e.g. to warm-start a solve on a refined mesh."""
        out = []
        for j in range(int(self.phase.max()) + 1 if self.phase.size else 0):
            m = self.phase == j
            t = self.t[m]
            span = t[-1] - t[0]
            tau = (t - t[0]) / span if span > 0 else np.linspace(0.0, 1.0, t.size)
            vals = [self.x[m], self.u[m], self.z[m]]

            def fn(q, tau=tau, vals=vals):
                q = np.asarray(q, float)
                return tuple(np.column_stack([np.interp(q, tau, v[:, i]) for i in range(v.shape[1])])
                             if v.shape[1] else np.zeros((q.size, 0)) for v in vals)
            out.append(fn)
        return out

    def sample(self, name: str, t: np.ndarray | float) -> np.ndarray:
        """Named column at time(s) t, s, interpolated linearly between points."""
        for names, arr in ((self.state_names, self.x), (self.input_names, self.u), (self.algebraic_names, self.z)):
            if name in names:
                return sample_knots(self.t, arr[:, names.index(name)], t)
        raise KeyError(f"unknown variable {name!r}")


@dataclasses.dataclass(frozen=True)
class FreeTime:
    """A free final time: a decision variable with an initial guess and bounds, s (as rockit's `FreeTime`).

    Attributes:
        guess: the initial guess of the final time.
        lower, upper: its bounds (the final time also stays after the last switch, by
            `min_phase_duration`).
    """

    guess: float
    lower: float = 0.0
    upper: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.guess) and self.lower <= self.guess <= self.upper):
            raise ProblemError(f"FreeTime: need lower <= guess <= upper and a finite guess, got "
                               f"{self.lower!r} <= {self.guess!r} <= {self.upper!r}")


class Problem:
    """A multi-phase variational problem with free switch times (paper Problem 1.1 and §3.2).

    Args:
        state_names, input_names, algebraic_names: the variables, by name (distinct).
        t_initial: the start time, s.
        t_final: the final time, s: a number, a parameter expression, or `FreeTime(guess, lower, upper)`.
        min_phase_duration: each phase lasts at least this long, s (a number or a parameter expression).
    """

    def __init__(self, state_names: Sequence[str], input_names: Sequence[str], algebraic_names: Sequence[str] = (),
                 t_initial: float = 0.0, t_final: "float | ca.SX | FreeTime" = 1.0,
                 min_phase_duration: float | ca.SX = 0.0):
        self.state_names, self.input_names = tuple(state_names), tuple(input_names)
        self.algebraic_names = tuple(algebraic_names)
        self._names = {n: ("x", i) for i, n in enumerate(self.state_names)}
        self._names.update({n: ("u", i) for i, n in enumerate(self.input_names)})
        self._names.update({n: ("z", i) for i, n in enumerate(self.algebraic_names)})
        if len(self._names) != len(self.state_names) + len(self.input_names) + len(self.algebraic_names):
            raise ProblemError("state, input and algebraic names must be distinct")
        self.parameter_names: list[str] = []
        self._param_syms: list[ca.SX] = []
        self._param_values: list[float] = []
        self.t_initial = float(t_initial)
        self.t_final, self.min_phase_duration = t_final, min_phase_duration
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

    # --- parameters ---------------------------------------------------------------------------------
    def parameter(self, name: str, value: float) -> ca.SX:
        """Declare a problem constant that the NLP takes as a parameter; returns its symbol.

        Use the symbol wherever the constant enters (dynamics, constraints, bounds, t_final): the
        transcription is then the same for every value, and the result carries d(cost)/d(parameter).
        """
        if name in self.parameter_names:
            raise ProblemError(f"parameter {name!r} declared twice")
        sym = ca.SX.sym(name)
        self.parameter_names.append(name)
        self._param_syms.append(sym)
        self._param_values.append(float(value))
        return sym

    @property
    def p(self) -> ca.SX:
        """(n_p,) the parameter symbols, in declaration order."""
        return ca.vertcat(*self._param_syms) if self._param_syms else ca.SX(0, 1)

    @property
    def parameter_values(self) -> np.ndarray:
        return np.asarray(self._param_values, float)

    def set_parameter_values(self, values: Sequence[float] | dict) -> "Problem":
        """Set the parameters' values (a sequence in declaration order, or {name: value})."""
        if isinstance(values, dict):
            unknown = set(values) - set(self.parameter_names)
            if unknown:
                raise ProblemError(f"unknown parameters {sorted(unknown)}")
            for k, v in values.items():
                self._param_values[self.parameter_names.index(k)] = float(v)
        else:
            v = [float(a) for a in values]
            if len(v) != len(self._param_values):
                raise ProblemError(f"{len(v)} parameter values for {len(self._param_values)} parameters")
            self._param_values = v
        return self

    def value(self, expr) -> float:
        """Numeric value of a number or a parameter expression at the current parameter values (a free
        final time: its guess)."""
        if isinstance(expr, FreeTime):
            return float(expr.guess)
        if isinstance(expr, (int, float, np.floating)):
            return float(expr)
        f = ca.Function("value", [self.p], [ca.SX(expr)])
        return float(f(self.parameter_values))

    # --- phases and conditions ----------------------------------------------------------------------
    def add_phase(self, name: str, dynamics: Callable, cost: Callable | None = None, elements: int = 30,
                  grid: "Sequence[float] | ParametricGrid | None" = None) -> Phase:
        """Append phase D_j with ẋ = dynamics(x, u, z) and running cost cost(x, u, z) (None: no cost).

        `grid` optionally gives the element boundaries in the phase fraction tau, strictly increasing
        from 0 to 1 (it then sets the element count): e.g. short elements where constraints act over a
        short window; a `ParametricGrid` makes them move with the parameters (declare them first).
        Default: `elements` equal elements.
        """
        ph = Phase(self, name, dynamics, cost, elements, grid)
        self.phases.append(ph)
        return ph

    def link_phases(self, reset: Callable[[int, ca.SX], ca.SX] | None = None) -> "Problem":
        """Join consecutive phases at their switch: x(t_i⁺) = reset(i, x(t_i⁻)) (default: continuity).

        `reset(j, x_minus)` returns the state at the start of phase j+1 from the state at the end of
        phase j as a CasADi expression (e.g. a plastic impact that zeroes one velocity component).
        Components it leaves unchanged are one decision variable shared by both phases; the others are
        variables of their own, tied to the reset by equality rows.
        """
        self.linked, self.reset = True, reset
        return self

    def subject_to_initial(self, fn: PointFn, name: str = "initial", kind: str = "==") -> "Problem":
        """Boundary condition α(x(t_0)) = 0 (paper eq. 4), or <= 0: fn gets the first `Point`."""
        self.initial.append(_Constraint(name, fn, _check_kind(kind)))
        return self

    def subject_to_final(self, fn: PointFn, name: str = "final", kind: str = "==") -> "Problem":
        """Boundary condition β(x(t_1)) = 0 (paper eq. 4), or <= 0: fn gets the last `Point`."""
        self.final.append(_Constraint(name, fn, _check_kind(kind)))
        return self

    @property
    def free_final_time(self) -> bool:
        return isinstance(self.t_final, FreeTime)

    def set_switch_guess(self, switch_times: Sequence[float]) -> "Problem":
        self.switch_guess = np.asarray(switch_times, float)
        return self
