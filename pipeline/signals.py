"""SIGINT and SIGTERM of one `graspgait` command: one KeyboardInterrupt, one line, exit 130 / 143.

Both signals become one KeyboardInterrupt, so `finally` blocks and the atomic writers clean up, and the
command ends with one line, ``interrupted``, and status 130 / 143 (128 + the signal's number, as shells
report it). This module imports nothing but os, sys and the built-in _signal, so the console script
(`graspgait.pipeline.console`) installs the handlers before anything heavy is imported.
"""

from __future__ import annotations

import os
import sys

# The C module beneath `signal`: `signal` itself imports enum, which takes milliseconds that would pass
# before the handlers are in place. The two are one: handlers set here are what signal.getsignal returns.
import _signal as signal

EXIT_INTERRUPTED = {signal.SIGINT: 130, signal.SIGTERM: 143}
INTERRUPTED_LINE = "interrupted"


def write_line(text: str, *, raw: bool = False) -> None:
    """One line on stderr: through sys.stderr, or with a single system call (`raw`, for a signal handler
    that ends the process)."""
    try:
        if raw:
            os.write(2, (text + "\n").encode())
        else:
            print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


class Signals:
    """SIGINT and SIGTERM handling of one command.

    The first signal raises KeyboardInterrupt; later ones (while the interrupt unwinds) only count, so
    no second exception can cut a clean-up short. Once the command's work is over (`done`), a signal
    prints the line and ends the process with its status at once: nothing is left to clean up.
    """

    def __init__(self):
        self.signum: int | None = None
        self.done = False
        self.redeliver = False
        self.deferring = 0  # > 0: inside `deferred()`, a signal is recorded and raised when it ends
        self.previous: dict[int, object] = {}
        self.previous_unraisable = None

    def reset(self) -> None:
        self.signum, self.done, self.redeliver, self.deferring = None, False, False, 0

    def install(self) -> "Signals":
        for sig in EXIT_INTERRUPTED:
            self.previous[sig] = signal.getsignal(sig)
            signal.signal(sig, self._handle)
        if sys.unraisablehook != self._unraisable:
            self.previous_unraisable = sys.unraisablehook
            sys.unraisablehook = self._unraisable
        return self

    def restore(self) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        if sys.unraisablehook == self._unraisable:
            sys.unraisablehook = self.previous_unraisable or sys.__unraisablehook__

    def _handle(self, signum, frame):
        if self.deferring and not self.done:
            if self.signum is None:
                self.signum = signum
            return  # raised by `deferred()` once the critical section is over
        if self.done:
            write_line(INTERRUPTED_LINE, raw=True)
            os._exit(EXIT_INTERRUPTED[signum])
        if self.signum is None or self.redeliver:
            if _within(frame, Signals._unraisable.__code__):
                return  # inside the hook below, where a raise is lost too: the next resend raises
            self.signum, self.redeliver = signum, False
            raise KeyboardInterrupt
        # a second signal while the first unwinds: already on its way out

    def _unraisable(self, unraisable) -> None:
        """Python could not raise our KeyboardInterrupt where the signal landed (a weakref callback such
        as the import system's module-lock clean-up, a __del__): instead of a traceback on stderr, the
        signal is sent again, from a thread, until it raises in the code that runs next. While an
        interrupt unwinds, the finalizers of objects it cut short (a library object interrupted in its
        constructor, say) may fail in turn: that is the interrupt's doing, and the one line it prints
        says so. Anything else goes to the previous hook."""
        if self.signum is not None and not self.done:
            if isinstance(unraisable.exc_value, KeyboardInterrupt) and not self.redeliver:
                self.redeliver = True
                import threading

                threading.Thread(target=self._resend, name="graspgait-resend-signal", daemon=True).start()
            return
        (self.previous_unraisable or sys.__unraisablehook__)(unraisable)

    def _resend(self) -> None:
        import time

        while self.redeliver and not self.done:
            time.sleep(0.005)  # first, so that the hook has returned
            if self.redeliver and not self.done:
                os.kill(os.getpid(), self.signum)

    def deferred(self):
        """A context in which SIGINT and SIGTERM wait: a signal that comes is recorded and raised as
        KeyboardInterrupt when the block ends (for steps that must not stop half-way, such as moving a set
        of output files into place: milliseconds)."""
        import contextlib

        @contextlib.contextmanager
        def block():
            self.deferring += 1
            try:
                yield
            finally:
                self.deferring -= 1
            if not self.deferring:
                self.check()
        return block()

    def check(self) -> None:
        """Raise again an interrupt that some library swallowed (called between stages)."""
        if self.signum is not None:
            raise KeyboardInterrupt

    def exit_status(self) -> int:
        return EXIT_INTERRUPTED[self.signum or signal.SIGINT]


def _within(frame, code) -> bool:
    """Whether `frame` or one of its callers runs `code`."""
    while frame is not None:
        if frame.f_code is code:
            return True
        frame = frame.f_back
    return False


SIGNALS = Signals()
"""The handling of the command running in this process."""
