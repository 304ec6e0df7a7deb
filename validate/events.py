"""The event log of a replay, one text for every logger (sim.mcap's /events, session.rrd's events)."""

from __future__ import annotations

import dataclasses

from graspgait.planner.planfile import Plan
from graspgait.validate.metrics import EVENT_MATCH_WINDOW_S, Report, match_events, planned_events
from graspgait.validate.types import Replay

INFO, WARNING, ERROR = "info", "warning", "error"


@dataclasses.dataclass(frozen=True)
class LogEntry:
    """One line of the event log at simulated time `time_s` (s); level is INFO, WARNING or ERROR."""

    time_s: float
    text: str
    level: str


def event_log(plan: Plan, replay: Replay, report: Report | None) -> list[LogEntry]:
    """Phase starts (planned), observed contact makes/breaks, each planned event's timing, the verdict.

    An observed make/break that matches a planned one (`metrics.match_events`) is INFO; a spurious one
    (no planned event of its finger and kind within EVENT_MATCH_WINDOW_S) is WARNING, as is a planned
    event never observed; a failed verdict is ERROR.

    Entries are in time order; at equal times phases come first, then observations, then timings. The
    verdict is logged after everything it judges (the plan's last landing may be observed after T).
    """
    task = plan.task
    out: list[tuple[float, int, str, str]] = []
    for i, mode in enumerate(task.modes):
        t0 = 0.0 if i == 0 else float(plan.switch_times[i - 1])
        what = "start" if i == 0 else f"planned switch t{i} = {t0:.3f} s"
        out.append((t0, 0, f"phase {i}: mode {mode}, finger {task.contact_finger(i)} holds the disk ({what})", INFO))
    spurious = set(match_events(planned_events(plan), replay.contact_events)[1])
    for j, ev in enumerate(replay.contact_events):
        if j in spurious:
            out.append((float(ev.time_s), 1, f"contact {ev.kind}: finger {ev.finger} at {ev.time_s:.4f} s (observed; "
                        f"spurious: no planned {ev.kind} within {EVENT_MATCH_WINDOW_S:g} s)", WARNING))
        else:
            out.append((float(ev.time_s), 1, f"contact {ev.kind}: finger {ev.finger} at {ev.time_s:.4f} s (observed)",
                        INFO))
    if report is not None:
        for sev in report.switch_events:
            obs, err = sev["observed_time_s"], sev["error_ms"]
            t_ev = float(obs) if obs is not None else float(sev["planned_time_s"])
            txt = (f"switch {sev['kind']} finger {sev['finger']}: planned {sev['planned_time_s']:.4f} s, "
                   + (f"observed {obs:.4f} s ({err:+.1f} ms)" if obs is not None else "not observed"))
            out.append((t_ev, 2, txt, INFO if obs is not None else WARNING))
        t_verdict = max([float(task.duration_s)] + [e[0] for e in out])
        verdict = ("replay OK: all metrics within thresholds" if report.passed else
                   f"replay FAILED: {', '.join(report.failed)}")
        out.append((t_verdict, 3, verdict, INFO if report.passed else ERROR))
    out.sort(key=lambda e: (e[0], e[1]))
    return [LogEntry(t, text, level) for t, _, text, level in out]
