"""Interpolation through plan knots: piecewise linear / zero-order hold, and the cubic Hermite basis."""

from __future__ import annotations

import numpy as np


def hermite_basis(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cubic Hermite basis on s ∈ [0, 1]: y(s) = h00·y0 + h10·h·y0' + h01·y1 + h11·h·y1'.

    Args:
        s: fraction of the interval (any shape).

    Returns:
        (h00, h10, h01, h11), each of s's shape; h is the interval length the slopes are scaled by.
    """
    s = np.asarray(s, float)
    return 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2


def knot_interval(t_knots: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index k of the knot interval [t_k, t_{k+1}] holding each t (clipped to the knots); at a repeated
    knot (a switch) the later interval is chosen, so the new phase applies from the switch on."""
    return np.clip(np.searchsorted(t_knots, t, side="right") - 1, 0, len(t_knots) - 2)


def sample_knots(t_knots: np.ndarray, values: np.ndarray, t: np.ndarray | float, zoh: bool = False) -> np.ndarray:
    """Piecewise-linear (or zero-order-hold) interpolation through knots that may repeat at switches.

    At a repeated knot time (a switch) the later row applies from that time on.

    Args:
        t_knots: (K,) non-decreasing knot times, s.
        values: (K, ...) values at the knots.
        t: query time(s), s; clipped to [t_knots[0], t_knots[-1]].
        zoh: hold the value of knot k on [t_k, t_{k+1}) instead of interpolating.

    Returns:
        (*t.shape, ...) interpolated values.
    """
    t_knots = np.asarray(t_knots, float)
    values = np.asarray(values, float)
    tq = np.clip(np.asarray(t, float), t_knots[0], t_knots[-1])
    k = knot_interval(t_knots, tq)
    dt = t_knots[k + 1] - t_knots[k]
    w = np.where(dt > 0, (tq - t_knots[k]) / np.where(dt > 0, dt, 1.0), 1.0)
    if zoh:
        w = np.where(tq >= t_knots[-1], 1.0, 0.0)
    w = w.reshape(w.shape + (1,) * (values.ndim - 1))
    return (1 - w) * values[k] + w * values[k + 1]


def hermite_sample(t_knots: np.ndarray, x: np.ndarray, xdot: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation through knots with given slopes (at a repeated knot the later
    interval applies).

    Args:
        t_knots: (K,) non-decreasing knot times, s.
        x: (K, n) values; xdot: (K, n) their time derivatives.
        t: (m,) query times, s (clipped to the knots).

    Returns:
        (m, n) interpolated values.
    """
    t_knots = np.asarray(t_knots, float)
    tc = np.clip(np.asarray(t, float), t_knots[0], t_knots[-1])
    k = knot_interval(t_knots, tc)
    h = t_knots[k + 1] - t_knots[k]
    s = np.where(h > 0, (tc - t_knots[k]) / np.where(h > 0, h, 1.0), 1.0)
    h00, h10, h01, h11 = (b[:, None] for b in hermite_basis(s))
    h = h[:, None]
    return h00 * x[k] + h10 * h * xdot[k] + h01 * x[k + 1] + h11 * h * xdot[k + 1]
