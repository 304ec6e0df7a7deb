"""Interrupts during a solve: CasADi must not turn Ctrl-C into a failed solve.

A signal that arrives while IPOPT runs inside CasADi invokes the Python handler (for SIGINT, the one
that raises KeyboardInterrupt), but CasADi catches the exception in its iteration callback, prints
``WARNING("KeyboardInterruptException")`` to sys.stderr and lets IPOPT return
``NonIpopt_Exception_Thrown``, as if the solve had failed. `solver_interrupts` notes the exception the
handler raised and raises it again once the solver returns, and keeps that warning off stderr, so an
interrupt stops the caller (a `--switches auto` search included) as it would anywhere else.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from typing import Iterator

CASADI_INTERRUPT_WARNING = 'WARNING("KeyboardInterruptException")'
SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None)) if s is not None)


class _DropCasadiInterruptWarning:
    """A stand-in for sys.stderr that passes everything through except CasADi's interrupt warning.

    CasADi writes a message in many small pieces, so text is passed on a line at a time.
    """

    def __init__(self, stream):
        self._stream = stream
        self._line = ""

    def write(self, text: str) -> int:
        self._line += text
        while "\n" in self._line:
            line, self._line = self._line.split("\n", 1)
            if CASADI_INTERRUPT_WARNING not in line:
                self._stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def close_line(self) -> None:
        """Pass on what is left of an unfinished line."""
        if self._line and CASADI_INTERRUPT_WARNING not in self._line:
            self._stream.write(self._line)
        self._line = ""

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def solver_interrupts() -> Iterator[None]:
    """Run a solver call so that an exception raised by a signal handler during it is raised again.

    Only the main thread runs signal handlers, so elsewhere (and for handlers that are not Python
    callables: SIG_DFL, SIG_IGN) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised: list[BaseException] = []
    previous = {}

    def recording(handler):
        def handle(signum, frame):
            try:
                handler(signum, frame)
            except BaseException as e:  # noqa: B036 - noted, then passed on to whoever called the handler
                if not raised:
                    raised.append(e)
                raise
        return handle

    for sig in SIGNALS:
        handler = signal.getsignal(sig)
        if callable(handler):
            previous[sig] = handler
            signal.signal(sig, recording(handler))
    stderr = sys.stderr
    sys.stderr = proxy = _DropCasadiInterruptWarning(stderr)
    try:
        yield
    finally:
        proxy.close_line()
        if sys.stderr is proxy:
            sys.stderr = stderr
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if raised:  # the solver swallowed it
        raise raised[0]
