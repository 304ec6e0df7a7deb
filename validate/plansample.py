"""The plan sampled the way the replay and the tracking controller read it: the planned state between
knots (cubic Hermite on the planner's dynamics) and the planned phase at a time. The per-step inputs
(control averages, the lift-off step, the grasp held after the end) have their home in
`planner.controls`, the recipe any simulator replays."""

from __future__ import annotations

import numpy as np

from graspgait.models.dynamics import dynamics_function
from graspgait.planner.interp import hermite_sample, knot_interval
from graspgait.planner.planfile import Plan


def sample_plan_states(plan: Plan, t: np.ndarray) -> np.ndarray:
    """(n, 10) planned state at times t: cubic Hermite per knot interval, using ẋ = f(x, u, F) of the
    planner's dynamics at the knots as the end slopes (exact for Hermite–Simpson's cubic states, and
    far closer than linear interpolation between coarse knots). At a switch the new phase applies."""
    tk, x = np.asarray(plan.t, float), np.asarray(plan.x, float)
    f = dynamics_function(plan.task).map(len(tk))
    xd = np.asarray(f(x.T, np.asarray(plan.u, float).T, np.asarray(plan.contact_force, float).T)).T
    return hermite_sample(tk, x, xd, t)


def planned_mode(plan: Plan, t: np.ndarray) -> np.ndarray:
    """(n,) planned phase index at each time (the new phase from a switch time on)."""
    return np.asarray(plan.phase)[knot_interval(np.asarray(plan.t, float), t)].astype(int)
