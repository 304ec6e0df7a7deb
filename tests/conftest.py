"""Shared set-up and fixtures.

Before anything plans (so the command line's subprocesses inherit both):

- the planner's cache of compiled kernels and transcription snapshots is a fresh temporary folder, so
  the user's own cache is never touched;
- `GRASPGAIT_COMPILE=0`: the planner evaluates its kernels uncompiled. Compiling a structure's kernels
  takes far longer than the solves a test makes with them, so only the tests about compiling compile
  (test_cache.py: each with its own cache folder and compilation switched on explicitly).

The default plan (the paper's task) is solved once per session for the tests that check its physics;
`small_plan` is the same task on the coarsest grid the guarded landings allow, for tests that need a
real plan but not its accuracy (the plan-file corpus, sensitivities, the loggers' margins); `corpus`
is the bad plan files generated from it (corpus.py).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

_CACHE = tempfile.mkdtemp(prefix="graspgait-test-cache-")
os.environ["GRASPGAIT_CACHE"] = _CACHE
os.environ["GRASPGAIT_COMPILE"] = "0"
atexit.register(shutil.rmtree, _CACHE, True)

from corpus import bad_plan_files  # noqa: E402
from graspgait.models.task import Task  # noqa: E402
from graspgait.planner.grasp import PlannerOptions, plan_grasp_gait  # noqa: E402
from graspgait.planner.planfile import to_json_dict  # noqa: E402

SMALL_ELEMENTS = 6
"""The fewest elements per phase whose graded grid fits the default task's guarded-landing windows
(`phase_grid` names this count for fewer)."""
SMALL = PlannerOptions(elements=SMALL_ELEMENTS, max_refinements=0)
"""Small plans for tests of the machinery (reuse, files, processes): one solve on the coarse mesh, never
refined (a 6-element plan's integration defect exceeds its tolerance; refining it would make every such
test a different, larger structure). The refinement has tests of its own (test_defect)."""


@pytest.fixture(scope="session")
def default_plan():
    """The paper's α = 15°, two-switch task with the default (realistic) constraints."""
    plan = plan_grasp_gait(Task(), PlannerOptions())
    assert plan.ok, plan.message
    return plan


@pytest.fixture(scope="session")
def small_plan():
    """The default task planned with SMALL_ELEMENTS elements per phase: a complete, solved plan."""
    plan = plan_grasp_gait(Task(), SMALL)
    assert plan.ok, plan.message
    return plan


@pytest.fixture(scope="session")
def good_dict(small_plan):
    """`small_plan` as plan.json's dictionary (shared: copy before changing it)."""
    return to_json_dict(small_plan)


@pytest.fixture(scope="session")
def corpus(good_dict):
    """(name, bytes) of the plan files a reader must refuse, generated from `good_dict`."""
    return bad_plan_files(good_dict)
