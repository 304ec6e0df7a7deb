"""Metrics of one replay against its plan: the `Report` and its file, report.json (docs/formats.md).

Every metric name ends in its unit (`_deg`, `_mm`, `_mm_per_s`, `_deg_per_s`, `_ms`, `_s`, `_N`, `_ratio` for
a dimensionless ratio) or starts with `n_` for a count. All are computed vectorised from the `Replay`.

Contact events. The planned events are derived from the mode sequence:
- at t = 0 both fingers touch (the paper's initial condition, r1 = r2 = R + ρ) and the system passes
  at once into phase 0, so the free finger of phase 0 (finger 1) has a planned **break at t = 0**;
- at each switch time the finger that becomes free breaks and the other makes;
- both fingers must be on the disk at the end, so the free finger of the last phase has a planned
  **make at t = duration_s**. The replay ends at duration_s, so this landing is observed only if it
  happened by then: a finger not in contact at the end is a missing event (its gap is reported as
  `final_gap_finger{i}_mm`), a finger that landed early is matched with a (negative) timing error.
Matching is one-to-one per finger and kind, nearest first, within EVENT_MATCH_WINDOW_S: a late or
early event is matched and shows as a timing error; an observed event left over is spurious
(chatter shows here); a planned event left over is missing. Nothing is debounced.

Slip: during each contact interval (a maximal run of samples in contact) the slip velocity is the tip
centre's tangential velocity minus the disk surface's, v_s = r·θ̇ − R·φ̇ (a translating sphere sticks
when they are equal); the interval's slip is the farthest the contact point wandered from
where it landed, max_t |∫ v_s dt| over the interval (oscillation cannot hide it, jitter does not add up).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np

from graspgait.models.files import atomic_write_text, json_text
from graspgait.models.state import (FINGER, FINGERS, PHI, PHI_DOT, contact_components, finger_magnitudes, other,
                                    polar_to_cartesian, slip_velocity)
from graspgait.planner.planfile import Plan
from graspgait.validate.types import ContactEvent, Replay

REPORT_FORMAT = "graspgait.report/1"

THRESHOLDS: dict[str, float] = {
    "final_angle_error_deg": 0.05,
    "max_angle_error_deg": 0.1,
    "finger_position_error_rms_mm": 1.0,
    "finger_position_error_max_mm": 3.0,
    "max_penetration_mm": 0.05,
    "max_slip_mm": 0.1,
    "n_spurious_contact_events": 0,
    "n_missing_contact_events": 0,
    "liftoff_timing_error_max_ms": 10.0,
    "landing_timing_error_max_ms": 50.0,
    "switch_timing_error_ms": 50.0,
}
"""Pass limits (inclusive): a metric passes when its value is <= the limit (README states them)."""

EVENT_MATCH_WINDOW_S = 0.2
"""An observed event further than this from every planned event of its finger and kind is spurious.
Wide enough that a late lift-off or landing shows as a timing error, narrow against phases >= 0.2 s."""

FRICTION_USAGE_MIN_NORMAL_FRACTION = 0.1
"""|F_t|/F_n is evaluated where F_n >= this fraction of the task's min_normal_force_N (the ratio of two
vanishing forces at a make or break says nothing)."""
FRICTION_USAGE_MIN_NORMAL_N = 1e-3  # floor of that bound when the task allows zero normal force


# --- planned events ---------------------------------------------------------------------------------
def planned_events(plan: Plan) -> list[ContactEvent]:
    """The contact events the plan implies, in time order (see module docstring)."""
    task = plan.task
    n_phase = task.n_switches + 1
    free = [other(task.contact_finger(j)) for j in range(n_phase)]
    events = [ContactEvent(0.0, free[0], "break")]
    for j, ts in enumerate(plan.switch_times, start=1):
        events.append(ContactEvent(float(ts), free[j], "break"))
        events.append(ContactEvent(float(ts), task.contact_finger(j), "make"))
    events.append(ContactEvent(float(task.duration_s), free[-1], "make"))
    return sorted(events, key=lambda e: (e.time_s, e.finger))


def match_events(planned: list[ContactEvent], observed: tuple[ContactEvent, ...] | list[ContactEvent],
                 window_s: float = EVENT_MATCH_WINDOW_S) -> tuple[list[tuple[int, int | None]], list[int]]:
    """One-to-one nearest matching per (finger, kind) within window_s.

    Returns:
        (pairs, spurious): pairs[i] = (planned index, observed index or None); spurious observed indices.
    """
    cand = []
    for i, p in enumerate(planned):
        for j, o in enumerate(observed):
            if o.finger == p.finger and o.kind == p.kind and abs(o.time_s - p.time_s) <= window_s:
                cand.append((abs(o.time_s - p.time_s), i, j))
    cand.sort()
    got_p: dict[int, int] = {}
    used_o: set[int] = set()
    for _, i, j in cand:
        if i not in got_p and j not in used_o:
            got_p[i] = j
            used_o.add(j)
    pairs = [(i, got_p.get(i)) for i in range(len(planned))]
    spurious = [j for j in range(len(observed)) if j not in used_o]
    return pairs, spurious


# --- contact intervals, slip, friction --------------------------------------------------------------
def contact_intervals(in_contact: np.ndarray) -> list[tuple[int, int, int]]:
    """(finger 1|2, first sample, last sample) of each maximal run of samples in contact."""
    out = []
    for col, finger in enumerate(FINGERS):
        c = np.concatenate([[False], in_contact[:, col], [False]]).astype(np.int8)
        starts = np.flatnonzero(np.diff(c) == 1)
        ends = np.flatnonzero(np.diff(c) == -1) - 1
        out += [(finger, int(a), int(b)) for a, b in zip(starts, ends)]
    return sorted(out, key=lambda x: (x[1], x[0]))


def _max_or_zero(a: np.ndarray) -> float:
    return float(np.max(a)) if a.size else 0.0


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# --- feedback effort ---------------------------------------------------------------------------------
def feedback_effort(replay: Replay) -> dict[str, float]:
    """How hard the tracking controller worked: its feedback force against the feedforward.

    Per finger i: the peak of |u_feedback_i| (the length of its 2-vector, every replay sample) and when,
    its RMS, the RMS of the feedforward |u_i|; over both fingers, RMS feedback over RMS feedforward. An
    open-loop replay has no feedback: every feedback value is 0 (its peak time 0 s).
    """
    t = replay.t
    ff = finger_magnitudes(replay.u)
    fb = np.zeros_like(ff) if replay.u_feedback is None else finger_magnitudes(replay.u_feedback)
    out: dict[str, float] = {}
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    for k, i in enumerate(FINGERS):
        out[f"feedback_force_peak_finger{i}_N"] = float(fb[:, k].max())
        out[f"feedback_force_peak_time_finger{i}_s"] = float(t[np.argmax(fb[:, k])])
        out[f"feedback_force_rms_finger{i}_N"] = rms(fb[:, k])
        out[f"feedforward_force_rms_finger{i}_N"] = rms(ff[:, k])
    ff_rms = rms(ff)
    out["feedback_feedforward_rms_ratio"] = rms(fb) / ff_rms if ff_rms > 0 else 0.0
    return out


def severity(metrics: dict[str, Any], thresholds: dict[str, float]) -> tuple[float, str | None]:
    """How far a replay is from passing, and by which metric: the largest metric/limit ratio, a count
    metric (limit 0: any event fails) scored by its count; (0, None) when nothing is measurable.

    A metric that could not be measured (None, or not finite) does not count: the severity stays finite,
    so replays that missed the same kind of threshold are ranked by how far they missed it.

    Returns:
        (severity, metric name or None): a ratio (> 1 for a missed threshold), or the count.
    """
    worst, which = 0.0, None
    for name, limit in thresholds.items():
        v = metrics.get(name)
        if v is None or not math.isfinite(v):
            continue
        score = v / limit if limit > 0 else float(v)
        if score > worst:
            worst, which = score, name
    return worst, which


# --- the report ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Report:
    """The verdict on one replay of a plan: its metrics against the thresholds, and the events.

    Attributes:
        passed: every threshold met (report.json's "ok").
        checks: {threshold name: met} (report.json's "passed").
        metrics: {name: value}; each name ends in its unit or starts with n_ (None: not measurable).
        thresholds: {name: limit}; a metric passes when it is <= its limit.
        switch_events: each planned make/break with the observed time and error (dicts, report.json's form).
        contact_events: every observed make/break, in time order.
        contact_intervals: each maximal run in contact with its slip (dicts).
        control: how the plan was executed ({"mode": "feedforward"} or the tracking gains).
        simulator: the simulator settings of the replay (report.json's "simulator").
        perturbation: the model error of a robustness trial, or None (nominal model).
        duration_s: the plan's duration.
        plan_name: the plan file's name as report.json names it.
        plan: the plan that was replayed.
        replay: the replay's time series (for the loggers).
    """

    passed: bool
    checks: dict[str, bool]
    metrics: dict[str, Any]
    thresholds: dict[str, float]
    switch_events: tuple[dict[str, Any], ...]
    contact_events: tuple[ContactEvent, ...]
    contact_intervals: tuple[dict[str, Any], ...]
    control: dict[str, Any] | None
    duration_s: float
    plan_name: str
    plan: Plan
    replay: Replay
    simulator: dict[str, Any] | None = None
    perturbation: dict[str, Any] | None = None

    @property
    def failed(self) -> list[str]:
        """Names of the thresholds missed."""
        return [k for k, ok in self.checks.items() if not ok]

    def worst_metric(self) -> tuple[str, float] | None:
        """(name, `severity`) of the metric furthest toward or past its limit, or None if none is measurable."""
        score, name = severity(self.metrics, self.thresholds)
        return None if name is None else (name, score)

    def __repr__(self) -> str:
        worst = self.worst_metric()
        mode = (self.control or {}).get("mode", "feedforward")
        what = "passed" if self.passed else f"failed {', '.join(self.failed)}"
        tail = f"; worst {worst[0]} {self.metrics[worst[0]]:.4g} (limit {self.thresholds[worst[0]]:g})" if worst else ""
        return f"Report({what}, {mode}, {len(self.contact_events)} contact events{tail})"

    def _repr_html_(self) -> str:
        from graspgait.planner.planfile import html_table

        return html_table("Report", (
            ("verdict", "passed every threshold" if self.passed else "failed " + ", ".join(self.failed)),
            ("control", (self.control or {}).get("mode", "feedforward")),
            *((k, f"{self.metrics.get(k)!s} (limit {v:g}) {'pass' if self.checks.get(k) else 'FAIL'}")
              for k, v in self.thresholds.items())))

    def to_dict(self) -> dict[str, Any]:
        """The report.json object."""
        return {
            "format": REPORT_FORMAT,
            "plan": self.plan_name,
            "duration_s": self.duration_s,
            "metrics": dict(self.metrics),
            "switch_events": [dict(e) for e in self.switch_events],
            "contact_events": [{"time_s": e.time_s, "finger": e.finger, "kind": e.kind} for e in self.contact_events],
            "contact_intervals": [dict(c) for c in self.contact_intervals],
            **({"control": dict(self.control)} if self.control is not None else {}),
            **({"simulator": dict(self.simulator)} if self.simulator is not None else {}),
            **({"perturbation": dict(self.perturbation)} if self.perturbation is not None else {}),
            "thresholds": dict(self.thresholds),
            "passed": dict(self.checks),
            "ok": self.passed,
        }


def compute_report(plan: Plan, replay: Replay, plan_name: str = "plan.json",
                   control: dict[str, Any] | None = None, simulator: dict[str, Any] | None = None,
                   perturbation: dict[str, Any] | None = None) -> Report:
    """Score one replay of `plan`: metrics, planned against observed events, thresholds, verdict."""
    task = plan.task
    t, xs, xp = replay.t, replay.x_sim, replay.x_plan
    dt = replay.timestep_s
    m: dict[str, Any] = {}

    # object angle
    ang = np.degrees(np.abs(xs[:, PHI] - xp[:, PHI]))
    m["final_angle_error_deg"] = float(ang[-1])
    m["max_angle_error_deg"] = float(ang.max())
    m["max_angle_error_time_s"] = float(t[np.argmax(ang)])
    m["max_angle_rate_error_deg_per_s"] = float(np.degrees(np.abs(xs[:, PHI_DOT] - xp[:, PHI_DOT])).max())
    m["final_angle_deg"] = float(np.degrees(xs[-1, PHI]))

    # finger tips (centres), world frame
    pe = np.linalg.norm(replay.finger_pos_sim - replay.finger_pos_plan, axis=2) * 1e3  # (n, 2) mm
    m["finger_position_error_rms_mm"] = float(np.sqrt(np.mean(pe**2)))
    m["finger_position_error_max_mm"] = float(pe.max())
    m["finger_position_error_max_time_s"] = float(t[np.unravel_index(np.argmax(pe), pe.shape)[0]])
    for k, i in enumerate(FINGERS):
        m[f"finger{i}_position_error_max_mm"] = float(pe[:, k].max())
        m[f"finger{i}_position_error_max_time_s"] = float(t[np.argmax(pe[:, k])])
    ve = np.linalg.norm(polar_to_cartesian(xs)[1] - polar_to_cartesian(xp)[1], axis=2) * 1e3
    m["finger_velocity_error_rms_mm_per_s"] = float(np.sqrt(np.mean(ve**2)))
    m["finger_velocity_error_max_mm_per_s"] = float(ve.max())

    # contact events
    planned = planned_events(plan)
    observed = list(replay.contact_events)
    pairs, spurious = match_events(planned, observed)
    switch_events = []
    lift, land = [], []
    for i, j in pairs:
        p = planned[i]
        o = observed[j] if j is not None else None
        err = None if o is None else (o.time_s - p.time_s) * 1e3
        switch_events.append({"planned_time_s": p.time_s, "observed_time_s": None if o is None else o.time_s,
                              "finger": p.finger, "kind": p.kind, "error_ms": err})
        if err is not None:
            (lift if p.kind == "break" else land).append(abs(err))
    n_missing = sum(1 for _, j in pairs if j is None)
    all_err = lift + land
    m["switch_timing_error_ms"] = max(all_err) if all_err else None
    m["liftoff_timing_error_max_ms"] = max(lift) if lift else None
    m["landing_timing_error_max_ms"] = max(land) if land else None
    m["n_planned_contact_events"] = len(planned)
    m["n_contact_events"] = len(observed)
    m["n_spurious_contact_events"] = len(spurious)
    m["n_missing_contact_events"] = n_missing

    # penetration, final gaps
    m["max_penetration_mm"] = float(replay.penetration_m.max() * 1e3)
    for i in FINGERS:
        m[f"final_gap_finger{i}_mm"] = float((xs[-1, FINGER[i].r] - task.contact_radius_m) * 1e3)

    # slip per contact interval, friction usage, contact force error
    intervals = []
    for finger, a, b in contact_intervals(replay.in_contact):
        vs = slip_velocity(xs[a: b + 1], finger, task.disk_radius_m)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (vs[1:] + vs[:-1]) * np.diff(t[a: b + 1]))])
        intervals.append({"finger": finger, "start_s": float(t[a]), "end_s": float(t[b]),
                          "slip_mm": float(np.abs(cum).max() * 1e3)})
    m["max_slip_mm"] = max((c["slip_mm"] for c in intervals), default=0.0)
    m["n_contact_intervals"] = len(intervals)

    fmin = max(FRICTION_USAGE_MIN_NORMAL_FRACTION * task.min_normal_force_N, FRICTION_USAGE_MIN_NORMAL_N)
    fn, ft = contact_components(replay.contact_force_sim, xs[:, [FINGER[i].theta for i in FINGERS]])
    ok = replay.in_contact & (fn >= fmin)
    usage = np.abs(ft[ok]) / fn[ok]
    m["max_friction_usage_ratio"] = _max_or_zero(usage)
    fe = finger_magnitudes(replay.contact_force_sim - replay.contact_force_plan)
    m["contact_force_error_rms_N"] = float(np.sqrt(np.mean(fe**2)))
    m["contact_force_error_max_N"] = float(fe.max())
    m.update(feedback_effort(replay))
    m["timestep_ms"] = float(dt * 1e3)
    m["n_steps"] = int(len(t) - 1)

    m = {k: (_num(v) if isinstance(v, float) else v) for k, v in m.items()}
    checks = {k: (m.get(k) is not None and m[k] <= lim) for k, lim in THRESHOLDS.items()}
    return Report(passed=all(checks.values()), checks=checks, metrics=m, thresholds=dict(THRESHOLDS),
                  switch_events=tuple(switch_events), contact_events=tuple(observed),
                  contact_intervals=tuple(intervals), control=control,
                  duration_s=float(task.duration_s), plan_name=str(plan_name), plan=plan, replay=replay,
                  simulator=simulator, perturbation=perturbation)


def report_text(report: Report) -> str:
    """The deterministic JSON text of report.json (sorted keys, no wall-clock values)."""
    return json_text(report.to_dict(), sort_keys=True)


def summary_table(report: Report) -> str:
    """A short table a person reads at a glance: each thresholded metric, its limit, pass/fail, and the
    planned vs observed switch events."""
    rows = [f"{'metric':<32} {'value':>10} {'limit':>8}  result"]
    for name, limit in report.thresholds.items():
        v = report.metrics.get(name)
        val = "missing" if v is None else f"{v:.4g}"
        rows.append(f"{name:<32} {val:>10} {limit:>8g}  {'pass' if report.checks[name] else 'FAIL'}")
    rows.append("")
    rows.append(f"{'event':<16} {'planned s':>10} {'observed s':>11} {'error ms':>9}")
    for e in report.switch_events:
        obs = "missing" if e["observed_time_s"] is None else f"{e['observed_time_s']:.4f}"
        err = "" if e["error_ms"] is None else f"{e['error_ms']:+.1f}"
        rows.append(f"finger {e['finger']} {e['kind']:<7} {e['planned_time_s']:>10.4f} {obs:>11} {err:>9}")
    rows.append("")
    rows.append("replay " + ("PASSED every threshold" if report.passed else "FAILED: " + ", ".join(report.failed)))
    return "\n".join(rows)


def write_report(report: Report, path: str | os.PathLike) -> None:
    """Write report.json atomically."""
    atomic_write_text(path, report_text(report))
