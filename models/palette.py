"""One palette for every view of a run: MuJoCo, Rerun, Foxglove, the Figure-5 PNG and the video.

Colours are RGBA in 0..1, taken from the Okabe–Ito palette (distinguishable with the common forms of
colour blindness): finger 1 blue, finger 2 orange, the disk neutral grey with a vermillion rotation
mark, contact forces bluish green, feedback forces reddish purple. The plan is drawn as a translucent
ghost of the same colour (GHOST_ALPHA). Blue and orange differ in hue and in lightness, and both
differ from the grey disk in saturation, on light backgrounds (Foxglove, MuJoCo, the PNG) and on dark
ones (Rerun).
"""

from __future__ import annotations

RGBA = tuple[float, float, float, float]


def _hex(code: str, alpha: float = 1.0) -> RGBA:
    return tuple(int(code[i:i + 2], 16) / 255 for i in (1, 3, 5)) + (alpha,)


FINGER: dict[int, RGBA] = {1: _hex("#0072B2"), 2: _hex("#E69F00")}
"""Finger 1 Okabe–Ito blue, finger 2 Okabe–Ito orange."""
DISK: RGBA = _hex("#9A9EA6")
"""The disk: a neutral grey, lighter than finger 1 and darker than finger 2."""
DISK_MARK: RGBA = _hex("#D55E00")
"""The disk's rotation mark and the φ curve: Okabe–Ito vermillion."""
CONTACT_FORCE: RGBA = _hex("#009E73")
"""Contact-force arrows and tangential-force curves: Okabe–Ito bluish green."""
FEEDBACK_FORCE: RGBA = _hex("#CC79A7")
"""Feedback-force arrows and curves (a tracking controller's share of the input): reddish purple."""
LIMIT: RGBA = _hex("#8C8C8C")
"""Limits drawn beside a curve (the planner's friction limit), event rings: mid grey."""
NEUTRAL: RGBA = _hex("#595959")
"""Text, and the "free" state of a contact lane."""
BACKGROUND: RGBA = _hex("#F2F2F0")
"""Light background of the MuJoCo scene (floor) and the video."""

GHOST_ALPHA = 0.35
"""Alpha of the planned ghost (fingers, disk mark, force arrows)."""
WORKSPACE_ALPHA = 0.18
"""Alpha of the filled workspace cones (their edges are drawn at EDGE_ALPHA)."""
EDGE_ALPHA = 0.9

CURVE = {"phi": DISK_MARK, "theta1": FINGER[1], "theta2": FINGER[2]}
"""Plot colour of each angle (paper Fig. 5): the disk's mark, and each finger's own colour."""


def mode_color(holding_finger: int) -> RGBA:
    """Colour of a planned mode in which `holding_finger` holds the disk: that finger's colour."""
    return FINGER[holding_finger]


def mix(rgba: RGBA, other: RGBA, amount: float) -> RGBA:
    """`rgba` mixed toward `other` by `amount` (0: unchanged, 1: other); alpha of `rgba`."""
    return tuple(a + (b - a) * amount for a, b in zip(rgba[:3], other[:3])) + (rgba[3],)


DARK_BACKGROUND: RGBA = _hex("#0D0D0D")
"""Rerun's default dark 3D background (fills drawn opaque there are mixed toward it instead of alpha)."""


def with_alpha(rgba: RGBA, alpha: float) -> RGBA:
    """The same colour with another alpha."""
    return (rgba[0], rgba[1], rgba[2], alpha)


def lighter(rgba: RGBA, amount: float = 0.55) -> RGBA:
    """The colour mixed toward white by `amount` (0: unchanged, 1: white)."""
    return tuple(c + (1.0 - c) * amount for c in rgba[:3]) + (rgba[3],)


def rgba8(rgba: RGBA) -> tuple[int, int, int, int]:
    """0..255 integer RGBA (Rerun, PNG)."""
    return tuple(int(round(255 * c)) for c in rgba)


def rgba32(rgba: RGBA) -> int:
    """0xRRGGBBAA as one integer (Rerun's packed colour)."""
    r, g, b, a = rgba8(rgba)
    return (r << 24) | (g << 16) | (b << 8) | a


def hex_rgb(rgba: RGBA) -> str:
    """'#rrggbb' (matplotlib, Foxglove)."""
    return "#" + "".join(f"{int(round(255 * c)):02x}" for c in rgba[:3])


def mjcf_rgba(rgba: RGBA) -> str:
    """The 'r g b a' attribute string of MJCF (4 decimals: well below one 8-bit step)."""
    return " ".join(f"{round(c, 4):g}" for c in rgba)
