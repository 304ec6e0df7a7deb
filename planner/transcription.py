"""Transcription: a multi-phase `Problem` as a nonlinear program (paper §2, eqs. 7–10, in s-time §3.2).

The problem is transcribed on elements in s (equal by default; a phase may give its own grid, e.g. short
elements where constraints act over a short window), either with the paper's finite elements (piecewise-
linear shape functions, the dynamics integrated over each element: the trapezoid rule) or with
Hermite–Simpson collocation (cubic states, quadratic inputs; the default, far more accurate per element).

Constraints hold because of their values: phases that are linked share the decision variables of the
switch knot (every state component the reset map leaves unchanged), variable bounds meeting at a shared
point are intersected, and a constraint row is left out only where an identical row (the same
expression of the same variables and parameters) is already imposed at that point.

Every constraint block and the cost are small CasADi kernels — one per phase and constraint, evaluated
per point or per element — each differentiated once; the NLP's functions, their Jacobian and the
Hessian of the Lagrangian are assembled from the kernels through constant index tables. Problem
constants declared with `Problem.parameter` are NLP parameters, so one transcription and one solver
serve every problem of the same structure; the assembled functions can be compiled to C and cached on
disk (`graspgait.planner.cache`). `assembly="flat"` builds the same NLP as one flat expression graph
differentiated by CasADi (the reference the kernel assembly is tested against). Solving is
`graspgait.planner.solvers`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import time
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from graspgait.planner.interp import hermite_basis
from graspgait.planner.problem import FreeTime, OCPResult, Point, Problem, ProblemError
from graspgait.planner.status import Status, Transcription

log = logging.getLogger(__name__)

HS_EXPORT_REFINE = 8
"""Hermite–Simpson elements are exported (and their state bounds checked) at this many equal
sub-intervals: piecewise-linear u through them reproduces the quadratic inputs closely."""

COMPILE_MIN_VARIABLES = 1000
"""An NLP smaller than this solves in tens of milliseconds uncompiled: it is compiled only when asked."""

@dataclasses.dataclass
class _Group:
    """A block of constraint rows (and cost) produced by one kernel at many instances.

    The kernel is fn(v[nv], p[np], c[nc]) -> (rows[nr], cost[1]); instance i reads v = w[widx[i]] and
    the constants c[i]; keep[i, r] says whether its row r is imposed.
    """

    name: str  # e.g. "D1.collocation" (phase.constraint), "initial_state", "phase_duration"
    phase: int | None  # phase index (None: not tied to one phase)
    fn: ca.Function | None  # None in an NLP restored from a snapshot until a kernel is needed (`NLP._kernels`)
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

    @property
    def nr(self) -> int:
        return self.eq.size


class StaleTablesError(ValueError):
    """Tables restored from a snapshot that the problem's own kernels do not reproduce."""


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

    @classmethod
    def from_tables(cls, problem: Problem, transcription: Transcription, key: str, groups: Sequence[dict],
                    compile: bool | None = None, progress: Callable[[str], None] | None = None) -> "NLP":
        """The NLP of `problem` from the tables a transcription of its structure derived (a snapshot,
        `graspgait.planner.snapshot`): per group its name, phase, cost flag and arrays (widx, c, keep,
        eq, tau, points), and the content key. The layout, the bounds and the export helpers are built
        from the problem again (milliseconds); the kernels only when something needs them (`_kernels`:
        with compiled functions, never), and then they must give the same tables and key.

        Raises:
            ValueError: the tables do not fit the problem (variables, rows, shapes).
        """
        t0 = time.perf_counter()
        nlp = cls.__new__(cls)
        nlp.problem, nlp.transcription, nlp.assembly = problem, transcription, "kernels"
        nlp._progress, nlp._compile = progress, compile
        nlp.p_sym = problem.p
        nlp.np = nlp.p_sym.numel()
        nlp._layout()
        nlp.f_phase, nlp.z_phase = [], []
        for j in range(len(problem.phases)):
            nlp._phase_functions(j)
        nlp._groups = []
        for d in groups:
            widx, c, keep, eq, tau = (d[k] for k in ("widx", "c", "keep", "eq", "tau"))
            n = widx.shape[0]
            points = None if d["points"] is None else [int(v) for v in d["points"]]
            shapes_ok = (widx.ndim == 2 and c.ndim == 2 and keep.ndim == 2 and eq.ndim == 1 and tau.ndim == 1
                         and c.shape[0] == n and keep.shape == (n, eq.size) and tau.size == n
                         and (points is None or len(points) == n)
                         and (d["phase"] is None or 0 <= d["phase"] < len(problem.phases)))
            if not shapes_ok or (widx.size and not (0 <= widx.min() and widx.max() < nlp.nw)):
                raise ValueError(f"the NLP snapshot's group {d['name']!r} does not fit the problem")
            nlp._groups.append(_Group(d["name"], d["phase"], None, widx, c, keep, eq, tau, points, d["has_cost"]))
        nlp._index_rows()
        nlp._bounds_functions()
        nlp.key = key
        nlp._functions, nlp._solvers = None, {}
        nlp.compiled, nlp.cache_event, nlp.restored = False, "none", True
        nlp.build_time_s, nlp.setup_time_s = time.perf_counter() - t0, 0.0
        return nlp

    def _kernels(self) -> None:
        """Give every group its kernel (an NLP restored from tables has none until one is needed): the
        problem's kernels are built again, and must give the restored tables and content key.

        Raises:
            StaleTablesError: they do not (the NLP is then transcribed again by `functions`).
        """
        if all(g.fn is not None for g in self._groups):
            return
        scratch = NLP.__new__(NLP)
        scratch.problem, scratch.transcription, scratch.assembly = self.problem, self.transcription, self.assembly
        scratch.p_sym, scratch.np = self.p_sym, self.np
        scratch._layout()
        scratch._groups = []
        scratch._build_groups()
        if len(scratch._groups) != len(self._groups):
            raise StaleTablesError(f"{len(self._groups)} groups restored, the problem gives {len(scratch._groups)}")
        for g, s in zip(self._groups, scratch._groups):
            same = (g.name == s.name and g.phase == s.phase and g.has_cost == s.has_cost and g.points == s.points
                    and all(np.array_equal(getattr(g, a), getattr(s, a)) for a in ("widx", "c", "eq", "tau")))
            if not same or g.keep.shape != s.keep.shape:
                raise StaleTablesError(f"group {g.name!r} differs from the problem's")
        fns = [s.fn for s in scratch._groups]
        for g, fn in zip(self._groups, fns):
            g.fn = fn
        key = self._content_key()
        if key != self.key:
            for g in self._groups:
                g.fn = None
            raise StaleTablesError("its content key differs from the problem's")

    def _transcribe_again(self, why: str) -> None:
        """Replace restored tables that do not fit the problem by a transcription of it (one warning)."""
        log.warning("transcription snapshot does not match its problem (%s); transcribing again", why)
        fresh = NLP(self.problem, self.transcription, self.assembly, self._compile, self._progress)
        keep = {"_solvers": {}, "_functions": None}
        self.__dict__.update({**fresh.__dict__, **keep})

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
        # a free final time is one more time variable, after the switch times
        self.Tf_idx = alloc(1) if pr.free_final_time else np.zeros(0, int)
        self.time_idx = np.concatenate([self.T_idx, self.Tf_idx])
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
        self.tau_a, self.tau_b = [], []  # per phase: a parametric grid's points, tau = a + b·g(p) (else None)
        self._grid_g_fns = []  # per phase: its g(p) as a Function (else None)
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
            def points(grid):  # knots on the grid, Hermite–Simpson's collocation midpoints halfway between
                if not hs:
                    return np.array(grid, float)
                out = np.empty(npts)
                out[0::2], out[1::2] = grid, 0.5 * (grid[:-1] + grid[1:])
                return out
            tau = points(ph.grid)
            self.tau.append(tau)
            par = ph.grid_parametric
            self.tau_a.append(None if par is None else points(par.a))
            self.tau_b.append(None if par is None else points(par.b))
            self._grid_g_fns.append(None if par is None else ca.Function("g", [pr.p], [par.g]))
            self.npts.append(npts)
            self.point_id.append(ids)
        self.nw = nxt[0]

    # --- kernels ------------------------------------------------------------------------------------
    def _time_vars(self, j: int) -> list[int]:
        """The time variables phase j reads (positions in `time_idx`): its start (j > 0) and its end
        (before the last phase; the last one's too when the final time is free)."""
        pr = self.problem
        P = len(pr.phases)
        tv = []
        if j > 0:
            tv.append(j - 1)
        if j < P - 1 or pr.free_final_time:
            tv.append(j)
        return tv

    def _phase_times(self, j: int, tsym: ca.SX, tv: list[int]):
        pr = self.problem
        P = len(pr.phases)
        get = {i: tsym[k] for k, i in enumerate(tv)}
        start = get[j - 1] if j > 0 else _sx(pr.t_initial)
        end = get[j] if j in get else _sx(pr.t_final)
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

    def _phase_functions(self, j: int) -> None:
        """Numeric helpers of phase j for export: z and ẋ at points from (x, u, free z, p)."""
        seg, x, u, z = self._point_block(j, "")
        F = ca.vec(_sx(self.problem.phases[j].dynamics(x, u, z)))
        free_z = seg[2] if len(seg) == 3 else ca.SX(0, 1)
        self.f_phase.append(ca.Function(f"xdot_{j}", [x, u, free_z, self.p_sym], [F]))
        self.z_phase.append(ca.Function(f"z_{j}", [x, u, free_z, self.p_sym], [z]))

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
        nt = self.time_idx.size
        if nt > 0:
            Ts = ca.SX.sym("T", nt)
            end = Ts[N] if pr.free_final_time else _sx(pr.t_final)
            # no switch times: an empty column (slicing a 1×1 SX to nothing gives 1×0, which vertcat
            # would keep as a structural zero row, an extra 'phase' of length 0)
            bt = ca.vertcat(_sx(pr.t_initial), Ts[:N] if N else ca.SX(0, 1), end)
            rows = _sx(pr.min_phase_duration) - (bt[1:] - bt[:-1])
            fn = ca.Function("phase_duration", [Ts, p, ca.SX(0, 1)], [rows, ca.SX(0)])
            self._add_group("phase_duration", None, fn, self.time_idx[None, :], np.zeros((1, 0)), None,
                            np.zeros(P, bool), [0.0])
        self.f_phase, self.z_phase = [], []
        points_at = []  # per phase: (point, its variables, tau symbol, time columns) for boundary conditions
        for j, ph in enumerate(pr.phases):
            n, npts, tau = ph.elements, self.npts[j], self.tau[j]
            # each element's length in tau is a per-instance constant of the element kernels (one kernel
            # serves equal and graded grids); in s it is h_tau / P. A parametric grid's lengths are
            # a + b·g(p): two constants per element, and the kernel computes its length from p.
            par = ph.grid_parametric
            if par is None:
                h_tau = np.diff(ph.grid)[:, None]
                h_sym = ca.SX.sym("h_tau")
                h_s = h_sym / P
                tau_c, tau_of = tau_s, tau_s
            else:
                h_tau = np.column_stack([np.diff(par.a), np.diff(par.b)])
                h_sym = ca.SX.sym("h_tau", 2)
                h_s = (h_sym[0] + h_sym[1] * par.g) / P
                tau_c = ca.SX.sym("tau_ab", 2)
                tau_of = tau_c[0] + tau_c[1] * par.g
            tv = self._time_vars(j)
            tsym = ca.SX.sym("t", len(tv))
            t_start, t_end = self._phase_times(j, tsym, tv)
            dur = t_end - t_start
            dtds = P * dur  # paper §3.2: dt/ds = (N+1)(t_{j+1} - t_j)
            tcols = np.broadcast_to(self.time_idx[tv], (npts, len(tv))) if tv else np.zeros((npts, 0), int)
            self._phase_functions(j)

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
            pt = Point(x, u, z, F, tau_of, dur, pr._names)
            v = ca.vertcat(*seg, tsym)
            for c in ph.path:
                expr = ca.vec(_sx(c.fn(pt)))
                lo, hi = (1, npts - 1) if c.interior else (0, npts)
                k = np.array([k for k in range(lo, hi) if c.when is None or bool(c.when(tau[k:k + 1])[0])], int)
                if k.size == 0 or expr.numel() == 0:
                    continue
                fn = ca.Function(f"{ph.name}_{c.name}_{j}", [v, p, tau_c], [expr, ca.SX(0)])
                self._add_group(f"{ph.name}.{c.name}", j, fn, np.hstack([self._point_widx(j, k), tcols[k]]),
                                self._tau_constants(j, k), None, np.full(expr.numel(), c.kind == "=="), tau[k],
                                points=list(self.point_id[j][k]))
            for cons, k in ((ph.start, 0), (ph.end, npts - 1)):
                for c in cons:
                    self._point_group(f"{ph.name}.{c.name}", f"{ph.name}_{c.name}_{j}", j, k, c, pt, v, tau_c, tcols)
            points_at.append((pt, v, tau_c, tcols))
        # boundary conditions at the first and the last point (named points, like a phase's start and end)
        for cons, j, k in ((pr.initial, 0, 0), (pr.final, P - 1, self.npts[-1] - 1)):
            pt, v, tau_s, tcols = points_at[j]
            for c in cons:
                self._point_group(c.name, c.name, j, k, c, pt, v, tau_s, tcols)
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

    def _point_group(self, group: str, fname: str, j: int, k: int, c, pt: Point, v, tau_s, tcols) -> None:
        """One constraint at point k of phase j: its kernel reads the point's variables by name."""
        expr = ca.vec(_sx(c.fn(pt)))
        fn = ca.Function(fname, [v, self.p_sym, tau_s], [expr, ca.SX(0)])
        tau = self.tau[j][k]
        self._add_group(group, j, fn, np.hstack([self._point_widx(j, [k]), tcols[[k]]]), self._tau_constants(j, [k]),
                        None, np.full(expr.numel(), c.kind == "=="), [tau], points=[self.point_id[j][k]])

    def _tau_constants(self, j: int, k) -> np.ndarray:
        """(len(k), 1) the phase fractions of points k of phase j, the point kernels' constants; for a
        parametric grid (len(k), 2), the (a, b) of tau = a + b·g(p)."""
        k = np.asarray(k, int)
        if self.tau_b[j] is None:
            return self.tau[j][k][:, None]
        return np.column_stack([self.tau_a[j][k], self.tau_b[j][k]])

    def _grid_g(self, j: int) -> ca.Function | None:
        """Phase j's g(p) of its parametric grid (None: a fixed grid)."""
        return self._grid_g_fns[j]

    def point_tau(self, j: int, p: Sequence[float] | None = None) -> np.ndarray:
        """Phase j's points' phase fractions at parameter values p (a parametric grid moves with them)."""
        g = self._grid_g(j)
        if g is None:
            return self.tau[j]
        tau = self.tau_a[j] + self.tau_b[j] * float(g(self.parameter_vector(p)))
        tau[0], tau[-1] = 0.0, 1.0
        return tau

    def grid_at(self, j: int, p: Sequence[float] | None = None) -> np.ndarray:
        """Phase j's element boundaries at parameter values p."""
        tau = self.point_tau(j, p)
        return tau[0::2] if self.transcription is Transcription.HERMITE_SIMPSON else tau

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

        t_last = pr.t_final.upper if pr.free_final_time else pr.t_final
        for i in self.T_idx:
            lb[i], ub[i] = pr.t_initial, t_last
        for i in self.Tf_idx:
            lb[i], ub[i] = max(pr.t_initial, pr.t_final.lower), pr.t_final.upper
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
            par = ph.grid_parametric
            for name, (lo, hi, interior) in ph.state_bounds.items():
                i = pr._names[name][1]
                ks = np.arange(1, npts - 1) if interior else np.arange(npts)
                for b, hi_side in ((lo, False), (hi, True)):
                    if callable(b):
                        # on a parametric grid the points' phase fractions are expressions of p
                        at = tau[ks] if par is None else ca.DM(self.tau_a[j][ks]) + ca.DM(self.tau_b[j][ks]) * par.g
                        vals = b(at)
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

        # Most bounds are numbers: only the few that read the parameters are a function of them (a small
        # function, quick to build again when an NLP is restored from a snapshot)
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
        w0[self.Tf_idx] = tf
        for j, ph in enumerate(pr.phases):
            fn = phase_guesses[j] if phase_guesses is not None else ph.guess
            tau = self.point_tau(j, p)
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
        if isinstance(expr, FreeTime):
            return float(expr.guess)
        if isinstance(expr, (int, float, np.floating)):
            return float(expr)
        return float(ca.Function("v", [self.p_sym], [_sx(expr)])(np.asarray(p, float)))

    # --- assembled functions ------------------------------------------------------------------------
    def _assemble(self) -> dict:
        """The NLP's functions assembled from the kernels (MX graphs over mapped SX kernels).

        Returns {"nlp": (x, p) -> (f, g), "grad_f", "jac_g", "hess_l" (IPOPT's signatures),
        "adj1_nlp": its reverse derivative (gives lam_p, hence the sensitivities)}.
        """
        self._kernels()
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
        self._kernels()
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
        try:
            fns = self._load_functions(cache)
        except StaleTablesError as e:
            self._transcribe_again(str(e))
            fns = self._load_functions(cache)
        self._functions = fns
        self.setup_time_s += time.perf_counter() - t0
        return fns

    def _load_functions(self, cache) -> dict:
        fns = None
        if cache.compile_enabled(self._compile) and (self._compile or self.nw >= COMPILE_MIN_VARIABLES):
            # an explicit compile=True (or GRASPGAIT_COMPILE=1) waits for it; by default the first plan of a
            # structure solves uncompiled while the compile runs for the next (planner.cache)
            wait = self._compile is True or cache.compile_mode() == "wait"
            fns, self.cache_event = cache.load_or_compile(self.key, self._assemble, self._progress,
                                                          describe=self.describe(), wait=wait)
            f = fns and fns["gg_nlp"]
            if f is not None and (f.size1_in(0), f.size1_in(1), f.size1_out(1)) != (self.nw, self.np, self.ng):
                log.warning("the cached kernel library of this NLP has %d variables, %d parameters and %d rows, "
                            "not %d, %d and %d; using the uncompiled kernels", f.size1_in(0), f.size1_in(1),
                            f.size1_out(1), self.nw, self.np, self.ng)
                fns, self.cache_event = None, "mismatch"
            self.compiled = self.cache_event in ("hit", "compiled")
        if fns is None:
            fns = self._assemble()
        return fns

    def describe(self) -> dict:
        """A readable summary of the NLP's structure (for the cache's index)."""
        pr = self.problem
        return {"transcription": self.transcription.value, "phases": [ph.name for ph in pr.phases],
                "elements_per_phase": [ph.elements for ph in pr.phases], "n_variables": self.nw,
                "n_constraints": self.ng, "n_parameters": self.np, "parameters": list(pr.parameter_names)}

    # --- solving ----------------------------------------------------------------------------------
    def solve(self, solver: str = "ipopt", options: dict | None = None, w0: np.ndarray | None = None,
              p: Sequence[float] | None = None) -> OCPResult:
        """Solve from the built-in guess (or `w0`) at parameter values `p` (default: the problem's); the
        result keeps the last iterate on failure (`graspgait.planner.solvers.solve`)."""
        from graspgait.planner.solvers import solve

        return solve(self, solver, options, w0, p)

    # --- sensitivities and diagnostics --------------------------------------------------------------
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
        if wi in self.Tf_idx:
            return "final_time", len(pr.phases) - 1, 1.0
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
        tf = w[self.Tf_idx[0]] if pr.free_final_time else self._value_at(pr.t_final, self.parameter_vector(p))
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
            tau = self.point_tau(j, pv)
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
                         sensitivity=dict(sensitivity or {}), worst=dict(worst or {}), t_final=float(bt[-1]))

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
        grid = self.grid_at(j, pv)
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
