"""A solved plan must agree with itself: its x follows from its u for its task, its contact forces are the
ones its x and u imply, its fingers in contact sit on the rim, and its recorded cost and violation are
the ones its numbers give. The plan reader runs these checks (`graspgait.planner.planfile`); numpy only.

The checks are the transcription's own, on the points the planner exported (docs/formats.md, "What a
reader refuses"):

- Trapezoid (one exported point per element): at each pair of consecutive knots of a phase the
  trapezoid defect x₁ − x₀ − Δt/2·(f₀ + f₁), f = ẋ(x, u, F) of `models.dynamics` for the plan's task.
- Hermite–Simpson (`export_points_per_element` = r, even): per element, the Simpson defect
  x_b − x_a − Δt/6·(f_a + 4 f_m + f_b) and the Hermite midpoint defect x_m − (x_a + x_b)/2 − Δt/8·(f_a − f_b)
  (a, m, b: the element's first, middle and last exported point); every other exported point must lie on
  the element's cubic (states, slopes Δt·f at its ends) and on its quadratics (inputs, contact forces),
  as the planner exports them, and at its equal share of the element's time.
- Each defect component within `defect_tolerance`: SOLVED_VIOLATION_TOL, the most any constraint row
  of a plan the planner calls solved may be violated, twice over (once for the row itself, once for the
  exported midpoint standing in for the solver's own midpoint variable), plus the round-off of
  evaluating the row again (64 ulp of its terms). Plans the planner writes stay below a hundredth of it
  (measured on varied tasks, both transcriptions: docs/formats.md).
- Contact forces at every knot (the transcription's own points: knots, and for Hermite–Simpson each
  element's ends) equal the sticking force of `models.dynamics` for the contact finger and zero for the
  free finger (the planner derives them from x and u), within the same tolerance scaled by the force.
- The finger in contact sits on the rim, r = R + ρ, with no radial speed and turning with the disk,
  (R + ρ)·θ̇ = R·φ̇, at every point of its phase: imposed where it lands and carried by the dynamics, so a
  phase of n rows may drift by at most (n + 1)·SOLVED_VIOLATION_TOL·(1 + its duration).
- The workspace cones hold at every point (within SOLVED_VIOLATION_TOL).
- The recorded cost equals ½∫|u|² by the transcription's own quadrature (trapezoid or Simpson over the
  exported points; the planner's objective), to round-off; a solved plan's recorded violation is at
  most SOLVED_VIOLATION_TOL.

`check_plan` returns the first failure as one line naming the check and the worst point, or None.
"""

from __future__ import annotations

import math

import numpy as np

from graspgait.models.dynamics import finger_disk_rhs, sticking_contact_force
from graspgait.models.state import CONE_AXIS_RAD, CONTACT_FORCE_NAMES, FINGER, FINGERS, INPUT_NAMES, PHI_DOT, \
    STATE_NAMES
from graspgait.models.task import Task
from graspgait.planner.status import SOLVED_VIOLATION_TOL

TIME_TOL_S = 1e-9
"""Exported times may be off their place in an element by this much times max(1, duration): round-off."""
ROUNDOFF_ULPS = 64.0
"""Round-off allowed when a row is evaluated again, in units of the largest of its terms' magnitudes
times the machine epsilon."""
COST_RTOL = 1e-9
"""The recorded cost may differ from the recomputed quadrature by this fraction (round-off only: both sum
the same terms)."""
_EPS = float(np.finfo(float).eps)


def defect_tolerance(scale: np.ndarray) -> np.ndarray:
    """What a solved plan's recomputed defect may reach, per component, given its terms' magnitudes."""
    return 2.0 * SOLVED_VIOLATION_TOL + ROUNDOFF_ULPS * _EPS * scale


def _forces(task: Task, phase_index: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(4, n) contact forces the planner derives at points of phase `phase_index` from x, u (rows)."""
    return sticking_contact_force(task, x, u, task.contact_finger(phase_index))


def _rhs(task: Task, x: np.ndarray, u: np.ndarray, F: np.ndarray) -> np.ndarray:
    return finger_disk_rhs(task, x, u, F)


def _at(t: np.ndarray, k: int) -> str:
    return f"knot {k} (t = {t[k]:.6g} s)"


def check_plan(task: Task, transcription: str, per_element: int, t: np.ndarray, phase: np.ndarray, x: np.ndarray,
               u: np.ndarray, F: np.ndarray, cost: float, max_violation: float | None,
               margins: dict | None = None) -> str | None:
    """The first disagreement of a solved plan with itself, as one line, or None (see `_check`); numbers
    that overflow or divide by zero in a hostile file count as a disagreement, silently."""
    with np.errstate(all="ignore"):
        return _check(task, transcription, per_element, t, phase, x, u, F, cost, max_violation, margins)


def _bad_is_inf(ratio: np.ndarray) -> np.ndarray:
    """Ratios to a tolerance with NaN (an overflow in a hostile file) as infinitely bad."""
    return np.where(np.isnan(ratio), np.inf, ratio)


def _check(task: Task, transcription: str, per_element: int, t: np.ndarray, phase: np.ndarray, x: np.ndarray,
           u: np.ndarray, F: np.ndarray, cost: float, max_violation: float | None,
           margins: dict | None = None) -> str | None:
    """The first disagreement of a solved plan with itself, as one line, or None.

    Args:
        task: the plan's task; transcription: "trapezoid" or "hermite-simpson"; per_element: exported points
            per element (the planner record's export_points_per_element).
        t: (K,) s; phase: (K,) int; x: (K, 10); u: (K, 4) N; F: (K, 4) N (the plan's contact forces).
        cost: the recorded cost, N²·s; max_violation: the recorded violation (None: not recorded).
        margins: if given, filled with each check's largest value as a fraction of what it allows (1 is
            the limit), for measurements.
    """
    seen = margins if margins is not None else {}

    def note(name: str, ratio: float) -> None:
        seen[name] = max(seen.get(name, 0.0), float(ratio))

    if max_violation is not None and not max_violation <= SOLVED_VIOLATION_TOL:
        return (f"plan key 'max_constraint_violation' is {max_violation:.6g} for a solved plan; a solved plan meets "
                f"every constraint within {SOLVED_VIOLATION_TOL:g} (graspgait reports any more as failed)")
    hs = transcription == "hermite-simpson"
    r = per_element if hs else 1
    if hs and (r < 2 or r % 2):
        return (f"plan key 'planner.export_points_per_element' is {r}: a Hermite–Simpson plan is exported at an even "
                f"number of points per element (its midpoint among them), so it cannot be checked")
    if not hs and per_element != 1:
        return (f"plan key 'planner.export_points_per_element' is {per_element}: a trapezoid plan is exported at its "
                f"knots (1 point per element)")
    Rc, R = task.contact_radius_m, task.disk_radius_m
    total = 0.0
    worst: tuple[float, str] | None = None  # (ratio to tolerance, message) of the largest defect
    starts = np.concatenate([[0], np.flatnonzero(np.diff(phase)) + 1, [len(t)]])
    for j in range(len(starts) - 1):
        idx = np.arange(starts[j], starts[j + 1])
        n = idx.size
        mode = task.modes[j]
        if (n - 1) % r:
            return (f"plan phase {j} ({mode}) has {n} knots: not a whole number of {r}-point elements "
                    f"(planner.export_points_per_element = {r}, transcription {transcription})")
        tj, xj, uj, Fj = t[idx], x[idx].T, u[idx].T, F[idx].T
        T_j = float(tj[-1] - tj[0])
        c, free = task.contact_finger(j), 3 - task.contact_finger(j)
        # the contact finger on the rim, still, turning with the disk (drift bounded by the rows of the phase)
        rows = (n - 1) // r * (2 if hs else 1) * len(STATE_NAMES)
        tol_contact = (rows + 1) * SOLVED_VIOLATION_TOL * (1.0 + T_j)
        fc = FINGER[c]
        for what, err, unit in (
                (f"r{c} - (disk_radius_m + tip_radius_m)", xj[fc.r] - Rc, "m"),
                (f"r{c}_dot", xj[fc.r_dot], "m/s"),
                (f"(R + ρ)·theta{c}_dot - R·phi_dot", Rc * xj[fc.theta_dot] - R * xj[PHI_DOT], "m/s")):
            err = np.where(np.isnan(err), np.inf, err)
            k = int(np.argmax(np.abs(err)))
            note("contact", abs(err[k]) / tol_contact)
            if not abs(err[k]) <= tol_contact:
                return (f"plan key 'x' {_at(t, idx[k])}: {what} = {err[k]:.6g} {unit}, but the modes put finger {c} in "
                        f"contact in phase {j} ({mode}), where it sits on the rim turning with the disk (within "
                        f"{tol_contact:.2g})")
        # workspace cones
        for i in FINGERS:
            off = np.abs(xj[FINGER[i].theta] - CONE_AXIS_RAD[i]) - task.workspace_half_angle_rad
            off = np.where(np.isnan(off), np.inf, off)
            k = int(np.argmax(off))
            note("cone", max(off[k], 0.0) / SOLVED_VIOLATION_TOL)
            if not off[k] <= SOLVED_VIOLATION_TOL:
                return (f"plan key 'x' {_at(t, idx[k])}: theta{i} is {off[k]:.6g} rad outside finger {i}'s workspace "
                        f"cone (±workspace_half_angle_rad about {CONE_AXIS_RAD[i]:.6g} rad)")
        # contact forces at the transcription's points: derived from x and u
        tp = np.arange(0, n, r)
        Fd = _forces(task, j, xj[:, tp], uj[:, tp])
        err = np.abs(Fj[:, tp] - Fd)
        tol = defect_tolerance(np.abs(Fd) + np.abs(Fj[:, tp])) * (1.0 + np.abs(Fd).max(initial=0.0))
        ratio = _bad_is_inf(err / tol)
        q, k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        note("contact_force", ratio[q, k])
        if not ratio[q, k] <= 1.0:
            who = "sticking contact" if CONTACT_FORCE_NAMES[q][1] == str(c) else "free finger (no contact)"
            return (f"plan key 'contact_force' {_at(t, idx[tp[k]])}: {CONTACT_FORCE_NAMES[q]} = {Fj[q, tp[k]]:.6g} N, but "
                    f"the {who} of finger {CONTACT_FORCE_NAMES[q][1]} gives {Fd[q, k]:.6g} N for this x, u and task "
                    f"(its inertia and masses); the planner derives the contact forces from them")
        f = _rhs(task, xj, uj, Fj)
        L = 0.5 * np.sum(uj**2, axis=0)
        if hs:
            a, m, b = np.arange(0, n - 1, r), np.arange(r // 2, n - 1, r), np.arange(r, n, r)
            dt = tj[b] - tj[a]
            simpson = xj[:, b] - xj[:, a] - dt / 6 * (f[:, a] + 4 * f[:, m] + f[:, b])
            s_scale = np.abs(xj[:, b]) + np.abs(xj[:, a]) + dt / 6 * (np.abs(f[:, a]) + 4 * np.abs(f[:, m]) + np.abs(f[:, b]))
            midpoint = xj[:, m] - (xj[:, a] + xj[:, b]) / 2 - dt / 8 * (f[:, a] - f[:, b])
            m_scale = np.abs(xj[:, m]) + (np.abs(xj[:, a]) + np.abs(xj[:, b])) / 2 + dt / 8 * (np.abs(f[:, a]) + np.abs(f[:, b]))
            checks = [("Hermite–Simpson (Simpson) defect", simpson, s_scale, a, b),
                      ("Hermite–Simpson midpoint defect", midpoint, m_scale, a, b)]
            total += float(np.sum(dt / 6 * (L[a] + 4 * L[m] + L[b])))
            # the other exported points: equally spaced in time, on the element's cubic (x) and quadratics (u, F)
            if r > 2:
                pts = a[:, None] + np.arange(1, r)[None, :]
                drift = np.abs(tj[pts] - (tj[a][:, None] + np.arange(1, r)[None, :] / r * dt[:, None]))
                drift = np.where(np.isnan(drift), np.inf, drift)
                k = int(np.argmax(drift))
                note("sub-point time", drift.flat[k] / (TIME_TOL_S * max(1.0, float(t[-1]))))
                if not drift.flat[k] <= TIME_TOL_S * max(1.0, float(t[-1])):
                    return (f"plan key 't' {_at(t, idx[pts.flat[k]])} is {drift.flat[k]:.3g} s off its place in its "
                            f"Hermite–Simpson element (the planner exports {r} equal sub-intervals per element)")
            sub = _off_element(tj, xj, uj, Fj, f, a, b, r)
            if sub is not None:
                ratio_s, q, k, e, what, tol_s = sub
                note("sub-point on element", ratio_s)
                if ratio_s > 1.0:
                    return (f"plan key {what} {_at(t, idx[k])} is off its Hermite–Simpson element by {e:.3g} (beyond "
                            f"the {tol_s:.2g} a solved plan meets: the planner exports each element's cubic states "
                            f"and quadratic inputs and forces)")
        else:
            a, b = np.arange(0, n - 1), np.arange(1, n)
            dt = tj[b] - tj[a]
            trap = xj[:, b] - xj[:, a] - dt / 2 * (f[:, a] + f[:, b])
            scale = np.abs(xj[:, b]) + np.abs(xj[:, a]) + dt / 2 * (np.abs(f[:, a]) + np.abs(f[:, b]))
            checks = [("trapezoid defect", trap, scale, a, b)]
            total += float(np.sum(dt / 2 * (L[a] + L[b])))
        for name, d, scale, a_, b_ in checks:
            ratio = _bad_is_inf(np.abs(d) / defect_tolerance(scale))
            q, e = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            note(name, ratio[q, e])
            if worst is None or ratio[q, e] > worst[0]:
                worst = (float(ratio[q, e]),
                         f"plan key 'x' does not follow from 'u' for this task: the {name} of phase {j} ({mode}) is "
                         f"{d[q, e]:.3g} in {STATE_NAMES[q]} between {_at(t, idx[a_[e]])} and knot {idx[b_[e]]}, beyond "
                         f"the {defect_tolerance(scale)[q, e]:.2g} a solved plan meets")
    if worst is not None and not worst[0] <= 1.0:
        return worst[1]
    note("cost", abs(cost - total) / max(COST_RTOL * max(abs(cost), abs(total)), 1e-12))
    if not math.isclose(cost, total, rel_tol=COST_RTOL, abs_tol=1e-12):
        how = "Simpson" if hs else "trapezoid"
        return (f"plan key 'cost' is {cost:.10g} N²s, but ½∫|u|² of its inputs by the {how} quadrature of its "
                f"transcription is {total:.10g} N²s")
    return None


def _off_element(t, x, u, F, f, a, b, r):
    """(ratio to tolerance, row, point, deviation, key) of the exported point farthest off its element's
    cubic (x: Hermite with slopes Δt·f at the ends) or quadratics (u, F through the ends and the middle),
    or None when the elements have no other points."""
    if r <= 2:
        return None
    sig = np.arange(1, r) / r
    m = a + r // 2
    dt = t[b] - t[a]
    h00, h10, h01, h11 = 2 * sig**3 - 3 * sig**2 + 1, sig**3 - 2 * sig**2 + sig, -2 * sig**3 + 3 * sig**2, sig**3 - sig**2
    l0, lm, l1 = 2 * (sig - 0.5) * (sig - 1), -4 * sig * (sig - 1), 2 * sig * (sig - 0.5)
    pts = a[:, None] + np.arange(1, r)[None, :]  # (elements, r - 1)
    best = None
    for key, vals, want in (
            ("'x'", x, h00[None, None, :] * x[:, a, None] + h10[None, None, :] * (dt * f[:, a])[:, :, None]
             + h01[None, None, :] * x[:, b, None] + h11[None, None, :] * (dt * f[:, b])[:, :, None]),
            ("'u'", u, l0 * u[:, a, None] + lm * u[:, m, None] + l1 * u[:, b, None]),
            ("'contact_force'", F, l0 * F[:, a, None] + lm * F[:, m, None] + l1 * F[:, b, None])):
        got = vals[:, pts]
        dev = np.abs(got - want)
        tol = defect_tolerance(np.abs(got) + np.abs(want))
        ratio = _bad_is_inf(dev / tol)
        q, e, s = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if best is None or ratio[q, e, s] > best[0]:
            best = (float(ratio[q, e, s]), q, int(pts[e, s]), float(dev[q, e, s]), key, float(tol[q, e, s]))
    return best
