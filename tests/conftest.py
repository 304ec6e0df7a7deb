"""Shared fixtures: the default plan is solved once per test session (about a second)."""

from __future__ import annotations

import pytest

from graspgait.models.task import Task
from graspgait.planner.grasp import PlannerOptions, plan_grasp_gait


@pytest.fixture(scope="session")
def default_plan():
    """The paper's α = 15°, two-switch task with the default (realistic) constraints."""
    plan = plan_grasp_gait(Task(), PlannerOptions())
    assert plan.ok, plan.message
    return plan
