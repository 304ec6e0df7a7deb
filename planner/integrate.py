"""Re-integrating a solution's exported inputs: how far its inputs are from its states.

A transcription satisfies the dynamics only at its collocation points; between them the exported
inputs (piecewise linear or held through the exported points) are what a simulator applies. This
module integrates ẋ = f(x, u(t)) with those inputs, accurately, from a phase's own start state, so the
difference from the exported states is the solution's *integration defect* — what an open-loop
execution inherits from the transcription, whatever the mesh and interpolation.

The integrator is the classical fourth-order Runge–Kutta method with `substeps` equal steps per
interval between exported points (u is smooth inside an interval: linear or constant), written as one
CasADi function accumulated over a phase's intervals (`ca.Function.mapaccum`), so a phase costs one
call. `integrate_converged` doubles the substeps until halving the step no longer changes the result
beyond a tolerance, and says how much it changed.

Nothing here knows about a particular problem: callers give f(x, u) as a CasADi Function.
"""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np

START_SUBSTEPS = 2
"""RK4 steps per interval of the first integration (`integrate_converged` doubles them as needed; an
exported plan's intervals are short, and 4 already agree with 2 to 1e-11 on the default plan)."""
MAX_SUBSTEPS = 1024
"""The most RK4 steps per interval `integrate_converged` tries."""


@functools.lru_cache(maxsize=64)
def _interval_function(f: ca.Function, substeps: int, zoh: bool) -> ca.Function:
    """F(x0, [u0; u1; h]) -> x1: `substeps` RK4 steps over an interval of length h with u linear from u0
    to u1 (held at u0 when `zoh`)."""
    nx, nu = f.size1_in(0), f.size1_in(1)
    x0, u0, u1, h = ca.SX.sym("x0", nx), ca.SX.sym("u0", nu), ca.SX.sym("u1", nu), ca.SX.sym("h")
    du = ca.SX.zeros(nu) if zoh else (u1 - u0)
    dt = h / substeps
    x = x0
    for i in range(substeps):
        s0, sm, s1 = i / substeps, (i + 0.5) / substeps, (i + 1) / substeps
        ua, um, ub = u0 + s0 * du, u0 + sm * du, u0 + s1 * du
        k1 = f(x, ua)
        k2 = f(x + dt / 2 * k1, um)
        k3 = f(x + dt / 2 * k2, um)
        k4 = f(x + dt * k3, ub)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_interval", [x0, ca.vertcat(u0, u1, h)], [x])


def integrate_inputs(f: ca.Function, t: np.ndarray, x0: np.ndarray, u: np.ndarray, substeps: int,
                     zoh: bool = False) -> np.ndarray:
    """(K, nx) states at the times t (K,) from x0 at t[0], u (K, nu) linear between consecutive rows
    (held at the earlier row with `zoh`); `substeps` RK4 steps per interval."""
    t, u = np.asarray(t, float), np.asarray(u, float)
    K = t.size
    if K < 2:
        return np.asarray(x0, float).reshape(1, -1)
    cols = np.vstack([u[:-1].T, u[1:].T, np.diff(t)[None, :]])
    xs = np.asarray(_accumulated(f, int(substeps), bool(zoh), K - 1)(np.asarray(x0, float), cols))
    return np.vstack([np.asarray(x0, float)[None, :], xs.T])


def integrate_intervals(f: ca.Function, t: np.ndarray, x: np.ndarray, u: np.ndarray, substeps: int,
                        zoh: bool = False) -> np.ndarray:
    """(K−1, nx) the state at the end of each interval [t_k, t_{k+1}] integrated from x[k] alone: each
    interval's own (local) defect is this minus x[k+1]."""
    t, x, u = np.asarray(t, float), np.asarray(x, float), np.asarray(u, float)
    K = t.size
    step = _interval_function(f, int(substeps), bool(zoh))
    cols = np.vstack([u[:-1].T, u[1:].T, np.diff(t)[None, :]])
    return np.asarray(step.map(K - 1)(x[:-1].T, cols)).T


@functools.lru_cache(maxsize=256)
def _accumulated(f: ca.Function, substeps: int, zoh: bool, n: int) -> ca.Function:
    """`_interval_function` accumulated over n intervals (one call integrates a phase)."""
    return _interval_function(f, substeps, zoh).mapaccum(n)


@dataclasses.dataclass(frozen=True)
class Integration:
    """A converged re-integration of one phase.

    Attributes:
        x: (K, nx) the integrated states at the phase's exported times.
        substeps: RK4 steps per interval of `x`.
        change: (nx,) the largest change of each state over the phase between `x` and the integration
            with half as many substeps (what the last halving of the step changed).
    """

    x: np.ndarray
    substeps: int
    change: np.ndarray


def integrate_converged(f: ca.Function, t: np.ndarray, x0: np.ndarray, u: np.ndarray,
                        converged, zoh: bool = False, start: int = START_SUBSTEPS) -> Integration:
    """`integrate_inputs` with the substeps doubled from `start` until `converged(x_fine, x_coarse)`
    says halving the step changed the result little enough (or MAX_SUBSTEPS is reached)."""
    n = int(start)
    coarse = integrate_inputs(f, t, x0, u, n, zoh)
    while True:
        fine = integrate_inputs(f, t, x0, u, 2 * n, zoh)
        n *= 2
        if converged(fine, coarse) or n >= MAX_SUBSTEPS:
            return Integration(fine, n, np.max(np.abs(fine - coarse), axis=0))
        coarse = fine
