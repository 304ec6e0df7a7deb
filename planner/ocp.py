"""A general multi-phase variational planner: the method of Žefran & Kumar §2–§3.

A problem is a fixed sequence of phases (discrete states D_j), each with its own dynamics ẋ = F_j(x, u, z),
equality and inequality path constraints G_j = 0, H_j ≤ 0, and running cost L_j; the switch times
t_1 < … < t_N between phases are decision variables. Following §3.2 the switch times are made part of
the state (ṫ_i = 0, carried here as constant decision variables) and a new independent variable s is
introduced in which phase j occupies the fixed interval [j/(N+1), (j+1)/(N+1)], so that

    dx/ds = (N+1)(t_{j+1} − t_j) F_j(x, u, z),     Ĵ = ∫ (N+1)(t_{j+1} − t_j) L_j ds.

The problem is transcribed on elements in s (equal by default; a phase may give its own grid, e.g. short
elements where constraints act over a short window), either with the paper's finite elements (piecewise-
linear shape functions, the dynamics integrated over each element: the trapezoid rule, eqs. 7–10) or with
Hermite–Simpson collocation (cubic states, quadratic inputs; the default, far more accurate per element).

Usage reads like the paper::

    ocp = Problem(state_names, input_names, algebraic_names, t_initial=0.0, t_final=10.0)
    m = ocp.parameter("mass_kg", 1.0)              # a constant the NLP takes as a parameter
    p = ocp.add_phase("D1", dynamics=f, cost=L, elements=30)
    p.subject_to_path("contact", lambda pt: ..., kind="==")
    p.subject_to_path("friction", lambda pt: ..., kind="<=")
    ocp.link_phases()                              # or link_phases(reset=lambda j, x_minus: x_plus)
    ocp.subject_to_initial(lambda x: x - x0); ocp.subject_to_final(lambda x: ...)
    result = ocp.solve()

Constraints hold because of their values: phases that are linked share the decision variables of the
switch knot (every state component the reset map leaves unchanged), variable bounds meeting at a shared
point are intersected, and a constraint row is left out only where an identical row (the same
expression of the same variables and parameters) is already imposed at that point.

Transcription (`NLP`): every constraint block and the cost are small CasADi kernels — one per phase and
constraint, evaluated per point or per element — each differentiated once; the NLP's functions, their
Jacobian and the Hessian of the Lagrangian are assembled from the kernels through constant index
tables. Problem constants declared with `Problem.parameter` are NLP parameters, so one transcription and
one solver serve every problem of the same structure; the assembled functions can be compiled to C and
cached on disk (`graspgait.planner.cache`). The optimal cost's derivative with respect to every parameter
comes from the multipliers (`OCPResult.sensitivity`). `assembly="flat"` builds the same NLP as one flat
expression graph differentiated by CasADi (the reference the kernel assembly is tested against).

Nothing here knows about fingers or contact; `planner.grasp` builds the grasp gait on it.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import logging
import pickle
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from graspgait.planner.interp import hermite_basis, sample_knots
from graspgait.planner.interrupts import solver_interrupts

log = logging.getLogger(__name__)

# Hermite–Simpson elements are exported (and their state bounds checked) at this many equal
# sub-intervals: piecewise-linear u through them reproduces the quadratic inputs well enough that
# re-integrating the exported u(t) lands within a few thousandths of a degree of the plan.
HS_EXPORT_REFINE = 8

# A converged solve whose constraints are violated by more than this (SI units) is reported FAILED.
SOLVED_VIOLATION_TOL = 1e-6

IPOPT_DEFAULTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                  "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": 1e-10, "ipopt.max_iter": 500,
                  "ipopt.mu_strategy": "adaptive"}
"""IPOPT settings of every solve (tolerances tight enough for sensitivities from the multipliers)."""

# Compiling costs seconds once per structure (then milliseconds to load); an NLP smaller than this
# solves in tens of milliseconds uncompiled, so it is compiled only when asked explicitly.
COMPILE_MIN_VARIABLES = 1000

# MUMPS fill-reducing ordering, chosen by measurement (README, Performance): QAMD (ICNTL(7) = 6) on every
# NLP. On 8 tasks of the default structure it solved in 0.83x the time of IPOPT's automatic choice (AMD:
# 0.81x) with the same iterations; AMD fails the paper's constraint set (Error_In_Step_Computation),
# which QAMD solves in the automatic choice's 391 iterations.
MUMPS_PIVOT_ORDER = 6

# MUMPS's working space, in percent above its own estimate (IPOPT's default is 1000): it changes no
# arithmetic, only how much fresh memory each factorisation touches (measured: README, Performance).
# Should a factorisation need more, IPOPT doubles it and factorises again.
MUMPS_MEM_PERCENT = 100


def ipopt_settings(options: dict | None = None) -> dict:
    """IPOPT's settings for a solve: `IPOPT_DEFAULTS`, the MUMPS ordering and workspace, then `options`."""
    opts = dict(IPOPT_DEFAULTS)
    opts["ipopt.mumps_pivot_order"] = MUMPS_PIVOT_ORDER
    opts["ipopt.mumps_mem_percent"] = MUMPS_MEM_PERCENT
    opts.update(options or {})
    return opts

SNAPSHOT_FORMAT = "graspgait.nlp-snapshot/2"
"""Version of `NLP.snapshot`'s contents (a changed NLP layout bumps it)."""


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
                 grid: Sequence[float] | None = None):
        if grid is not None:
            grid = np.array(grid, float)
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

    def sample(self, name: str, t: np.ndarray | float) -> np.ndarray:
        """Named column at time(s) t, s, interpolated linearly between points."""
        for names, arr in ((self.state_names, self.x), (self.input_names, self.u), (self.algebraic_names, self.z)):
            if name in names:
                return sample_knots(self.t, arr[:, names.index(name)], t)
        raise KeyError(f"unknown variable {name!r}")


class Problem:
    """A multi-phase variational problem with free switch times (paper Problem 1.1 and §3.2)."""

    def __init__(self, state_names: Sequence[str], input_names: Sequence[str], algebraic_names: Sequence[str] = (),
                 t_initial: float = 0.0, t_final: float | ca.SX = 1.0, min_phase_duration: float | ca.SX = 0.0):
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
        """Numeric value of a number or a parameter expression at the current parameter values."""
        if isinstance(expr, (int, float, np.floating)):
            return float(expr)
        f = ca.Function("value", [self.p], [ca.SX(expr)])
        return float(f(self.parameter_values))

    # --- phases and conditions ----------------------------------------------------------------------
    def add_phase(self, name: str, dynamics: Callable, cost: Callable | None = None, elements: int = 30,
                  grid: Sequence[float] | None = None) -> Phase:
        """Append phase D_j with ẋ = dynamics(x, u, z) and running cost cost(x, u, z) (None: no cost).

        `grid` optionally gives the element boundaries in the phase fraction tau, strictly increasing
        from 0 to 1 (it then sets the element count): e.g. short elements where constraints act over a
        short window. Default: `elements` equal elements.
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
    def transcribe(self, transcription: Transcription | str = Transcription.HERMITE_SIMPSON,
                   assembly: str = "kernels", compile: bool | None = None,
                   progress: Callable[[str], None] | None = None) -> "NLP":
        """Build the nonlinear program (eq. 10 in s-time) for this problem.

        Args:
            transcription: "hermite-simpson" (default) or "trapezoid".
            assembly: "kernels" (default: per-point/per-element kernels assembled through index
                tables) or "flat" (one expression graph differentiated by CasADi; the reference).
            compile: compile the kernel assembly to C and cache it on disk; None: when the NLP has
                at least COMPILE_MIN_VARIABLES variables, unless the environment says not to (see
                `graspgait.planner.cache`). Without a C compiler the uncompiled kernels are used.
            progress: called with a line when something slow happens (the first compile).
        """
        return NLP(self, Transcription(transcription), assembly=assembly, compile=compile, progress=progress)

    def solve(self, transcription: Transcription | str = Transcription.HERMITE_SIMPSON, solver: str = "ipopt",
              options: dict | None = None) -> OCPResult:
        """Transcribe and solve. solver: "ipopt" (CasADi's IPOPT) or "auglag" (augmented Lagrangian–Newton)."""
        return self.transcribe(transcription).solve(solver, options)


# ====================================================================================================
# Transcription
# ====================================================================================================

@dataclasses.dataclass
class _Group:
    """A block of constraint rows (and cost) produced by one kernel at many instances.

    The kernel is fn(v[nv], p[np], c[nc]) -> (rows[nr], cost[1]); instance i reads v = w[widx[i]] and
    the constants c[i]; keep[i, r] says whether its row r is imposed.
    """

    name: str  # e.g. "D1.collocation" (phase.constraint), "initial_state", "phase_duration"
    phase: int | None  # phase index (None: not tied to one phase)
    fn: ca.Function
    widx: np.ndarray  # (n, nv) int, indices into w
    c: np.ndarray  # (n, nc) float
    keep: np.ndarray  # (n, nr) bool
    eq: np.ndarray  # (nr,) bool, equality rows (else <= 0)
    tau: np.ndarray  # (n,) phase fraction of each instance (for diagnostics)
    points: list | None = None  # (n,) global point id of each instance, for point constraints
    has_cost: bool = False

    @property
    def n(self) -> int:
        return self.widx.shape[0]

    # A snapshot keeps the kernel serialized, deserialized on first use: with compiled functions a
    # restored NLP never calls it (it would cost ~6 ms per restore on the default structure).
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["fn"] = state["fn"].serialize() if "fn" in state else state.pop("_fn_serialized")
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        state["_fn_serialized"] = state.pop("fn")
        self.__dict__.update(state)

    def __getattr__(self, name: str):
        if name == "fn" and "_fn_serialized" in self.__dict__:
            self.fn = ca.Function.deserialize(self.__dict__.pop("_fn_serialized"))
            return self.fn
        raise AttributeError(name)

    @property
    def nr(self) -> int:
        return self.eq.size


def _sx(value) -> ca.SX:
    return value if isinstance(value, ca.SX) else ca.SX(ca.DM(value))


def _is_inf(value, sign: float) -> bool:
    """Whether a bound is the number ±inf (a parameter expression never is)."""
    return isinstance(value, (int, float, np.floating)) and value == sign * np.inf


class NLP:
    """The transcribed problem: variables, kernel groups, bounds; solvers built once and reused.

    Attributes:
        nw, ng, np: number of decision variables, constraint rows, parameters.
        key: hash of everything that defines the NLP's functions (kernels, index tables, rows kept).
        build_time_s: seconds spent transcribing.
    """

    def __init__(self, problem: Problem, transcription: Transcription, assembly: str = "kernels",
                 compile: bool | None = None, progress: Callable[[str], None] | None = None):
        t0 = time.perf_counter()
        if not problem.phases:
            raise ProblemError("the problem has no phases")
        if assembly not in ("kernels", "flat"):
            raise ProblemError(f"unknown assembly {assembly!r}; use 'kernels' or 'flat'")
        self.problem, self.transcription, self.assembly = problem, transcription, assembly
        self._progress = progress
        self._compile = compile
        self.p_sym = problem.p
        self.np = self.p_sym.numel()
        self._layout()
        self._groups: list[_Group] = []
        self._build_groups()
        self._dedup_boundary_rows()
        self._index_rows()
        self._bounds_functions()
        self.key = self._content_key()
        self._functions: dict | None = None
        self._solvers: dict = {}
        self.compiled = False
        self.cache_event = "none"
        self.restored = False  # True: from a snapshot (`restore`), not built here
        self.build_time_s = time.perf_counter() - t0
        self.setup_time_s = 0.0

    # --- persistence --------------------------------------------------------------------------------
    # what a snapshot leaves out: the problem's closures and symbols (rebuilt by the caller), this
    # process's solvers and functions, and how this process got them
    _TRANSIENT = ("problem", "p_sym", "_progress", "_compile", "_functions", "_solvers", "compiled", "cache_event",
                  "_bounds_ser", "build_time_s", "setup_time_s", "restored")

    def snapshot(self) -> bytes:
        """The transcription as bytes (layout, kernels, index tables, rows kept, bounds) for `restore`:
        everything the constructor derives from the problem, so a later process skips building it."""
        state = {k: v for k, v in self.__dict__.items() if k not in self._TRANSIENT}
        return pickle.dumps((SNAPSHOT_FORMAT, state), protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, problem: Problem, blob: bytes, compile: bool | None = None,
                progress: Callable[[str], None] | None = None) -> "NLP":
        """The NLP of `problem` from `snapshot()` bytes of an NLP built from a problem of the same
        structure (the caller keys the snapshots by it).

        Raises:
            ValueError: the bytes are not a snapshot of this format, or do not fit `problem`.
        """
        t0 = time.perf_counter()
        try:
            fmt, state = pickle.loads(blob)
        except Exception as e:
            raise ValueError(f"not an NLP snapshot ({type(e).__name__}: {e})") from None
        if fmt != SNAPSHOT_FORMAT:
            raise ValueError(f"NLP snapshot format {fmt!r}, expected {SNAPSHOT_FORMAT!r}")
        self = cls.__new__(cls)
        self.__dict__.update(state)
        per_element = 2 if self.transcription is Transcription.HERMITE_SIMPSON else 1
        fits = (problem.p.numel() == self.np and problem.nx == self.xi[0].shape[0]
                and [ph.elements for ph in problem.phases] == [(n - 1) // per_element for n in self.npts])
        if not fits:
            raise ValueError("the NLP snapshot does not fit the problem (parameters, phases or elements differ)")
        self.problem, self.p_sym = problem, problem.p
        self._progress, self._compile = progress, compile
        self._functions, self._solvers = None, {}
        self.compiled, self.cache_event, self.restored = False, "none", True
        self.build_time_s, self.setup_time_s = time.perf_counter() - t0, 0.0
        return self

    # --- layout -------------------------------------------------------------------------------------
    def _layout(self):
        """Decision-variable indices: switch times, then per phase and point x (new components), u, z.

        A linked phase's first point shares the previous phase's last-point variables for every state
        component the reset leaves unchanged.
        """
        pr = self.problem
        P, nx, nu, nz = len(pr.phases), pr.nx, pr.nu, pr.nz
        hs = self.transcription is Transcription.HERMITE_SIMPSON
        N = P - 1
        if pr.switch_guess is not None and len(pr.switch_guess) != N:
            raise ProblemError(f"switch guess has {len(pr.switch_guess)} times for {N} switches")
        nxt = [0]

        def alloc(k):
            out = np.arange(nxt[0], nxt[0] + k)
            nxt[0] += k
            return out

        self.T_idx = alloc(N)
        # the reset map: which components are the identity (shared), as a function of x_minus
        xs = ca.SX.sym("x_minus", nx)
        self._reset_fns, self._reset_new = [], []
        for j in range(N):
            if pr.linked and pr.reset is not None:
                xp = ca.vec(_sx(pr.reset(j, xs)))
                if xp.numel() != nx:
                    raise ProblemError(f"reset({j}, x) must return {nx} components, got {xp.numel()}")
                same = [ca.is_equal(xp[i], xs[i], 0) for i in range(nx)]
                new = [i for i in range(nx) if not same[i]]
                self._reset_fns.append(ca.Function(f"reset_{j}", [xs, self.p_sym], [xp[new] if new else ca.SX(0, 1)]))
            else:
                new = list(range(nx)) if not pr.linked else []
                self._reset_fns.append(None)
            self._reset_new.append(new)
        self.xi, self.ui, self.zi, self.tau, self.npts = [], [], [], [], []
        self.point_id = []  # per phase: (npts,) global point id (a shared switch knot has one id)
        pid = 0
        for j, ph in enumerate(pr.phases):
            n = ph.elements
            npts = 2 * n + 1 if hs else n + 1
            X = np.empty((nx, npts), int)
            U = np.empty((nu, npts), int)
            Zf = ph.outputs is None
            Z = np.empty((nz, npts), int) if Zf else None
            ids = np.empty(npts, int)
            for k in range(npts):
                if k == 0 and j > 0:
                    X[:, 0] = self.xi[j - 1][:, -1]
                    new = self._reset_new[j - 1]
                    if new:
                        X[new, 0] = alloc(len(new))
                    ids[0] = self.point_id[j - 1][-1] if len(new) < nx else pid
                    if len(new) == nx:
                        pid += 1
                else:
                    X[:, k] = alloc(nx)
                    ids[k] = pid
                    pid += 1
                U[:, k] = alloc(nu)
                if Zf:
                    Z[:, k] = alloc(nz)
            if ph.outputs is not None and any(pr._names[b][0] == "z" for b in ph.bounds):
                raise ProblemError(f"phase {ph.name!r}: its algebraic variables are outputs; bound them "
                                   f"with path constraints instead")
            self.xi.append(X)
            self.ui.append(U)
            self.zi.append(Z)
            if hs:  # knots on the grid, collocation midpoints halfway between
                tau = np.empty(npts)
                tau[0::2], tau[1::2] = ph.grid, 0.5 * (ph.grid[:-1] + ph.grid[1:])
            else:
                tau = ph.grid.copy()
            self.tau.append(tau)
            self.npts.append(npts)
            self.point_id.append(ids)
        self.nw = nxt[0]

    # --- kernels ------------------------------------------------------------------------------------
    def _time_vars(self, j: int) -> list[int]:
        """The switch-time variables phase j reads: its start (j > 0) and its end (before the last)."""
        pr = self.problem
        P = len(pr.phases)
        tv = []
        if j > 0:
            tv.append(j - 1)
        if j < P - 1:
            tv.append(j)
        return tv

    def _phase_times(self, j: int, tsym: ca.SX, tv: list[int]):
        pr = self.problem
        P = len(pr.phases)
        get = {i: tsym[k] for k, i in enumerate(tv)}
        start = get[j - 1] if j > 0 else _sx(pr.t_initial)
        end = get[j] if j < P - 1 else _sx(pr.t_final)
        return start, end

    def _point_block(self, j: int, tag: str):
        """(v segment, x, u, z) symbols of one point of phase j (z derived when the phase has outputs)."""
        pr = self.problem
        ph = pr.phases[j]
        x, u = ca.SX.sym(f"x{tag}", pr.nx), ca.SX.sym(f"u{tag}", pr.nu)
        if ph.outputs is None:
            zf = ca.SX.sym(f"z{tag}", pr.nz)
            z, seg = zf, [x, u, zf]
        else:
            z, seg = ca.vec(_sx(ph.outputs(x, u))), [x, u]
        return seg, x, u, z

    def _point_widx(self, j: int, k: np.ndarray) -> np.ndarray:
        """(len(k), n_point_vars) w indices of points k of phase j, in _point_block order."""
        parts = [self.xi[j][:, k].T, self.ui[j][:, k].T]
        if self.zi[j] is not None:
            parts.append(self.zi[j][:, k].T)
        return np.hstack(parts)

    def _add_group(self, name, phase, fn, widx, c, keep, eq, tau, points=None, has_cost=False):
        widx = np.asarray(widx, int).reshape(len(tau), -1)
        c = np.asarray(c, float).reshape(len(tau), -1)
        eq = np.asarray(eq, bool).ravel()
        keep = np.ones((len(tau), eq.size), bool) if keep is None else np.asarray(keep, bool)
        if eq.size == 0 and not has_cost:
            return
        self._groups.append(_Group(name, phase, fn, widx, c, keep, eq, np.asarray(tau, float), points, has_cost))

    def _build_groups(self):
        pr = self.problem
        P, nx = len(pr.phases), pr.nx
        hs = self.transcription is Transcription.HERMITE_SIMPSON
        p = self.p_sym
        tau_s = ca.SX.sym("tau")
        N = P - 1
        # phase durations: t_{j+1} - t_j >= min_phase_duration
        if N > 0:
            Ts = ca.SX.sym("T", N)
            bt = ca.vertcat(_sx(pr.t_initial), Ts, _sx(pr.t_final))
            rows = _sx(pr.min_phase_duration) - (bt[1:] - bt[:-1])
            fn = ca.Function("phase_duration", [Ts, p, ca.SX(0, 1)], [rows, ca.SX(0)])
            self._add_group("phase_duration", None, fn, self.T_idx[None, :], np.zeros((1, 0)), None,
                            np.zeros(P, bool), [0.0])
        self.f_phase, self.z_phase = [], []
        for j, ph in enumerate(pr.phases):
            n, npts, tau = ph.elements, self.npts[j], self.tau[j]
            # each element's length in tau is a per-instance constant of the element kernels (one kernel
            # serves equal and graded grids); in s it is h_tau / P
            h_tau = np.diff(ph.grid)[:, None]
            h_sym = ca.SX.sym("h_tau")
            h_s = h_sym / P
            tv = self._time_vars(j)
            tsym = ca.SX.sym("t", len(tv))
            t_start, t_end = self._phase_times(j, tsym, tv)
            dur = t_end - t_start
            dtds = P * dur  # paper §3.2: dt/ds = (N+1)(t_{j+1} - t_j)
            tcols = np.broadcast_to(self.T_idx[tv], (npts, len(tv))) if tv else np.zeros((npts, 0), int)
            # numeric helpers for export: z and ẋ at points from (x, u, free z, p)
            seg, x, u, z = self._point_block(j, "")
            F = ca.vec(_sx(ph.dynamics(x, u, z)))
            self.f_phase.append(ca.Function(f"xdot_{j}", [x, u, seg[2] if len(seg) == 3 else ca.SX(0, 1), p], [F]))
            self.z_phase.append(ca.Function(f"z_{j}", [x, u, seg[2] if len(seg) == 3 else ca.SX(0, 1), p], [z]))

            def point_terms(tag):
                seg, x, u, z = self._point_block(j, tag)
                F = ca.vec(_sx(ph.dynamics(x, u, z)))
                L = _sx(ph.cost(x, u, z)) if ph.cost else ca.SX(0)
                return seg, x, u, z, F, L

            # collocation (and cost) per element
            k0 = np.arange(0, npts - 1, 2 if hs else 1)
            if hs:
                sa, xa, _, _, Fa, La = point_terms("k")
                sm, xm, _, _, Fm, Lm = point_terms("m")
                sb, xb, _, _, Fb, Lb = point_terms("k1")
                Ga, Gm, Gb = dtds * Fa, dtds * Fm, dtds * Fb
                rows = ca.vertcat(xm - (xa + xb) / 2 - h_s / 8 * (Ga - Gb), xb - xa - h_s / 6 * (Ga + 4 * Gm + Gb))
                cost = h_s / 6 * dtds * (La + 4 * Lm + Lb)
                v = ca.vertcat(*sa, *sm, *sb, tsym)
                widx = np.hstack([self._point_widx(j, k0), self._point_widx(j, k0 + 1), self._point_widx(j, k0 + 2),
                                  tcols[:n]])
            else:
                sa, xa, _, _, Fa, La = point_terms("k")
                sb, xb, _, _, Fb, Lb = point_terms("k1")
                rows = xb - xa - h_s / 2 * dtds * (Fa + Fb)
                cost = h_s / 2 * dtds * (La + Lb)
                v = ca.vertcat(*sa, *sb, tsym)
                widx = np.hstack([self._point_widx(j, k0), self._point_widx(j, k0 + 1), tcols[:n]])
            fn = ca.Function(f"{ph.name}_collocation_{j}", [v, p, h_sym], [rows, cost])
            self._add_group(f"{ph.name}.collocation", j, fn, widx, h_tau, None, np.ones(rows.numel(), bool),
                            tau[k0], has_cost=ph.cost is not None)
            # Bézier control points of each element's cubic within its tau-independent state bounds
            if hs and ph.state_bounds:
                # A cubic lies within the convex hull of its Bézier control points, so a bound that
                # holds at them holds along the whole element (the exported sub-points included),
                # where two knots on a bound would otherwise let the cubic bulge past it.
                sa, xa, _, _, Fa, _ = point_terms("k")
                sb, xb, _, _, Fb, _ = point_terms("k1")
                P1, P2 = xa + h_s / 3 * dtds * Fa, xb - h_s / 3 * dtds * Fb
                rows = []
                for name, (lo, hi, _interior) in ph.state_bounds.items():
                    i = pr._names[name][1]
                    for b, sign in ((lo, -1.0), (hi, 1.0)):
                        if not callable(b) and not _is_inf(b, sign):
                            rows += [sign * (P1[i] - _sx(b)), sign * (P2[i] - _sx(b))]
                if rows:
                    v = ca.vertcat(*sa, *sb, tsym)
                    fn = ca.Function(f"{ph.name}_bezier_{j}", [v, p, h_sym], [ca.vertcat(*rows), ca.SX(0)])
                    widx = np.hstack([self._point_widx(j, k0), self._point_widx(j, k0 + 2), tcols[:n]])
                    self._add_group(f"{ph.name}.state_bounds@bezier", j, fn, widx, h_tau, None,
                                    np.zeros(len(rows), bool), tau[k0])
            # point constraints: path (at the points it selects), start, end
            seg, x, u, z, F, _ = point_terms("")
            pt = Point(x, u, z, F, tau_s, dur, pr._names)
            v = ca.vertcat(*seg, tsym)
            allk = np.arange(npts)
            for c in ph.path:
                expr = ca.vec(_sx(c.fn(pt)))
                lo, hi = (1, npts - 1) if c.interior else (0, npts)
                k = np.array([k for k in range(lo, hi) if c.when is None or bool(c.when(tau[k:k + 1])[0])], int)
                if k.size == 0 or expr.numel() == 0:
                    continue
                fn = ca.Function(f"{ph.name}_{c.name}_{j}", [v, p, tau_s], [expr, ca.SX(0)])
                self._add_group(f"{ph.name}.{c.name}", j, fn, np.hstack([self._point_widx(j, k), tcols[k]]),
                                tau[k][:, None], None, np.full(expr.numel(), c.kind == "=="), tau[k],
                                points=list(self.point_id[j][k]))
            for cons, k in ((ph.start, 0), (ph.end, npts - 1)):
                for c in cons:
                    expr = ca.vec(_sx(c.fn(pt)))
                    fn = ca.Function(f"{ph.name}_{c.name}_{j}", [v, p, tau_s], [expr, ca.SX(0)])
                    self._add_group(f"{ph.name}.{c.name}", j, fn, np.hstack([self._point_widx(j, [k]), tcols[[k]]]),
                                    [[tau[k]]], None, np.full(expr.numel(), c.kind == "=="), [tau[k]],
                                    points=[self.point_id[j][k]])
            del allk
        # boundary conditions on the first and last state
        xs = ca.SX.sym("x", nx)
        for cons, j, k in ((pr.initial, 0, 0), (pr.final, P - 1, self.npts[-1] - 1)):
            for c in cons:
                expr = ca.vec(_sx(c.fn(Point(xs, None, None, None, float(k > 0), None, pr._names))))
                fn = ca.Function(f"{c.name}", [xs, p, ca.SX(0, 1)], [expr, ca.SX(0)])
                self._add_group(c.name, j, fn, self.xi[j][:, k][None, :], np.zeros((1, 0)), None,
                                np.full(expr.numel(), c.kind == "=="), [self.tau[j][k]],
                                points=[self.point_id[j][k]])
        # reset maps: x_plus (components the reset changes) = reset(x_minus)
        for j, new in enumerate(self._reset_new):
            if not new or not pr.linked:
                continue
            xm, xp = ca.SX.sym("xm", nx), ca.SX.sym("xp", len(new))
            fn = ca.Function(f"link_{j}_{j + 1}", [ca.vertcat(xm, xp), p, ca.SX(0, 1)],
                             [xp - self._reset_fns[j](xm, p), ca.SX(0)])
            widx = np.concatenate([self.xi[j][:, -1], self.xi[j + 1][new, 0]])[None, :]
            self._add_group(f"link_{j}_{j + 1}", j + 1, fn, widx, np.zeros((1, 0)), None, np.ones(len(new), bool),
                            [0.0], points=[self.point_id[j + 1][0]])

    def _dedup_boundary_rows(self):
        """Leave out a point-constraint row where an identical row already holds at that point.

        Rows are compared as expressions of the NLP's own variables and parameters: the point's
        instances of every point constraint are evaluated symbolically, common subexpressions are
        merged, and a row that is the very same expression as an earlier one (an equality, or an
        inequality of the same kind) is dropped. Only points where constraints of different sources
        meet (phase boundaries) are compared.
        """
        by_point: dict[int, list] = {}
        for gi, g in enumerate(self._groups):
            if g.points is None:
                continue
            for i, pid in enumerate(g.points):
                by_point.setdefault(pid, []).append((gi, i))
        w = ca.SX.sym("w", self.nw)
        for pid, insts in by_point.items():
            if len(insts) < 2:
                continue
            exprs, meta = [], []
            for gi, i in insts:
                g = self._groups[gi]
                rows, _ = g.fn(w[g.widx[i].tolist()], self.p_sym, ca.DM(g.c[i].reshape(-1, 1)))
                for r in range(g.nr):
                    if g.keep[i, r]:
                        exprs.append(rows[r])
                        meta.append((gi, i, r, bool(g.eq[r])))
            merged = ca.cse(ca.vertcat(*exprs))
            kept: list[int] = []
            # equalities first, so an inequality identical to an equality row is the one dropped
            order = sorted(range(len(meta)), key=lambda m: (not meta[m][3], m))
            for m in order:
                gi, i, r, eq = meta[m]
                dup = any(ca.is_equal(merged[m], merged[o], 0) and (meta[o][3] or not eq) for o in kept)
                if dup:
                    self._groups[gi].keep[i, r] = False
                else:
                    kept.append(m)

    def _index_rows(self):
        """Global row numbers of every kept (group, instance, row), and lbg/ubg."""
        r0 = 0
        lbg, ubg = [], []
        self._rows = []  # per group: (n, nr) global row or -1
        for g in self._groups:
            pos = -np.ones((g.n, g.nr), int)
            k = int(g.keep.sum())
            pos[g.keep] = np.arange(r0, r0 + k)
            r0 += k
            eqm = np.broadcast_to(g.eq, g.keep.shape)[g.keep]
            lbg.append(np.where(eqm, 0.0, -np.inf))
            ubg.append(np.zeros(k))
            self._rows.append(pos)
        self.ng = r0
        self.lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self.ubg = np.concatenate(ubg) if ubg else np.zeros(0)

    def _bounds_functions(self):
        """lbw(p), ubw(p) and their Jacobians in p; guesses' index tables."""
        pr = self.problem
        lb = [None] * self.nw
        ub = [None] * self.nw
        inf = float("inf")

        def meet(cur, new, hi: bool):
            """Intersect two bounds on one variable (a shared switch knot is bounded by both phases)."""
            if cur is None or _is_inf(cur, 1 if hi else -1):
                return new
            if _is_inf(new, 1 if hi else -1):
                return cur
            if isinstance(cur, (int, float)) and isinstance(new, (int, float)):
                return min(cur, new) if hi else max(cur, new)
            a, b = _sx(cur), _sx(new)
            if ca.is_equal(a, b, 50):
                return cur
            return ca.fmin(a, b) if hi else ca.fmax(a, b)

        for i in self.T_idx:
            lb[i], ub[i] = pr.t_initial, pr.t_final
        for j, ph in enumerate(pr.phases):
            tau = self.tau[j]
            npts = tau.size
            for kind, idx in (("u", self.ui[j]), ("z", self.zi[j])):
                if idx is None:
                    continue
                for name, (lo, hi) in ph.bounds.items():
                    kk, i = pr._names[name]
                    if kk != kind:
                        continue
                    for k in range(npts):
                        lb[idx[i, k]] = meet(lb[idx[i, k]], lo, False)
                        ub[idx[i, k]] = meet(ub[idx[i, k]], hi, True)
            for name, (lo, hi, interior) in ph.state_bounds.items():
                i = pr._names[name][1]
                ks = np.arange(1, npts - 1) if interior else np.arange(npts)
                for b, hi_side in ((lo, False), (hi, True)):
                    if callable(b):
                        vals = b(tau[ks])
                        vals = [vals[q] for q in range(len(ks))] if isinstance(vals, (ca.SX, ca.DM)) else \
                            [float(v) for v in np.broadcast_to(np.asarray(vals, float), ks.shape)]
                        vals = [float(v) if isinstance(v, ca.DM) else v for v in vals]
                    else:
                        vals = [b] * len(ks)
                    for k, val in zip(ks, vals):
                        wi = self.xi[j][i, k]
                        if hi_side:
                            ub[wi] = meet(ub[wi], val, True)
                        else:
                            lb[wi] = meet(lb[wi], val, False)
        def split(vals, missing):
            """(the numbers, missing as ±inf and 0 where an expression goes; the expressions' indices; the
            expressions as one SX column)."""
            num = np.array([missing if v is None else (float(v) if isinstance(v, (int, float)) else 0.0) for v in vals])
            idx = np.array([i for i, v in enumerate(vals) if v is not None and not isinstance(v, (int, float))], int)
            return num, idx, (ca.vertcat(*[_sx(vals[i]) for i in idx]) if idx.size else ca.SX(0, 1))

        # Most bounds are numbers: only the few that read the parameters are a function of them, so a
        # snapshot restores in a millisecond (a function of every bound took ~13 ms to deserialize)
        (self._lb_num, self._lb_idx, lbe), (self._ub_num, self._ub_idx, ube) = split(lb, -inf), split(ub, inf)
        p = self.p_sym
        self._bounds_fn = ca.Function("bounds", [p], [lbe, ube])
        self._bounds_jac_fn = ca.Function("bounds_jac", [p], [ca.jacobian(lbe, p), ca.jacobian(ube, p)])
        self._bounds_ser = self._bounds_fn.serialize()

    def _content_key(self) -> str:
        """Hash of everything that defines the NLP's functions: kernels, index tables, rows kept."""
        h = hashlib.sha256()
        h.update(f"{self.transcription.value}|nw={self.nw}|np={self.np}|ng={self.ng}".encode())
        for g in self._groups:
            h.update(g.name.encode())
            h.update(g.fn.serialize().encode())
            for a in (g.widx, g.c, g.keep, g.eq):
                h.update(np.ascontiguousarray(a).tobytes())
        h.update(self._bounds_ser.encode())
        for a in (self._lb_num, self._lb_idx, self._ub_num, self._ub_idx):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:32]

    # --- numeric problem data -----------------------------------------------------------------------
    def parameter_vector(self, p: Sequence[float] | None = None) -> np.ndarray:
        return self.problem.parameter_values if p is None else np.asarray(p, float).ravel()

    def bounds(self, p: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lbw, ubw) at parameter values p (default: the problem's)."""
        lp, up = self._bounds_fn(self.parameter_vector(p))
        lb, ub = self._lb_num.copy(), self._ub_num.copy()
        lb[self._lb_idx], ub[self._ub_idx] = np.asarray(lp).ravel(), np.asarray(up).ravel()
        return lb, ub

    @property
    def lbw(self) -> np.ndarray:
        return self.bounds()[0]

    @property
    def ubw(self) -> np.ndarray:
        return self.bounds()[1]

    def initial_guess(self, phase_guesses: Sequence[Callable] | None = None,
                      switch_guess: Sequence[float] | None = None, p: Sequence[float] | None = None) -> np.ndarray:
        """The decision vector of a guess: per-phase functions of tau (default: the phases' own guesses)
        and switch times (default: the problem's guess, else equal phases). At a shared switch knot the
        earlier phase's guess of the state is used."""
        pr = self.problem
        P = len(pr.phases)
        w0 = np.zeros(self.nw)
        sg = switch_guess if switch_guess is not None else pr.switch_guess
        t0, tf = pr.t_initial, pr.value(pr.t_final) if p is None else self._value_at(pr.t_final, p)
        w0[self.T_idx] = np.asarray(sg, float) if sg is not None else t0 + (tf - t0) * np.arange(1, P) / P
        for j, ph in enumerate(pr.phases):
            fn = phase_guesses[j] if phase_guesses is not None else ph.guess
            tau = self.tau[j]
            if fn is None:
                xg, ug, zg = np.zeros((tau.size, pr.nx)), np.zeros((tau.size, pr.nu)), np.zeros((tau.size, pr.nz))
            else:
                xg, ug, zg = fn(tau)
            xg = np.asarray(xg, float).reshape(tau.size, pr.nx)
            ug = np.asarray(ug, float).reshape(tau.size, pr.nu)
            zg = np.asarray(zg, float).reshape(tau.size, pr.nz)
            X = self.xi[j]
            start = 0
            if j > 0:  # the shared components keep the previous phase's guess
                new = self._reset_new[j - 1]
                w0[X[new, 0]] = xg[0, new]
                start = 1
            w0[X[:, start:].T.ravel()] = xg[start:].ravel()
            w0[self.ui[j].T.ravel()] = ug.ravel()
            if self.zi[j] is not None:
                w0[self.zi[j].T.ravel()] = zg.ravel()
        return w0

    @property
    def w0(self) -> np.ndarray:
        return self.initial_guess()

    def _value_at(self, expr, p) -> float:
        if isinstance(expr, (int, float, np.floating)):
            return float(expr)
        return float(ca.Function("v", [self.p_sym], [_sx(expr)])(np.asarray(p, float)))

    # --- assembled functions ------------------------------------------------------------------------
    def _assemble(self) -> dict:
        """The NLP's functions assembled from the kernels (MX graphs over mapped SX kernels).

        Returns {"nlp": (x, p) -> (f, g), "grad_f", "jac_g", "hess_l" (IPOPT's signatures),
        "adj1_nlp": its reverse derivative (gives lam_p, hence the sensitivities)}.
        """
        w, p = ca.MX.sym("x", self.nw), ca.MX.sym("p", self.np)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.ng)
        lam_ext = ca.vertcat(lam_g, ca.DM([0.0]))  # index ng reads a zero (rows left out)
        g_parts, f_terms = [], []
        J_rows, J_cols, J_src, J_parts = [], [], [], []
        H_rows, H_cols, H_src, H_w, H_parts = [], [], [], [], []
        G_rows, G_src, G_parts = [], [], []
        A_rows, A_src, A_parts, Ap_parts = [], [], [], []
        offs = {"J": 0, "H": 0, "G": 0, "A": 0}
        for gi, (g, pos) in enumerate(zip(self._groups, self._rows)):
            n, nv = g.widx.shape
            V = ca.reshape(w[g.widx.ravel().tolist()], nv, n) if nv else ca.MX(0, n)
            C = ca.DM(g.c.T) if g.c.shape[1] else ca.DM(0, n)
            vs, cs = ca.SX.sym("v", nv), ca.SX.sym("c", g.c.shape[1])
            rows, cost = g.fn(vs, self.p_sym, cs)
            lam, sig = ca.SX.sym("lam", g.nr), ca.SX.sym("sigma")
            lag = sig * cost + ca.dot(lam, rows)
            R, L = g.fn.map(n)(V, p, C)
            flat_pos = pos.ravel()  # instance-major (n, nr)
            keep = flat_pos >= 0
            if keep.any():
                Rv = ca.vec(R)  # column-major (nr, n): entry i*nr + r
                g_parts.append(Rv[np.flatnonzero(keep).tolist()])
            if g.has_cost:
                f_terms.append(ca.sum2(L))
            Lam = ca.reshape(lam_ext[np.where(keep, flat_pos, self.ng).tolist()], g.nr, n)
            # Jacobian of the rows
            Jl = ca.jacobian(rows, vs)
            sp = Jl.sparsity()
            if sp.nnz():
                jf = ca.Function(f"k{gi}_jac", [vs, self.p_sym, cs], [ca.vertcat(*Jl.nonzeros())])
                Jm = jf.map(n)(V, p, C)
                rr, cc = np.array(sp.get_triplet())
                for i in range(n):
                    gr = pos[i, rr]
                    ok = gr >= 0
                    J_rows.append(gr[ok])
                    J_cols.append(g.widx[i, cc[ok]])
                    J_src.append(offs["J"] + i * sp.nnz() + np.flatnonzero(ok))
                offs["J"] += n * sp.nnz()
                J_parts.append(ca.vec(Jm))
            # Hessian of the Lagrangian (lower triangle of the kernel's)
            Hl = ca.tril(ca.hessian(lag, vs)[0])
            sp = Hl.sparsity()
            if sp.nnz():
                hf = ca.Function(f"k{gi}_hess", [vs, self.p_sym, cs, lam, sig], [ca.vertcat(*Hl.nonzeros())])
                Hm = hf.map(n)(V, p, C, Lam, lam_f)
                rr, cc = np.array(sp.get_triplet())
                for i in range(n):
                    ga, gb = g.widx[i, rr], g.widx[i, cc]
                    H_rows.append(np.minimum(ga, gb))
                    H_cols.append(np.maximum(ga, gb))
                    H_w.append(np.where((rr != cc) & (ga == gb), 2.0, 1.0))
                    H_src.append(offs["H"] + i * sp.nnz() + np.arange(sp.nnz()))
                offs["H"] += n * sp.nnz()
                H_parts.append(ca.vec(Hm))
            # gradient of the cost
            if g.has_cost:
                Gl = ca.gradient(cost, vs)
                sp = Gl.sparsity()
                gf = ca.Function(f"k{gi}_grad", [vs, self.p_sym, cs], [ca.vertcat(*Gl.nonzeros())])
                Gm = gf.map(n)(V, p, C)
                rr = np.array(sp.get_triplet()[0])
                for i in range(n):
                    G_rows.append(g.widx[i, rr])
                    G_src.append(offs["G"] + i * sp.nnz() + np.arange(sp.nnz()))
                offs["G"] += n * sp.nnz()
                G_parts.append(ca.vec(Gm))
            # reverse derivative of the Lagrangian: in w (scattered) and in p (summed)
            gw, gp = ca.gradient(lag, vs), ca.gradient(lag, self.p_sym)
            sp = gw.sparsity()
            af = ca.Function(f"k{gi}_adj", [vs, self.p_sym, cs, lam, sig], [ca.vertcat(*gw.nonzeros()) if sp.nnz() else ca.SX(0, 1), gp])
            Aw, Ap = af.map(n)(V, p, C, Lam, lam_f)
            if sp.nnz():
                rr = np.array(sp.get_triplet()[0])
                for i in range(n):
                    A_rows.append(g.widx[i, rr])
                    A_src.append(offs["A"] + i * sp.nnz() + np.arange(sp.nnz()))
                offs["A"] += n * sp.nnz()
                A_parts.append(ca.vec(Aw))
            Ap_parts.append(ca.sum2(Ap))

        def scatter(rows, cols, src, weights, parts, nrow, ncol, total):
            """Sum contributions into a sparse matrix: a constant 0/1 (or weighted) matrix times them."""
            rows, cols, src = (np.concatenate(a) if a else np.zeros(0, int) for a in (rows, cols, src))
            wts = np.concatenate(weights) if weights else np.ones(src.size)
            if rows.size == 0:
                return ca.MX(nrow, ncol)
            key = cols.astype(np.int64) * nrow + rows
            uniq, inv = np.unique(key, return_inverse=True)  # sorted by column, then row: CCS order
            sp = ca.Sparsity.triplet(nrow, ncol, (uniq % nrow).tolist(), (uniq // nrow).tolist())
            A = ca.DM(ca.Sparsity.triplet(uniq.size, total, inv.tolist(), src.tolist()), wts.tolist())
            return ca.MX(sp, ca.mtimes(A, ca.vertcat(*parts)))

        f = ca.sum1(ca.vertcat(*f_terms)) if f_terms else ca.MX(0)
        g = ca.vertcat(*g_parts) if g_parts else ca.MX(0, 1)
        J = scatter(J_rows, J_cols, J_src, None, J_parts, self.ng, self.nw, offs["J"])
        H = scatter(H_rows, H_cols, H_src, H_w, H_parts, self.nw, self.nw, offs["H"])
        G = ca.densify(scatter(G_rows, [np.zeros_like(r) for r in G_rows], G_src, None, G_parts, self.nw, 1, offs["G"]))
        adj_x = ca.densify(scatter(A_rows, [np.zeros_like(r) for r in A_rows], A_src, None, A_parts, self.nw, 1,
                                   offs["A"]))
        adj_p = ca.densify(ca.sum2(ca.horzcat(*Ap_parts))) if Ap_parts else ca.MX(self.np, 1)
        out_f, out_g = ca.MX.sym("out_f"), ca.MX.sym("out_g", self.ng)
        name = "gg_nlp"
        return {
            name: ca.Function(name, [w, p], [f, g], ["x", "p"], ["f", "g"]),
            "gg_grad_f": ca.Function("gg_grad_f", [w, p], [f, G], ["x", "p"], ["f", "grad_f_x"]),
            "gg_jac_g": ca.Function("gg_jac_g", [w, p], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "gg_hess_l": ca.Function("gg_hess_l", [w, p, lam_f, lam_g], [H],
                                     ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
            # the reverse derivative CasADi looks for beside an external "gg_nlp" (adj1_<name>)
            "adj1_" + name: ca.Function("adj1_" + name, [w, p, out_f, out_g, lam_f, lam_g], [adj_x, adj_p],
                                        ["x", "p", "out_f", "out_g", "adj_f", "adj_g"], ["adj_x", "adj_p"]),
        }

    def flat_functions(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """(w, p, f, g) as one flat SX graph: every kernel instance inlined (the reference assembly)."""
        w, p = ca.SX.sym("w", self.nw), self.p_sym
        fs, gs = [], []
        for g in self._groups:
            n, nv = g.widx.shape
            V = ca.reshape(w[g.widx.ravel().tolist()], nv, n) if nv else ca.SX(0, n)
            C = ca.DM(g.c.T) if g.c.shape[1] else ca.DM(0, n)
            R, L = g.fn.map(n)(V, p, C)
            keep = self._rows[self._groups.index(g)].ravel() >= 0
            if keep.any():
                gs.append(ca.vec(R)[np.flatnonzero(keep).tolist()])
            if g.has_cost:
                fs.append(ca.sum2(L))
        f = ca.sum1(ca.vertcat(*fs)) if fs else ca.SX(0)
        return w, p, f, (ca.vertcat(*gs) if gs else ca.SX(0, 1))

    def functions(self) -> dict:
        """The assembled functions, compiled and cached on disk where possible (see planner.cache)."""
        if self._functions is not None:
            return self._functions
        from graspgait.planner import cache

        t0 = time.perf_counter()
        fns = None
        if cache.compile_enabled(self._compile) and (self._compile or self.nw >= COMPILE_MIN_VARIABLES):
            fns, self.cache_event = cache.load_or_compile(self.key, self._assemble, self._progress,
                                                          describe=self.describe())
            self.compiled = fns is not None
        if fns is None:
            fns = self._assemble()
        self._functions = fns
        self.setup_time_s += time.perf_counter() - t0
        return fns

    def describe(self) -> dict:
        """A readable summary of the NLP's structure (for the cache's index)."""
        pr = self.problem
        return {"transcription": self.transcription.value, "phases": [ph.name for ph in pr.phases],
                "elements_per_phase": [ph.elements for ph in pr.phases], "n_variables": self.nw,
                "n_constraints": self.ng, "n_parameters": self.np, "parameters": list(pr.parameter_names)}

    # --- solvers ------------------------------------------------------------------------------------
    def ipopt_options(self, options: dict | None = None) -> dict:
        return ipopt_settings(options)

    def ipopt_solver(self, options: dict | None = None) -> ca.Function:
        """IPOPT on this NLP, built once per option set and reused for every parameter value."""
        opts = self.ipopt_options(options)
        key = repr(sorted(opts.items()))
        if key in self._solvers:
            return self._solvers[key]
        t0 = time.perf_counter()
        if self.assembly == "flat":
            w, p, f, g = self.flat_functions()
            S = ca.nlpsol("ocp", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
        else:
            fns = self.functions()
            S = ca.nlpsol("ocp", "ipopt", fns["gg_nlp"], {**opts, "grad_f": fns["gg_grad_f"],
                                                          "jac_g": fns["gg_jac_g"], "hess_lag": fns["gg_hess_l"]})
        self.setup_time_s += time.perf_counter() - t0
        self._solvers[key] = S
        return S

    def solve(self, solver: str = "ipopt", options: dict | None = None, w0: np.ndarray | None = None,
              p: Sequence[float] | None = None) -> OCPResult:
        """Solve from the built-in guess (or `w0`) at parameter values `p` (default: the problem's);
        return the result (the last iterate on failure)."""
        pv = self.parameter_vector(p)
        w0 = self.initial_guess(p=pv) if w0 is None else np.asarray(w0, float)
        lbw, ubw = self.bounds(pv)
        setup0 = self.setup_time_s
        t0 = time.perf_counter()
        lam_g = lam_x = lam_p = None
        if solver == "ipopt":
            S = self.ipopt_solver(options)
            t1 = time.perf_counter()
            with solver_interrupts():  # Ctrl-C stops the solve instead of failing it
                sol = S(x0=w0, p=pv, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg)
            solve_s = time.perf_counter() - t1
            st = S.stats()
            w = np.asarray(sol["x"]).ravel()
            g = np.asarray(sol["g"]).ravel()
            f = float(sol["f"])
            lam_g, lam_x = np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel()
            if self.assembly == "kernels":
                # the parameters' multipliers from the kernels' own reverse derivative (compiled or not:
                # the same arithmetic, so every path gives the same sensitivities to the last bit)
                adj_p = self.functions()["adj1_gg_nlp"](w, pv, f, g, 1.0, lam_g)[1]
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
            wsym, psym, fexpr, gexpr = self.flat_functions()
            ineq = self.lbg != self.ubg
            eq_rows, in_rows = np.flatnonzero(~ineq).tolist(), np.flatnonzero(ineq).tolist()
            slack = ca.SX.sym("s", len(in_rows))
            g_all = ca.Function("g_all", [wsym, psym], [gexpr])
            s0 = np.clip(np.asarray(g_all(w0, pv)).ravel()[in_rows], self.lbg[in_rows], self.ubg[in_rows])
            g2 = ca.vertcat(gexpr[eq_rows] - self.lbg[eq_rows], gexpr[in_rows] - slack)
            S = AugLagSolver({"x": ca.vertcat(wsym, slack), "p": psym, "f": fexpr, "g": g2}, dict(options or {}))
            self.setup_time_s += time.perf_counter() - t0
            with solver_interrupts():
                r = S.solve(np.concatenate([w0, s0]), np.concatenate([lbw, self.lbg[in_rows]]),
                            np.concatenate([ubw, self.ubg[in_rows]]), np.zeros(g2.numel()), np.zeros(g2.numel()),
                            p=pv)
            n = self.nw
            w, f, solve_s = r.x[:n], r.f, r.solve_time_s
            g = np.asarray(g_all(w, pv)).ravel()
            status = {"solved": Status.SOLVED, "max_iterations": Status.MAX_ITERATIONS}.get(r.status, Status.FAILED)
            message = f"augmented Lagrangian: {r.message}"
            iters = r.outer_iterations
            extra = {"newton_iterations": r.newton_iterations}
        else:
            raise ProblemError(f"unknown solver {solver!r}; use 'ipopt' or 'auglag'")
        viol, worst = self.violations(w, g, pv)
        if status is Status.SOLVED and viol > SOLVED_VIOLATION_TOL:
            status = Status.FAILED
            message += f"; {self.describe_violation(worst)}"
        elif status is not Status.SOLVED and worst:
            message += f"; worst {self.describe_violation(worst)}"
        sens = {}
        if status is Status.SOLVED and lam_p is not None:
            sens = self.sensitivity(lam_p, lam_x, pv)
        stats = {"name": solver, "status": status.value, "message": message, "iterations": iters,
                 "solve_time_s": solve_s, "setup_time_s": self.setup_time_s - setup0, "build_time_s": self.build_time_s,
                 "transcription": self.transcription.value,
                 "elements_per_phase": [ph.elements for ph in self.problem.phases],
                 "n_variables": int(self.nw), "n_constraints": int(self.ng),
                 "max_constraint_violation": viol, "assembly": self.assembly,
                 "compiled": bool(self.compiled), "kernel_cache": self.cache_event, "nlp_restored": self.restored,
                 **extra}
        return self.result(w, f, viol, status, message, stats, pv=pv, sensitivity=sens, worst=worst)

    # --- sensitivities and diagnostics --------------------------------------------------------------
    def sensitivity(self, lam_p: np.ndarray, lam_x: np.ndarray, p: np.ndarray) -> dict:
        """d(cost)/d(parameter) at a solution: −lam_p (CasADi's multiplier of the parameters: the
        parameters' share through the objective and constraint rows) plus their share through the
        active variable bounds (d cost/d bound = −lam_x on the active side)."""
        d = -np.asarray(lam_p, float).copy()
        # lam_x > 0: the upper bound is active, < 0: the lower; d bound/d p is sparse (few bounds read p)
        for m, side, idx in zip(self._bounds_jac_fn(p), (lam_x < 0, lam_x > 0), (self._lb_idx, self._ub_idx)):
            m = ca.DM(m)
            rows, cols = (np.asarray(v, int) for v in m.sparsity().get_triplet())
            rows = idx[rows]  # the parameter-dependent bounds' variables
            vals = np.asarray(m.nonzeros(), float)
            on = side[rows]
            np.add.at(d, cols[on], -vals[on] * lam_x[rows[on]])
        return {name: float(v) for name, v in zip(self.problem.parameter_names, d)}

    def violations(self, w: np.ndarray, g: np.ndarray, p: np.ndarray | None = None) -> tuple[float, dict]:
        """(largest violation of a row or variable bound at (w, g = g(w)), where it is) in SI units.

        Where: {"constraint": name, "phase": phase name, "phase_index", "time_s", "violation"}.
        """
        lbw, ubw = self.bounds(p)
        vg = np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)
        vw = np.maximum(lbw - w, 0) + np.maximum(w - ubw, 0)
        best_g = float(vg.max()) if vg.size else 0.0
        best_w = float(vw.max()) if vw.size else 0.0
        v = max(best_g, best_w)
        if not v > 0:
            return 0.0, {}
        if best_g >= best_w:
            gi, i, r = self._row_origin(int(np.argmax(vg)))
            grp = self._groups[gi]
            name, j, tau = grp.name + (f"[{r}]" if grp.nr > 1 else ""), grp.phase, float(grp.tau[i])
        else:
            name, j, tau = self._variable_origin(int(np.argmax(vw)))
        if j is None:
            j, tau = 0, 0.0
        bt = self._boundary_times(w, p)
        t = float(bt[j] + tau * (bt[j + 1] - bt[j]))
        return v, {"constraint": name, "phase": self.problem.phases[j].name, "phase_index": int(j),
                   "time_s": t, "violation": v}

    @staticmethod
    def describe_violation(worst: dict) -> str:
        if not worst:
            return "no constraint violated"
        return (f"constraint {worst['constraint']} violated by {worst['violation']:.2e} at t = "
                f"{worst['time_s']:.4g} s (phase {worst['phase_index']}, {worst['phase']})")

    def max_violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """Largest violation of a constraint or variable bound at (w, g = g(w)), in the problem's units."""
        return self.violations(w, g)[0]

    def _row_origin(self, row: int) -> tuple[int, int, int]:
        for gi, pos in enumerate(self._rows):
            hit = np.argwhere(pos == row)
            if hit.size:
                return gi, int(hit[0, 0]), int(hit[0, 1])
        raise IndexError(row)

    def _variable_origin(self, wi: int) -> tuple[str, int | None, float]:
        pr = self.problem
        if wi in self.T_idx:
            k = int(np.flatnonzero(self.T_idx == wi)[0])
            return f"switch_time[{k}]", k, 1.0
        for j in range(len(pr.phases)):
            for kind, idx, names in (("x", self.xi[j], pr.state_names), ("u", self.ui[j], pr.input_names),
                                     ("z", self.zi[j], pr.algebraic_names)):
                if idx is None:
                    continue
                hit = np.argwhere(idx == wi)
                if hit.size:
                    i, k = int(hit[0, 0]), int(hit[0, 1])
                    return f"{pr.phases[j].name}.{names[i]} bound", j, float(self.tau[j][k])
        raise IndexError(wi)

    def _boundary_times(self, w: np.ndarray, p) -> np.ndarray:
        pr = self.problem
        tf = self._value_at(pr.t_final, self.parameter_vector(p))
        return np.concatenate([[pr.t_initial], w[self.T_idx], [tf]])

    # --- results ------------------------------------------------------------------------------------
    def point_values(self, w: np.ndarray, p: Sequence[float] | None = None) -> list[np.ndarray]:
        """Per phase (npts, nx + nu + nz) values at the transcription's points."""
        pv = self.parameter_vector(p)
        out = []
        for j in range(len(self.problem.phases)):
            X, U = w[self.xi[j]], w[self.ui[j]]
            Zf = w[self.zi[j]] if self.zi[j] is not None else np.zeros((0, X.shape[1]))
            Z = np.asarray(self.z_phase[j].map(X.shape[1])(X, U, Zf, pv))
            out.append(np.vstack([X, U, Z]).T)
        return out

    def result(self, w, f, viol, status, message, stats, refine: int | None = None, pv=None,
               sensitivity: dict | None = None, worst: dict | None = None) -> OCPResult:
        """Unpack a decision vector into an OCPResult.

        Hermite–Simpson points are exported `refine` per element (default HS_EXPORT_REFINE): states from
        each element's cubic, inputs and algebraic variables from its quadratic, so that piecewise-linear
        interpolation between exported points reproduces the transcription's inputs closely. Trapezoid
        points are the knots (its inputs are piecewise linear already). The first and last point of a
        phase carry exactly its switch times, and times never decrease.
        """
        pv = self.parameter_vector(pv)
        w = np.asarray(w, float)
        T = w[self.T_idx].copy()
        p = self.problem
        nx, nu = p.nx, p.nu
        hs = self.transcription is Transcription.HERMITE_SIMPSON
        refine = (HS_EXPORT_REFINE if hs else 1) if refine is None else refine
        bt = self._boundary_times(w, pv)
        ts, ss, ph_idx, rows = [], [], [], []
        P = len(self.problem.phases)
        for j, val in enumerate(self.point_values(w, pv)):
            tau = self.tau[j]
            if hs and refine != 2:
                val, tau = self._refine_hs(j, val, bt[j + 1] - bt[j], refine, pv)
            t = np.minimum(bt[j] + tau * (bt[j + 1] - bt[j]), bt[j + 1])
            t[0], t[-1] = bt[j], bt[j + 1]  # the two rows of a switch carry exactly the switch time
            ts.append(t)
            ss.append(j / P + tau / P)
            ph_idx.append(np.full(tau.size, j))
            rows.append(val)
        allv = np.vstack(rows)
        return OCPResult(status=status, message=message, t=np.concatenate(ts), s=np.concatenate(ss),
                         phase=np.concatenate(ph_idx), x=allv[:, :nx], u=allv[:, nx:nx + nu], z=allv[:, nx + nu:],
                         switch_times=T, cost=float(f), max_violation=viol, stats=stats, state_names=p.state_names,
                         input_names=p.input_names, algebraic_names=p.algebraic_names,
                         sensitivity=dict(sensitivity or {}), worst=dict(worst or {}))

    def _refine_hs(self, j: int, val: np.ndarray, duration: float, refine: int, pv: np.ndarray):
        """Resample one Hermite–Simpson phase at `refine` equal sub-intervals of each element."""
        p = self.problem
        nx, nu = p.nx, p.nu
        n = p.phases[j].elements
        X, U, Z = val[:, :nx], val[:, nx:nx + nu], val[:, nx + nu:]
        Zf = Z if self.zi[j] is not None else np.zeros((X.shape[0], 0))
        Xd = np.asarray(self.f_phase[j].map(X.shape[0])(X.T, U.T, Zf.T, pv)).T * duration  # dx/dτ
        k, m, k1 = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2), np.arange(2, 2 * n + 1, 2)
        sig = np.arange(refine) / refine  # fraction within an element, excluding its end
        grid = p.phases[j].grid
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
