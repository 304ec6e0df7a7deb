"""One palette for every view of a run: MuJoCo, Rerun, Foxglove and the Figure-5 PNG.

Colours are RGBA in 0..1. Finger 1 is blue and finger 2 orange everywhere; the plan is drawn as a
translucent ghost of the same colour; the disk is grey with a red rotation mark.
"""

from __future__ import annotations

RGBA = tuple[float, float, float, float]

FINGER: dict[int, RGBA] = {1: (0.12, 0.47, 0.71, 1.0), 2: (1.0, 0.50, 0.05, 1.0)}
DISK: RGBA = (0.62, 0.64, 0.68, 1.0)
DISK_MARK: RGBA = (0.84, 0.15, 0.16, 1.0)
CONTACT_FORCE: RGBA = (0.17, 0.63, 0.17, 1.0)
FEEDBACK_FORCE: RGBA = (0.58, 0.40, 0.74, 1.0)
NEUTRAL: RGBA = (0.35, 0.35, 0.35, 1.0)

GHOST_ALPHA = 0.35
"""Alpha of the planned ghost (fingers, disk mark, force arrows)."""
WORKSPACE_ALPHA = 0.18
"""Alpha of the filled workspace cones (their edges are drawn at EDGE_ALPHA)."""
EDGE_ALPHA = 0.9

CURVE = {"phi": DISK_MARK, "theta1": FINGER[1], "theta2": FINGER[2]}
"""Plot colour of each angle (paper Fig. 5): the disk's mark, and each finger's own colour."""


def with_alpha(rgba: RGBA, alpha: float) -> RGBA:
    """The same colour with another alpha."""
    return (rgba[0], rgba[1], rgba[2], alpha)


def lighter(rgba: RGBA, amount: float = 0.55) -> RGBA:
    """The colour mixed toward white by `amount` (0: unchanged, 1: white)."""
    return tuple(c + (1.0 - c) * amount for c in rgba[:3]) + (rgba[3],)


def rgba8(rgba: RGBA) -> tuple[int, int, int, int]:
    """0..255 integer RGBA (Rerun)."""
    return tuple(int(round(255 * c)) for c in rgba)


def hex_rgb(rgba: RGBA) -> str:
    """'#rrggbb' (matplotlib)."""
    return "#" + "".join(f"{int(round(255 * c)):02x}" for c in rgba[:3])


def mjcf_rgba(rgba: RGBA) -> str:
    """The 'r g b a' attribute string of MJCF."""
    return " ".join(f"{c:g}" for c in rgba)
