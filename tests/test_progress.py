"""The command line's progress display: never silent for long, plain lines into a pipe, quiet with -q."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from graspgait.models.task import Task
from graspgait.pipeline import cli, progress
from graspgait.pipeline.progress import LINE_EVERY_S, Display, bar_text, clock_text
from graspgait.validate.metrics import compute_report
from synthetic import synthetic_plan, synthetic_replay

SCHEDULING_SLACK_S = 1.5
"""How late a heartbeat may come on a loaded 2-core machine (a thread woken every REDRAW_S, waiting for the
interpreter lock behind a rendering or solving main thread) and still count as on time."""


class _Stamped(io.StringIO):
    """A pipe-like stream that records when each line was written (monotonic s)."""

    def __init__(self):
        super().__init__()
        self.lines: list[tuple[float, str]] = []
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            for line in text.splitlines():
                if line.strip():
                    self.lines.append((time.monotonic(), line))
        return super().write(text)

    def isatty(self) -> bool:
        return False


def _gaps(stamps: list[float], start: float, end: float) -> list[float]:
    t = [start, *stamps, end]
    return [b - a for a, b in zip(t, t[1:])]


def test_bar_and_clock_texts():
    assert clock_text(0) == "0:00" and clock_text(61.4) == "1:01" and clock_text(3725) == "1:02:05"
    assert clock_text(float("nan")) == "--:--"
    half = bar_text("trials", 6, 12, 30.0)
    assert "6/12" in half and " 50%" in half and "ETA 0:30" in half  # 6 done in 30 s: 6 more take 30 s
    assert half.count("#") == progress.BAR_WIDTH // 2
    assert "done in 1:00" in bar_text("trials", 12, 12, 60.0)


def test_status_line_then_heartbeat_into_a_pipe(monkeypatch):
    monkeypatch.setattr(progress, "LINE_EVERY_S", 0.2)
    monkeypatch.setattr(progress, "REDRAW_S", 0.05)
    stream = _Stamped()
    with Display(stream) as d:
        d.say("compiling the kernels (once, a few seconds)", expected_s=10.0)
        time.sleep(1.0)
        d.idle()
    text = stream.getvalue()
    assert "\r" not in text  # a pipe gets plain lines
    lines = [line for _, line in stream.lines]
    assert lines[0] == "compiling the kernels (once, a few seconds)"
    beats = lines[1:]
    assert len(beats) >= 2 and all("compiling the kernels" in b and "elapsed" in b and "ETA" in b for b in beats)
    assert "(once" not in beats[0]  # the heartbeat repeats the head of the line only


def test_counter_into_a_pipe_is_rate_limited_and_ends_with_the_total():
    stream = _Stamped()
    with Display(stream) as d:
        bar = d.counter("trials")
        for k in range(1, 201):
            bar(k, 200)
    lines = [line for _, line in stream.lines]
    # 200 updates within far less than LINE_EVERY_S: the first, maybe a heartbeat, and the last
    assert 2 <= len(lines) <= 4, lines
    assert lines[-1].startswith("trials 200/200") and "done in" in lines[-1]


def test_terminal_redraws_in_place_and_ends_the_line():
    stream = io.StringIO()
    with Display(stream, tty=True) as d:
        bar = d.counter("frames")
        for k in range(1, 4):
            bar(k, 3)
    text = stream.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n") and text.count("\n") == 1


def test_quiet_display_writes_nothing():
    stream = io.StringIO()
    with Display(stream, enabled=False) as d:
        d.say("planning ...")
        d.counter("trials")(1, 2)
    assert stream.getvalue() == ""


@pytest.mark.slow
def test_video_rendering_reports_progress_at_the_command_call_site(tmp_path, monkeypatch):
    """`_write_outputs(..., video=True)`, the command's own call site, on a 1 s synthetic replay: the frame
    bar appears within LINE_EVERY_S and no silence between lines lasts longer (plus slack)."""
    pytest.importorskip("imageio_ffmpeg")
    from graspgait.validate import video

    task = Task(duration_s=1.0)
    plan = synthetic_plan(task, knots_per_phase=11, switch_times=(0.32, 0.7))
    rep = synthetic_replay(plan)
    report = compute_report(plan, rep)
    n_frames = video.frame_times(rep.t[-1], video.DEFAULT_FPS).size
    stream = _Stamped()
    start = time.monotonic()
    with Display(stream) as d:
        monkeypatch.setattr(cli, "_DISPLAY", d)
        cli._write_outputs(report, tmp_path / "out", spawn=False, video=True)
    end = time.monotonic()
    assert (tmp_path / "out" / "replay.mp4").stat().st_size > 0
    stamps = [t for t, line in stream.lines if not line.startswith(("metric", "report:"))]
    frames = [line for _, line in stream.lines if line.startswith("video frames")]
    assert frames and frames[-1].startswith(f"video frames {n_frames}/{n_frames}"), frames
    work_end = max(t for t, line in stream.lines if line.startswith("video frames"))
    assert max(_gaps([t for t in stamps if t <= work_end], start, work_end)) <= LINE_EVERY_S + SCHEDULING_SLACK_S
    assert end >= work_end


STUB_COMPILE_S = 6.0
"""How long the stub compiler takes (then fails, so the planner goes on uncompiled): three heartbeats' worth."""


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="a POSIX shell script stands in for the compiler")
def test_compile_wait_has_a_heartbeat(tmp_path):
    """`graspgait plan` whose compiler takes STUB_COMPILE_S: the planner's real compile call site says it is
    compiling, and heartbeats follow while the compiler runs (plain lines: stderr is a pipe)."""
    stub = tmp_path / "slowcc"
    stub.write_text(f"#!/bin/sh\nsleep {STUB_COMPILE_S}\nexit 1\n")
    stub.chmod(0o755)
    env = dict(os.environ, GRASPGAIT_COMPILE="1", GRASPGAIT_CACHE=str(tmp_path / "cache"), CC=str(stub))
    exe = Path(sys.executable).with_name("graspgait")
    proc = subprocess.Popen([str(exe), "plan", "--elements", "10", "--out", str(tmp_path / "p.json")],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env, cwd=tmp_path)
    lines = [(time.monotonic(), line.rstrip("\n")) for line in proc.stderr]
    assert proc.wait(timeout=600) == 0, lines
    starts = [i for i, (_, line) in enumerate(lines) if line.startswith("compiling the planner's kernels")]
    assert starts, lines
    i = starts[0]
    after = lines[i + 1:]
    beats = []
    for t, line in after:
        if not line.startswith("  … compiling"):
            break
        beats.append(t)
    assert len(beats) >= 2, lines  # the compiler ran STUB_COMPILE_S: silence would have been that long
    assert max(_gaps(beats, lines[i][0], beats[-1])) <= LINE_EVERY_S + SCHEDULING_SLACK_S
