"""The command line's one progress display: no wait longer than a couple of seconds goes silent.

A command opens one `Display` for its lifetime. Status lines (`Display.say`) are printed as they come and
start a heartbeat that repeats the current activity with its elapsed time (and its expected duration when
one is known); counted work (`Display.counter`: trials, sweep tasks, video frames) draws
`label  12/48 [######------] 25%  0:10 elapsed, ETA 0:42`. On a terminal the line is redrawn in place with
`\\r`; into a pipe or a log file each update is a plain line, at most one every `LINE_EVERY_S`, so logs stay
short yet a reader never waits longer than that for a sign of life. `Display.idle` ends the heartbeat
before the command prints its results; a quiet display (`-q`) prints nothing at all.

Everything is written to one stream (stderr) from the calling thread or the heartbeat thread, under one lock.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Callable, TextIO

LINE_EVERY_S = 2.0
"""Into a pipe or a file: the most often a line is written, and the longest silence while work goes on."""
REDRAW_S = 0.25
"""On a terminal: how often the status line is redrawn in place."""
BAR_WIDTH = 24
"""Characters of the bar between the brackets."""
ACTIVITY_CHARS = 48
"""The heartbeat repeats at most this many characters of the status line it is about."""


def clock_text(seconds: float) -> str:
    """A duration as M:SS (H:MM:SS from an hour on); "--:--" when it is not known (NaN)."""
    if seconds != seconds or seconds < 0:
        return "--:--"
    s = int(round(seconds))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


def bar_text(label: str, done: int, total: int, elapsed_s: float) -> str:
    """`label  12/48 [######------]  25%  0:10 elapsed, ETA 0:30` (the ETA from the mean rate so far)."""
    frac = min(1.0, done / total) if total else 1.0
    filled = int(frac * BAR_WIDTH)
    eta = elapsed_s / done * (total - done) if done else float("nan")
    tail = f"done in {clock_text(elapsed_s)}" if total and done >= total else \
        f"{clock_text(elapsed_s)} elapsed, ETA {clock_text(eta)}"
    return (f"{label} {done:>{len(str(total))}}/{total} [{'#' * filled}{'-' * (BAR_WIDTH - filled)}] "
            f"{frac:4.0%}  {tail}")


def _activity(message: str) -> str:
    """The short form of a status line that the heartbeat repeats: its head (before a colon or a
    parenthesis), cut at a word to ACTIVITY_CHARS."""
    text = message.strip().rstrip(". ")
    for mark in (":", " ("):
        cut = text.find(mark)
        if cut > 0:
            text = text[:cut]
    if len(text) > ACTIVITY_CHARS:
        text = text[:ACTIVITY_CHARS].rsplit(" ", 1)[0].rstrip(",;") + " …"
    return text


class Display:
    """The progress display of one command, on `stream` (default stderr).

    Use it as a context manager: the heartbeat thread runs between `__enter__` and `__exit__`.

    Args:
        stream: where to write (default sys.stderr, looked up when the display opens).
        enabled: False for `-q`: nothing is written at all.
        tty: redraw in place (default: whether the stream is a terminal).
    """

    def __init__(self, stream: TextIO | None = None, *, enabled: bool = True, tty: bool | None = None):
        self.stream = stream
        self.enabled = enabled
        self._tty = tty
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._state: Callable[[float], str] | None = None  # (now) -> the line to show, or None when idle
        self._since = 0.0  # when the current activity or count started (monotonic s)
        self._last_write = 0.0
        self._drawn = False  # a \r line is on the terminal
        self._last_line = ""
        self._keep = False  # the line drawn is a bar (kept when it ends), not a heartbeat

    # --- life -----------------------------------------------------------------------------------------
    def __enter__(self) -> "Display":
        if self.stream is None:
            self.stream = sys.stderr
        if self._tty is None:
            try:
                self._tty = bool(self.stream.isatty())
            except (AttributeError, ValueError):
                self._tty = False
        if self.enabled:
            self._stop.clear()
            self._thread = threading.Thread(target=self._beat, name="graspgait-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self.idle()

    # --- what the command calls -----------------------------------------------------------------------
    def say(self, message: str, expected_s: float | None = None) -> None:
        """Print a status line, and keep the heartbeat on it until the next one (or `idle`).

        Args:
            message: one line of chatter ("planning: ...", "compiling ...").
            expected_s: how long the activity usually takes, s, if known (adds an ETA to the heartbeat).
        """
        if not self.enabled:
            return
        short = _activity(message)
        with self._lock:
            self._clear()
            self._write(message + "\n")
            self._since = time.monotonic()

            def line(now: float, since=self._since) -> str:
                elapsed = now - since
                eta = f", ETA {clock_text(expected_s - elapsed)}" if expected_s and elapsed < expected_s else ""
                return f"  … {short}: {clock_text(elapsed)} elapsed{eta}"
            self._state, self._keep = line, False

    def counter(self, label: str) -> Callable[[int, int], None]:
        """A (done, total) callback drawing the bar for `label` (the engines' and the video's `progress`)."""
        start = [None]
        count = [0, 0]

        def update(done: int, total: int) -> None:
            if not self.enabled:
                return
            with self._lock:
                now = time.monotonic()
                if start[0] is None:
                    start[0] = now
                count[0], count[1] = done, total
                if self._state is None or not self._keep:
                    self._clear()
                self._state = lambda t: bar_text(label, count[0], count[1], t - start[0])
                self._keep = True
                finished = total and done >= total
                if self._tty or finished or now - self._last_write >= LINE_EVERY_S:
                    self._draw(now)
                if finished:
                    self.idle()
        return update

    def idle(self) -> None:
        """End the current line and the heartbeat (before the command prints its results)."""
        with self._lock:
            self._state = None
            self._clear()

    # --- drawing ------------------------------------------------------------------------------------
    def _beat(self) -> None:
        while not self._stop.wait(REDRAW_S if self._tty else min(REDRAW_S, LINE_EVERY_S)):
            with self._lock:
                now = time.monotonic()
                if self._state is not None and (self._tty or now - self._last_write >= LINE_EVERY_S):
                    self._draw(now)

    def _draw(self, now: float) -> None:
        if self._state is None:
            return
        line = self._state(now)
        if self._tty:
            if line != self._last_line or not self._drawn:
                self._write("\r" + line + "\x1b[K")
                self._drawn, self._last_line = True, line
        else:
            self._write(line + "\n")

    def _clear(self) -> None:
        if self._drawn:  # a bar stays on screen as the record of its work; a heartbeat line is erased
            self._write("\n" if self._keep else "\r\x1b[K")
            self._drawn, self._last_line = False, ""

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: progress is not worth an error
            pass
        self._last_write = time.monotonic()


NULL = Display(enabled=False)
"""A display that writes nothing (the default before a command opens its own)."""
