"""The paper's Figure 5 (Žefran & Kumar §4.1) as a PNG: plan (solid) against MuJoCo replay (dashed).

Panel (a): φ, θ1 and θ2 − π in degrees; panel (b): φ̇, θ̇1, θ̇2 in deg/s. The abscissa is the paper's
independent variable s: within phase i, s runs linearly from i/(N+1) to (i+1)/(N+1), so the N switches
sit at s_i = i/(N+1) whatever the planned switch times are.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from graspgait.models import palette
from graspgait.models.files import atomic_write_bytes
from graspgait.models.state import FINGER, PHI, PHI_DOT
from graspgait.planner.planfile import Plan
from graspgait.validate.types import Replay


def time_to_s(t: np.ndarray | float, switch_times: np.ndarray, duration: float) -> np.ndarray:
    """Map time t (s) to the paper's s ∈ [0, 1], phase-wise linear with s = i/(N+1) at switch i.

    Args:
        t: time(s), s; clipped to [0, duration].
        switch_times: (N,) increasing switch times inside (0, duration).
        duration: total time, s.

    Returns:
        s, same shape as t.
    """
    bounds = np.concatenate([[0.0], np.asarray(switch_times, float), [float(duration)]])
    n_ph = bounds.size - 1
    tq = np.clip(np.asarray(t, float), 0.0, duration)
    i = np.clip(np.searchsorted(bounds, tq, side="right") - 1, 0, n_ph - 1)
    return (i + (tq - bounds[i]) / (bounds[i + 1] - bounds[i])) / n_ph


# colours per curve: φ, θ1, θ2 (paper order)
_COLOURS = tuple(palette.hex_rgb(palette.CURVE[k]) for k in ("phi", "theta1", "theta2"))


def write_figure5(plan: Plan, replay: Replay, path: str | os.PathLike) -> None:
    """Render Figure 5 for `plan` and its `replay` to the PNG `path` (written atomically)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    fig = Figure(figsize=(8.0, 7.0), dpi=110)
    figure5(plan, replay, ax=fig.subplots(2, 1, sharex=True))
    fig.suptitle(f"Figure 5: α = {np.degrees(plan.task.workspace_half_angle_rad):.0f}°, modes "
                 f"{'–'.join(plan.modes)}, solid = plan, dashed = MuJoCo replay", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(Path(path), buf.getvalue())


def figure5(plan: Plan, report=None, ax=None):
    """Draw the paper's Figure 5 for `plan` (solid) and, if given, its replay (dashed) into Matplotlib axes.

    Args:
        plan: the plan.
        report: a `Report` of a replay of this plan, or a `Replay` (None: the plan alone).
        ax: two Axes (angles, then velocities), e.g. `fig.subplots(2, 1, sharex=True)`; None: a new
            figure (through pyplot, so a notebook shows it).

    Returns:
        The two Axes drawn into.
    """
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(2, 1, sharex=True, figsize=(8.0, 7.0))
    ax_a, ax_b = ax
    replay = getattr(report, "replay", report)
    task = plan.task
    T = task.duration_s
    sw = np.asarray(plan.switch_times, float)
    n = sw.size
    s_plan = time_to_s(plan.t, sw, T)  # the plan at its own knots: exact piecewise-linear curves
    xp = plan.x
    f1, f2 = FINGER[1], FINGER[2]
    angle_cols = ((PHI, r"$\varphi$", 0.0), (f1.theta, r"$\theta_1$", 0.0), (f2.theta, r"$\theta_2-\pi$", np.pi))
    rate_cols = ((PHI_DOT, r"$\dot\varphi$"), (f1.theta_dot, r"$\dot\theta_1$"), (f2.theta_dot, r"$\dot\theta_2$"))
    if replay is not None:  # decimated to ≤ 2000 points
        step = max(1, replay.t.size // 2000)
        idx = np.arange(0, replay.t.size, step)
        if idx[-1] != replay.t.size - 1:
            idx = np.append(idx, replay.t.size - 1)
        s_sim = time_to_s(replay.t[idx], sw, T)
        xs = replay.x_sim[idx]
    for (j, label, off), c in zip(angle_cols, _COLOURS):
        ax_a.plot(s_plan, np.degrees(xp[:, j] - off), color=c, lw=1.8, label=f"{label} plan")
        if replay is not None:
            ax_a.plot(s_sim, np.degrees(xs[:, j] - off), color=c, lw=1.4, ls="--", label=f"{label} MuJoCo")
    for (j, label), c in zip(rate_cols, _COLOURS):
        ax_b.plot(s_plan, np.degrees(xp[:, j]), color=c, lw=1.8, label=f"{label} plan")
        if replay is not None:
            ax_b.plot(s_sim, np.degrees(xs[:, j]), color=c, lw=1.4, ls="--", label=f"{label} MuJoCo")
    a_deg = np.degrees(task.workspace_half_angle_rad)
    for ax in (ax_a, ax_b):
        for i in range(1, n + 1):
            ax.axvline(i / (n + 1), color="0.4", lw=0.9, ls=":")
        ax.grid(True, alpha=0.3)
        ax.set_xlim(0.0, 1.0)
    for i, ts in enumerate(sw, start=1):
        ax_a.annotate(f"$t_{i}$ = {ts:.2f} s", xy=(i / (n + 1), 1.0), xycoords=("data", "axes fraction"),
                      xytext=(3, -12), textcoords="offset points", fontsize=8, color="0.3")
    ax_a.axhline(a_deg, color="0.6", lw=0.8, ls="-.")
    ax_a.axhline(-a_deg, color="0.6", lw=0.8, ls="-.")
    ax_a.text(0.005, -a_deg, f" workspace edge ±α = ±{a_deg:.0f}°", va="bottom", fontsize=7, color="0.45")
    ax_a.set_ylabel("angle (deg)")
    ax_a.set_title(r"(a) angles $\varphi$, $\theta_1$, $\theta_2-\pi$", fontsize=10)
    ax_b.set_ylabel("angular velocity (deg/s)")
    ax_b.set_title(r"(b) velocities $\dot\varphi$, $\dot\theta_1$, $\dot\theta_2$", fontsize=10)
    ax_b.set_xlabel(f"s (phase-wise scaled time; switches at s = i/{n + 1})")
    ax_a.legend(fontsize=7, ncol=3, loc="lower right", framealpha=0.85)
    ax_b.legend(fontsize=7, ncol=3, loc="lower right", framealpha=0.85)
    return ax_a, ax_b
