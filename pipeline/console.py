"""The `graspgait` console script's entry point: signal handlers first, then everything else.

SIGINT (Ctrl-C) and SIGTERM end the command with one line and status 130 / 143 whenever they come
(`graspgait.pipeline.signals`): during the imports of the command line and of CasADi or MuJoCo (this
module imports nothing heavy before the handlers are in place), during the work, or after it.

Before this module runs, the interpreter starts and imports `site` and the `graspgait` package (whose
face imports nothing); a signal in those first milliseconds meets Python's own handling.
"""

from __future__ import annotations

import os
import sys

from graspgait.pipeline.signals import EXIT_INTERRUPTED, INTERRUPTED_LINE, SIGNALS, write_line


def console() -> int:
    """The `graspgait` console script: one command, then the process ends here.

    The math libraries' thread pools are capped first (`THREAD_CAPS`). Once the command is done,
    stdout and stderr are flushed and the process exits at once: every file
    is closed and renamed by then, and interpreter teardown (module finalisation of CasADi, MuJoCo,
    Rerun) is skipped, and with it the moment when a signal would meet Python's default handlers.
    """
    SIGNALS.install()
    try:  # from here on a signal is the command's: every import below is inside the try
        from graspgait.models.limits import thread_caps

        os.environ.update(thread_caps())
        # Rerun's file writer reports a failure (a full disk) in log lines of its own: the command says it
        # in one line instead (`validate.rerun_log`); a RUST_LOG the caller sets wins
        os.environ.setdefault("RUST_LOG", "off")
        from graspgait.pipeline.cli import run

        code = run(None)
    except KeyboardInterrupt:  # during the imports, or the instant after the command returned
        code = None
    SIGNALS.done = True
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    if code is None or (SIGNALS.signum is not None and code not in EXIT_INTERRUPTED.values()):
        write_line(INTERRUPTED_LINE)
        code = SIGNALS.exit_status()
    os._exit(code)
