"""The worst trials of a robustness study: ranked by a finite severity, the same in the summary and the figure."""

from __future__ import annotations

import math

from graspgait.validate.metrics import THRESHOLDS
from graspgait.validate.perturb import DEFAULT_DISTRIBUTION
from graspgait.validate.study import Study, _failure_lines, severity, summary_text, worst_trials

RATIO_METRIC = next(k for k, v in THRESHOLDS.items() if v > 0)
COUNT_METRIC = next(k for k, v in THRESHOLDS.items() if v == 0)


def _trial(index: int, metrics: dict, error: str | None = None) -> dict:
    full = {k: 0.0 for k in THRESHOLDS} | metrics
    failed = [k for k, v in full.items() if v is not None and v > THRESHOLDS[k]]
    r = {"index": index, "perturbation": DEFAULT_DISTRIBUTION.sample(0, index, 1e-4).to_dict(), "passed": not failed and error is None,
         "failed": failed or (["error"] if error else []), "metrics": {} if error else full}
    if error:
        r["error"] = error
    return r


def _study(results) -> Study:
    return Study(plan_name="plan.json", control={"mode": "feedforward"}, trials=len(results), seed=0,
                 distribution={"name": "nominal"}, results=tuple(results))


def test_severity_is_finite_and_counts_score_by_count():
    limit = THRESHOLDS[RATIO_METRIC]
    score, name = severity(_trial(0, {RATIO_METRIC: 3 * limit}))
    assert name == RATIO_METRIC and math.isclose(score, 3.0, rel_tol=1e-12)  # (3·limit)/limit, to rounding
    assert severity(_trial(0, {COUNT_METRIC: 5})) == (5.0, COUNT_METRIC)
    # a metric that could not be measured does not make the severity infinite
    assert severity(_trial(0, {RATIO_METRIC: None, COUNT_METRIC: 2})) == (2.0, COUNT_METRIC)


def test_ranking_follows_severity_not_index():
    """The old ranking scored a count above 0 and an unmeasurable metric as infinite, so trials 0-2 tied
    and kept index order; by severity trial 2 (7 events) leads, then 3 (4× a limit), then 0 (one event)."""
    limit = THRESHOLDS[RATIO_METRIC]
    results = [_trial(0, {COUNT_METRIC: 1}), _trial(1, {RATIO_METRIC: None, COUNT_METRIC: 2}),
               _trial(2, {COUNT_METRIC: 7}), _trial(3, {RATIO_METRIC: 4 * limit}), _trial(4, {}),
               _trial(5, {}, error="timed out after 5 s")]
    study = _study(results)
    order = [r["index"] for r in worst_trials(study)]
    assert order == [5, 2, 3, 1, 0]  # an error (no result) first, then by severity; the passing trial 4 not at all
    summary = [line for line in summary_text(study).splitlines() if "worst: trial" in line]
    assert [int(line.split("trial ")[1].split(" ")[0]) for line in summary] == order[:3]
    figure = [line for line in _failure_lines(study, worst_trials(study)) if line.startswith("  trial")]
    assert [int(line.split()[1]) for line in figure] == order
