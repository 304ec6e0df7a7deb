"""Data passed from the MuJoCo replay to the metrics and the loggers (a contract inside validate/)."""

from __future__ import annotations

import dataclasses

import numpy as np

from graspgait.models.state import CONTACT_FORCE_NAMES, INPUT_NAMES, STATE_NAMES
from graspgait.planner.planfile import html_table, import_pandas


@dataclasses.dataclass(frozen=True)
class ContactEvent:
    """A contact between a finger tip and the disk began ("make") or ended ("break")."""

    time_s: float
    finger: int  # 1 or 2
    kind: str  # "make" | "break"


@dataclasses.dataclass(frozen=True, eq=False)
class Replay:
    """Time series recorded by one replay of a plan (open loop or tracking), n samples at the simulator
    step; every sample is the simulator's true state (what the controller read is noisier).

    All arrays are plain numpy; the state columns follow planner.result.STATE_NAMES.

    Attributes:
        t: (n,) s, simulated time of each sample (0 .. duration).
        x_sim: (n, 10) simulated state in the plan's convention (phi, phi_dot, r1, theta1, ...).
        x_plan: (n, 10) planned state sampled at t.
        finger_pos_sim: (n, 2, 2) m, world xy of each finger tip centre (finger index 0, 1).
        finger_pos_plan: (n, 2, 2) m, planned world xy of each finger tip centre.
        u: (n, 4) N, the feedforward forces commanded (u1x, u1y, u2x, u2y): open loop the plan's (delayed)
            forces; tracking the feedforward share of each command (the plan's input at the time the
            command acts).
        contact_force_sim: (n, 4) N, force each finger exerts on the disk, world frame (F1x, F1y, F2x, F2y).
        contact_force_plan: (n, 4) N, planned contact force sampled at t.
        in_contact: (n, 2) bool, finger i touches the disk (a MuJoCo contact with negative distance).
        penetration_m: (n, 2) m, penetration depth of each finger (0 when not in contact).
        mode: (n,) int, planned phase index at each sample.
        contact_events: every observed make/break, in time order.
        timestep_s: the simulator step.
        wall_time_s: wall-clock seconds the stepping loop took.
        u_feedback: (n, 4) N, the tracking controller's feedback share of each command (command − `u`,
            u1x, u1y, u2x, u2y order); None for an open-loop (feedforward) replay. The motors' force noise
            and lag act on top of u + u_feedback.
    """

    t: np.ndarray
    x_sim: np.ndarray
    x_plan: np.ndarray
    finger_pos_sim: np.ndarray
    finger_pos_plan: np.ndarray
    u: np.ndarray
    contact_force_sim: np.ndarray
    contact_force_plan: np.ndarray
    in_contact: np.ndarray
    penetration_m: np.ndarray
    mode: np.ndarray
    contact_events: tuple[ContactEvent, ...]
    timestep_s: float
    wall_time_s: float
    u_feedback: np.ndarray | None = None

    def _columns(self) -> dict[str, tuple[np.ndarray, int | None]]:
        """{name: (array, column index or None)} of every series `column` serves."""
        cols: dict[str, tuple[np.ndarray, int | None]] = {"t": (self.t, None), "mode": (self.mode, None)}
        for j, n in enumerate(STATE_NAMES):
            cols[n] = (self.x_sim, j)
        for j, n in enumerate(STATE_NAMES):
            cols[f"{n}_plan"] = (self.x_plan, j)
        for j, n in enumerate(INPUT_NAMES):
            cols[n] = (self.u, j)
        if self.u_feedback is not None:
            for j, n in enumerate(INPUT_NAMES):
                cols[f"{n}_feedback"] = (self.u_feedback, j)
        for j, n in enumerate(CONTACT_FORCE_NAMES):
            cols[n] = (self.contact_force_sim, j)
        for j, n in enumerate(CONTACT_FORCE_NAMES):
            cols[f"{n}_plan"] = (self.contact_force_plan, j)
        for i in (1, 2):
            cols[f"in_contact{i}"] = (self.in_contact, i - 1)
            cols[f"penetration{i}_m"] = (self.penetration_m, i - 1)
        return cols

    @property
    def column_names(self) -> tuple[str, ...]:
        """Every name `column` takes: "t", "mode", the simulated states (`theta1`), the planned ones
        (`theta1_plan`), the feedforward inputs (`u1x`; `u1x_feedback` when tracking), the contact forces
        (`F1x`, `F1x_plan`), `in_contact1`, `penetration1_m` (and finger 2's)."""
        return tuple(self._columns())

    def column(self, name: str) -> np.ndarray:
        """(n,) samples of one series by name (`replay.column("theta1")`, rad); see `column_names`."""
        cols = self._columns()
        if name not in cols:
            raise KeyError(f"unknown column {name!r}; known: {', '.join(cols)}")
        arr, j = cols[name]
        return arr if j is None else arr[:, j]

    def to_pandas(self):
        """Every series as a pandas DataFrame, one column per name of `column_names` (needs pandas)."""
        pd = import_pandas("Replay.to_pandas")
        return pd.DataFrame({n: self.column(n) for n in self.column_names})

    def __repr__(self) -> str:
        kind = "feedforward" if self.u_feedback is None else "tracking"
        return (f"Replay({kind}, {self.t.size} samples of {self.timestep_s * 1e3:g} ms to "
                f"{self.t[-1] if self.t.size else 0.0:g} s, {len(self.contact_events)} contact events)")

    def _repr_html_(self) -> str:
        return html_table("Replay", (
            ("control", "feedforward" if self.u_feedback is None else "tracking"),
            ("samples", f"{self.t.size} at {self.timestep_s * 1e3:g} ms"),
            ("duration", f"{self.t[-1] if self.t.size else 0.0:g} s"),
            ("contact events", ", ".join(f"{e.time_s:.3f} s F{e.finger} {e.kind}" for e in self.contact_events[:8])
             + (" ..." if len(self.contact_events) > 8 else "") or "none"),
            ("max penetration", f"{float(np.max(self.penetration_m, initial=0.0)) * 1e3:.3g} mm"),
            ("wall time", f"{self.wall_time_s:.2f} s")))
