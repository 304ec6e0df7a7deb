"""Tests of planner.auglag (augmented Lagrangian + Newton) against IPOPT and analytic solutions.

Tolerances (why these numbers):
  X_TOL = 1e-5      both solvers stop at a KKT point to ~1e-8 (ours: violation 1e-8, stationarity 1e-6;
                    IPOPT run at tol 1e-10); for non-degenerate problems that pins x to well below 1e-5,
                    while IPOPT's interior iterates (bound_relax_factor 1e-8, μ > 0) sit ~1e-8 inside
                    bounds, so 1e-5 is safe and still far tighter than any wrong solution.
  F_RTOL = 1e-6     the brief's objective agreement (relative).
  VIOL_TOL = 1e-8   = the solver's tol_constraint default; our bounds are exact by projection.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest

from graspgait.planner.auglag import AugLagResult, AugLagSolver

X_TOL = 1e-5
F_RTOL = 1e-6
VIOL_TOL = 1e-8
INF = np.inf


def ipopt_solve(nlp, x0, lbx, ubx, lbg, ubg, p=None):
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.sb": "yes"}
    s = ca.nlpsol("s", "ipopt", nlp, opts)
    kw = dict(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    if p is not None:
        kw["p"] = p
    t = time.perf_counter()
    r = s(**kw)
    dt = time.perf_counter() - t
    st = s.stats()
    return {
        "x": np.asarray(r["x"]).ravel(),
        "f": float(r["f"]),
        "lam_g": np.asarray(r["lam_g"]).ravel(),
        "success": st["success"],
        "iter": st["iter_count"],
        "time": dt,
    }


def assert_matches(res: AugLagResult, ref: dict, x_tol=X_TOL):
    assert res.status == "solved", res.message
    assert res.max_violation <= VIOL_TOL
    assert ref["success"]
    np.testing.assert_allclose(res.x, ref["x"], atol=x_tol, rtol=0)
    assert abs(res.f - ref["f"]) <= F_RTOL * max(1.0, abs(ref["f"]))


# ----------------------------------------------------------------------------- problems
def eq_qp():
    """min ½xᵀQx + cᵀx s.t. Ax = b (n=6, m=2); KKT solved analytically (linear system)."""
    rng = np.random.default_rng(3)
    M = rng.standard_normal((6, 6))
    Q = M @ M.T + 6 * np.eye(6)
    c = rng.standard_normal(6)
    A = rng.standard_normal((2, 6))
    b = rng.standard_normal(2)
    x = ca.SX.sym("x", 6)
    nlp = {"x": x, "f": 0.5 * ca.bilin(ca.DM(Q), x, x) + ca.dot(ca.DM(c), x), "g": ca.mtimes(ca.DM(A), x)}
    K = np.block([[Q, A.T], [A, np.zeros((2, 2))]])
    sol = np.linalg.solve(K, np.concatenate([-c, b]))
    return nlp, dict(x0=np.zeros(6), lbx=-INF, ubx=INF, lbg=b, ubg=b), sol[:6], sol[6:]


def hs071():
    x = ca.SX.sym("x", 4)
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]
    g = ca.vertcat(x[0] * x[1] * x[2] * x[3], ca.sumsqr(x))
    nlp = {"x": x, "f": f, "g": g}
    return nlp, dict(x0=[1, 5, 5, 1], lbx=[1] * 4, ubx=[5] * 4, lbg=[25, 40], ubg=[INF, 40])


def rosen_constrained():
    """Rosenbrock with x²+y² <= 1 (active), x+y <= 5 (inactive), -2 <= x-y <= 2 (two-sided, inactive)."""
    x = ca.SX.sym("x", 2)
    f = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    g = ca.vertcat(ca.sumsqr(x), x[0] + x[1], x[0] - x[1])
    nlp = {"x": x, "f": f, "g": g}
    return nlp, dict(x0=[-1.2, 1.0], lbx=[-10, -10], ubx=[10, 10], lbg=[-INF, -INF, -2], ubg=[1, 5, 2])


def double_integrator(N=40, T=1.0, umax=5.0, bound_as="g", free_time=False, weights=None):
    """Trapezoidal collocation: min ∫u² (+ T if free_time), p(0)=v(0)=0, p(T)=1, v(T)=0, |u| <= umax.

    w = [p_0..p_N, v_0..v_N, u_0..u_N (, T)]. bound_as="g" puts |u| <= umax in g, "x" in lbx/ubx.
    """
    p = ca.SX.sym("p", N + 1)
    v = ca.SX.sym("v", N + 1)
    u = ca.SX.sym("u", N + 1)
    Tv = ca.SX.sym("T") if free_time else T
    h = Tv / N
    wu = np.ones(N) if weights is None else weights
    cost = ca.sum1(ca.DM(wu) * h / 2 * (u[:-1] ** 2 + u[1:] ** 2))
    if free_time:
        cost = cost + Tv
    defects = ca.vertcat(p[1:] - p[:-1] - h / 2 * (v[:-1] + v[1:]), v[1:] - v[:-1] - h / 2 * (u[:-1] + u[1:]))
    g = [defects, ca.vertcat(p[0], v[0], p[N] - 1, v[N])]
    lbg = [np.zeros(2 * N), np.zeros(4)]
    ubg = [np.zeros(2 * N), np.zeros(4)]
    nv = 3 * (N + 1) + int(free_time)
    lbx, ubx = np.full(nv, -INF), np.full(nv, INF)
    if bound_as == "g":
        g.append(u)
        lbg.append(np.full(N + 1, -umax))
        ubg.append(np.full(N + 1, umax))
    else:
        lbx[2 * (N + 1) : 3 * (N + 1)] = -umax
        ubx[2 * (N + 1) : 3 * (N + 1)] = umax
    wvec = ca.vertcat(p, v, u, Tv) if free_time else ca.vertcat(p, v, u)
    x0 = np.zeros(nv)
    if free_time:
        lbx[-1], ubx[-1], x0[-1] = 0.1, 10.0, 1.0
    nlp = {"x": wvec, "f": cost, "g": ca.vertcat(*g)}
    return nlp, dict(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))


def cart_pole(N=50, T=2.0, umax=20.0, dmax=1.5):
    """Nonconvex: cart-pole swing-up (Kelly 2017 model), trapezoidal collocation, min ∫u², |u| <= umax,
    |cart position| <= dmax as bounds. w = [X_0..X_N (4 each: q1, q2, q1d, q2d), u_0..u_N]."""
    m1, m2, ell, gr = 1.0, 0.3, 0.5, 9.81
    X = ca.SX.sym("X", 4, N + 1)
    u = ca.SX.sym("u", 1, N + 1)
    h = T / N

    def rhs(x, f):
        q2, q1d, q2d = x[1], x[2], x[3]
        s, c = ca.sin(q2), ca.cos(q2)
        q1dd = (ell * m2 * s * q2d**2 + f + m2 * gr * c * s) / (m1 + m2 * (1 - c**2))
        q2dd = -(ell * m2 * c * s * q2d**2 + f * c + (m1 + m2) * gr * s) / (ell * m1 + ell * m2 * (1 - c**2))
        return ca.vertcat(q1d, q2d, q1dd, q2dd)

    F = [rhs(X[:, k], u[k]) for k in range(N + 1)]
    defects = [X[:, k + 1] - X[:, k] - h / 2 * (F[k] + F[k + 1]) for k in range(N)]
    cost = sum(h / 2 * (u[k] ** 2 + u[k + 1] ** 2) for k in range(N))
    g = ca.vertcat(*defects, X[:, 0], X[:, N])
    nx = 4 * (N + 1)
    lbx = np.full(nx + N + 1, -INF)
    ubx = np.full(nx + N + 1, INF)
    lbx[0:nx:4], ubx[0:nx:4] = -dmax, dmax
    lbx[nx:], ubx[nx:] = -umax, umax
    target = np.array([1.0, np.pi, 0.0, 0.0])
    lbg = np.concatenate([np.zeros(4 * N), np.zeros(4), target])
    x0 = np.concatenate([np.outer(np.linspace(0, 1, N + 1), target).ravel(), np.zeros(N + 1)])
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(u)), "f": cost, "g": g}
    return nlp, dict(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=lbg.copy())


def run_both(nlp, data, **opts):
    res = AugLagSolver(nlp, opts or None).solve(**data)
    ref = ipopt_solve(nlp, **data)
    return res, ref


# ----------------------------------------------------------------------------- tests
def test_equality_qp_matches_analytic_and_ipopt():
    nlp, data, x_star, lam_star = eq_qp()
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)
    np.testing.assert_allclose(res.x, x_star, atol=1e-7)  # analytic KKT solution
    np.testing.assert_allclose(res.lam_g, lam_star, atol=1e-5)  # CasADi sign: L = f + λ·g
    np.testing.assert_allclose(res.lam_g, ref["lam_g"], atol=1e-5)


def test_hs071_with_bounds():
    nlp, data = hs071()
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)
    assert abs(res.f - 17.0140173) < 1e-6  # published optimum
    assert np.all(res.x >= 1.0) and np.all(res.x <= 5.0)  # bounds exact (projection)
    assert res.x[0] == 1.0  # x1 sits exactly on its lower bound
    np.testing.assert_allclose(res.lam_g, ref["lam_g"], atol=1e-4)


def test_rosenbrock_active_and_inactive_inequalities():
    nlp, data = rosen_constrained()
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)
    assert abs(res.g[0] - 1.0) < VIOL_TOL  # active
    assert res.lam_g[0] > 0 and res.lam_g[1] == 0 and res.lam_g[2] == 0  # inactive rows: zero multiplier


@pytest.mark.parametrize("bound_as", ["g", "x"])
def test_double_integrator_inactive_bound_matches_analytic(bound_as):
    N = 40
    nlp, data = double_integrator(N=N, umax=10.0, bound_as=bound_as)
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)
    t = np.linspace(0, 1, N + 1)
    u = res.x[2 * (N + 1) :]
    # continuous optimum u = 6 − 12t, ∫u² = 12. The trapezoidal transcription (half-weight end nodes)
    # moves the discrete optimum by O(h) at the ends (u_0 ≈ 5.86 for h = 1/40), so: 0.15 ≈ 6h on u,
    # and 1 % on the objective.
    np.testing.assert_allclose(u, 6 - 12 * t, atol=0.15)
    assert abs(res.f - 12.0) < 0.01 * 12


@pytest.mark.parametrize("bound_as", ["g", "x"])
def test_double_integrator_active_bound_matches_ipopt(bound_as):
    N = 40
    nlp, data = double_integrator(N=N, umax=5.0, bound_as=bound_as)
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)
    u = res.x[2 * (N + 1) :]
    assert np.max(np.abs(u)) <= 5.0 + VIOL_TOL
    assert np.sum(np.abs(u) > 5.0 - 1e-6) >= 2  # bound active at both ends


def test_free_time_collocation_dense_column():
    nlp, data = double_integrator(N=60, umax=5.0, bound_as="g", free_time=True)
    res, ref = run_both(nlp, data)
    assert_matches(res, ref)


def test_nonconvex_cart_pole_reaches_a_kkt_point():
    """Nonconvex collocation: the AL may find a different local minimum than IPOPT (here a better one),
    so x is not compared with IPOPT's cold-start solution. Instead IPOPT is warm-started at our point
    (tiny barrier μ) and must stay there: our point is a KKT point to IPOPT's standards."""
    nlp, data = cart_pole(50)
    res = AugLagSolver(nlp).solve(**data)
    assert res.status == "solved", res.message
    assert res.max_violation <= VIOL_TOL
    assert np.all(res.x >= data["lbx"]) and np.all(res.x <= data["ubx"])
    cold = ipopt_solve(nlp, **data)
    assert res.f <= cold["f"] * (1 + F_RTOL)  # not worse than IPOPT's local minimum
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.sb": "yes",
            "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-9,
            "ipopt.warm_start_bound_push": 1e-12, "ipopt.warm_start_mult_bound_push": 1e-12}
    s = ca.nlpsol("s", "ipopt", nlp, opts)
    r = s(x0=res.x, lam_g0=res.lam_g, lam_x0=res.lam_x, lbx=data["lbx"], ubx=data["ubx"],
          lbg=data["lbg"], ubg=data["ubg"])
    assert s.stats()["success"]
    np.testing.assert_allclose(np.asarray(r["x"]).ravel(), res.x, atol=X_TOL)
    assert abs(float(r["f"]) - res.f) <= F_RTOL * abs(res.f)


@pytest.mark.parametrize("kind", ["g", "bounds"])
def test_infeasible_reports_failure_and_keeps_iterate(kind):
    x = ca.SX.sym("x")
    if kind == "g":  # x >= 1 and x <= 0, both as constraints
        nlp = {"x": x, "f": x**2, "g": ca.vertcat(x, x)}
        data = dict(x0=[3.0], lbx=-INF, ubx=INF, lbg=[1, -INF], ubg=[INF, 0])
    else:  # x >= 1 as a bound, x <= 0 as a constraint
        nlp = {"x": x, "f": x**2, "g": x}
        data = dict(x0=[3.0], lbx=1.0, ubx=INF, lbg=[-INF], ubg=[0])
    res = AugLagSolver(nlp).solve(**data)
    assert res.status != "solved"
    assert res.message and "\n" not in res.message
    assert res.x.shape == (1,) and np.isfinite(res.x).all()
    assert res.max_violation > 0.4  # the least-violation point is x = 0.5 (or x = 1 with the bound)
    if kind == "bounds":
        assert res.x[0] >= 1.0  # bounds kept exactly even on failure


def test_repeated_solves_with_parameters():
    """Built once, solved for several p: min (x-p)² s.t. x <= 1."""
    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    s = AugLagSolver({"x": x, "p": p, "f": (x - p) ** 2, "g": x})
    for pv, xs in [(0.5, 0.5), (2.0, 1.0), (-3.0, -3.0)]:
        r = s.solve(x0=[0.0], lbx=-INF, ubx=INF, lbg=-INF, ubg=1.0, p=[pv])
        assert r.status == "solved" and abs(r.x[0] - xs) < 1e-7


def test_unknown_option_rejected():
    x = ca.SX.sym("x")
    with pytest.raises(ValueError):
        AugLagSolver({"x": x, "f": x**2}, {"tol": 1})
