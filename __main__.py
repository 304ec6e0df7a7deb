"""`python -m graspgait`: the `graspgait` command, entered the same way as the console script (signal
handlers first: `graspgait.pipeline.console`)."""

from graspgait.pipeline.console import console

if __name__ == "__main__":
    console()
