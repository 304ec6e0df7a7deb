"""Numbers typed by a person (command-line values, grid axes, environment variables): ASCII decimal only.

Python's float() and int() read far more than a decimal number: digit separators (``1_5`` is 15), any
Unicode digit (``١٥``, Arabic-Indic, is 15), surrounding white space, ``nan`` and ``infinity``. A value
graspgait reads from text is a plain decimal literal — an optional sign, ASCII digits with an optional
decimal point, an optional exponent — and nothing else, so what a person typed is what is used.
"""

from __future__ import annotations

import math
import re

_DECIMAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
_INTEGER = re.compile(r"[+-]?[0-9]+", re.ASCII)
MAX_INTEGER_DIGITS = 18
"""An integer literal longer than this is refused (every count graspgait takes is far smaller)."""


def parse_decimal(text: str) -> float:
    """The finite number a decimal literal spells (``15``, ``-2.5``, ``1e-3``).

    Raises:
        ValueError: anything else (separators, non-ASCII digits, white space, nan, inf), a literal that
            overflows (``1e999``), or a negative zero (``-0``: write 0).
    """
    if isinstance(text, str) and text.strip().lstrip("+-").lower() in ("nan", "inf", "infinity"):
        raise ValueError(f"{text!r} is not a finite number")
    if not isinstance(text, str) or not _DECIMAL.fullmatch(text):
        raise ValueError(f"{text!r} is not a number (write ASCII decimal digits, e.g. 15, -2.5 or 1e-3)")
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{text!r} is beyond the range of a double-precision number")
    if x == 0 and math.copysign(1.0, x) < 0:
        raise ValueError(f"{text!r} is a negative zero; write 0")
    return x


def parse_integer(text: str) -> int:
    """The integer an ASCII decimal integer literal spells (``12``, ``-3``).

    Raises:
        ValueError: anything else (a point, an exponent, separators, non-ASCII digits, white space), or
            more than MAX_INTEGER_DIGITS digits.
    """
    if not isinstance(text, str) or not _INTEGER.fullmatch(text):
        raise ValueError(f"{text!r} is not an integer (ASCII digits and an optional sign)")
    if len(text.lstrip("+-")) > MAX_INTEGER_DIGITS:
        raise ValueError(f"{text!r} has more than {MAX_INTEGER_DIGITS} digits")
    return int(text)


def plural(n: int, word: str, many: str | None = None) -> str:
    """``n`` and the word in the number it takes: ``plural(1, "switch", "switches")`` is "1 switch",
    ``plural(2, "run")`` is "2 runs" (the plural is ``word + "s"`` unless `many` is given)."""
    return f"{n} {word if n == 1 else (many or word + 's')}"


def rate_text(per_s: float, unit: str) -> str:
    """A rate as a person reads it: whole numbers with thousands separators ("52,341 steps/s"), three
    significant figures below 100 ("12.5 frames/s")."""
    return f"{per_s:,.0f} {unit}/s" if per_s >= 100 else f"{per_s:.3g} {unit}/s"
