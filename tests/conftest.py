"""Shared fixtures: the default plan is solved once per test session (about a second).

The planner's compiled-kernel cache of the test session is a fresh temporary folder (set before
anything plans, so the CLI's subprocesses inherit it): each NLP structure is compiled at most once per
run, and the user's own cache is never touched.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

_CACHE = tempfile.mkdtemp(prefix="graspgait-test-cache-")
os.environ["GRASPGAIT_CACHE"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)

from graspgait.models.task import Task  # noqa: E402
from graspgait.planner.grasp import PlannerOptions, plan_grasp_gait  # noqa: E402


@pytest.fixture(scope="session")
def default_plan():
    """The paper's α = 15°, two-switch task with the default (realistic) constraints."""
    plan = plan_grasp_gait(Task(), PlannerOptions())
    assert plan.ok, plan.message
    return plan
