"""Test scaffolding: a physically plausible synthetic plan and replay, for testing the loggers.

Nothing here is planned or simulated: the disk angle is a piecewise cubic through the values the paper
reports for α = 15° (§4.1: finger 2 turns the disk ~14°, finger 1 ~30°, finger 2 completes to 60°),
the contact finger sticks to the disk, the free finger moves to the far edge of its workspace on a
small lift-off arc, and contact forces and inputs follow from Newton's law. The "simulated" replay is
the plan plus a small deterministic perturbation, with contact events a few milliseconds after the
planned switches. Loggers and their tests use it so that they do not depend on the planner or MuJoCo.
"""

from __future__ import annotations

import math

import numpy as np

from graspgait.models.task import Task
from graspgait.models.state import (CONTACT_FORCE_NAMES, FINGER, INPUT_NAMES, NX, PHI, PHI_DOT, STATE_NAMES,
                                    polar_to_cartesian)
from graspgait.planner.interp import hermite_basis
from graspgait.planner.ocp import Status
from graspgait.planner.planfile import Plan
from graspgait.validate.types import ContactEvent, Replay


def _hermite(t: np.ndarray, t0: float, t1: float, y0: float, y1: float, v0: float, v1: float):
    """Cubic Hermite value, first and second derivative on [t0, t1]."""
    h = t1 - t0
    s = (t - t0) / h
    h00, h10, h01, h11 = hermite_basis(s)
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    e00, e10, e01, e11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
    y = h00 * y0 + h10 * h * v0 + h01 * y1 + h11 * h * v1
    dy = (d00 * y0 + d10 * h * v0 + d01 * y1 + d11 * h * v1) / h
    ddy = (e00 * y0 + e10 * h * v0 + e01 * y1 + e11 * h * v1) / h**2
    return y, dy, ddy


def _bump(t: np.ndarray, t0: float, t1: float, c: float):
    """c·(4τ(1−τ))² lift-off arc with its derivatives (zero value and slope at both ends)."""
    h = t1 - t0
    s = (t - t0) / h
    g = 4 * s * (1 - s)
    dg = 4 * (1 - 2 * s) / h
    ddg = -8 / h**2
    return c * g**2, c * 2 * g * dg, c * 2 * (dg**2 + g * ddg)


def synthetic_plan(task: Task | None = None, knots_per_phase: int = 41,
                   switch_times: tuple[float, ...] = (3.22, 7.01)) -> Plan:
    """A Plan shaped like the paper's Figure 5 for the default two-switch task."""
    task = task or Task()
    assert task.n_switches == len(switch_times)
    R, rc, alpha = task.disk_radius_m, task.contact_radius_m, task.workspace_half_angle_rad
    k = R / rc  # sticking: rc·dθ = R·dφ
    T = task.duration_s
    bounds = [0.0, *switch_times, T]
    n_ph = len(bounds) - 1
    # disk angle at the switches: first phase ~alpha·(1-ε), later phases ~2·alpha, last phase the rest
    phi_sw = [0.0]
    for i in range(n_ph - 1):
        phi_sw.append(phi_sw[-1] + (0.93 * alpha if i == 0 else 1.97 * alpha) / k)
    phi_sw.append(task.rotation_rad)
    vel_sw = [0.0] + [0.6 * (phi_sw[i + 1] - phi_sw[i - 1]) / (bounds[i + 1] - bounds[i - 1])
                      for i in range(1, n_ph)] + [0.0]

    rows_t, rows_x, rows_ph, rows_u, rows_f = [], [], [], [], []
    theta = [0.0, math.pi]  # current angles of fingers 1 and 2
    m = task.finger_mass_kg
    for i in range(n_ph):
        t0, t1 = bounds[i], bounds[i + 1]
        tt = np.linspace(t0, t1, knots_per_phase)
        phi, dphi, ddphi = _hermite(tt, t0, t1, phi_sw[i], phi_sw[i + 1], vel_sw[i], vel_sw[i + 1])
        c = task.contact_finger(i) - 1  # contact finger index 0/1
        f = 1 - c
        th_c = theta[c] + k * (phi - phi_sw[i])
        dth_c, ddth_c = k * dphi, k * ddphi
        # free finger: to the lower edge of its cone, or back towards the middle, or to the upper edge
        centre = 0.0 if f == 0 else math.pi
        if i == n_ph - 1:
            target = centre + 0.97 * alpha if f == 0 else centre + 0.1 * alpha
        elif i == n_ph - 2 and f == 1:
            target = centre - 0.1 * alpha
        else:
            target = centre - 0.98 * alpha
        vs = 0.0 if i == 0 else k * vel_sw[i]
        ve = k * vel_sw[i + 1]
        th_f, dth_f, ddth_f = _hermite(tt, t0, t1, theta[f], target, vs, ve)
        r_f, dr_f, ddr_f = _bump(tt, t0, t1, 2 * task.clearance_m)
        r_f = r_f + rc
        x = np.zeros((tt.size, NX))
        x[:, PHI], x[:, PHI_DOT] = phi, dphi
        cols = {c: (np.full_like(tt, rc), th_c, np.zeros_like(tt), dth_c),
                f: (r_f, th_f, dr_f, dth_f)}
        for j in (0, 1):
            x[:, FINGER[j + 1].polar] = np.column_stack(cols[j])
        # contact force of the contact finger on the disk: inward normal + tangential for the torque
        tc = th_c
        e_r = np.stack([np.cos(tc), np.sin(tc)], 1)
        e_t = np.stack([-np.sin(tc), np.cos(tc)], 1)
        normal = task.min_normal_force_N + 1.5 + 0.5 * np.sin(math.pi * (tt - t0) / (t1 - t0))
        tang = task.disk_inertia_kgm2 * ddphi / R
        F = -normal[:, None] * e_r + tang[:, None] * e_t
        force = np.zeros((tt.size, 4))
        force[:, FINGER[c + 1].f] = F
        # finger accelerations in polar form → inputs u = m·a + F (finger feels −F from the disk)
        u = np.zeros((tt.size, 4))
        for j, (r, th, dr, dth, ddr, ddth) in (
                (c, (np.full_like(tt, rc), th_c, 0 * tt, dth_c, 0 * tt, ddth_c)),
                (f, (r_f, th_f, dr_f, dth_f, ddr_f, ddth_f))):
            ar = ddr - r * dth**2
            at = r * ddth + 2 * dr * dth
            a = np.stack([ar * np.cos(th) - at * np.sin(th), ar * np.sin(th) + at * np.cos(th)], 1)
            u[:, FINGER[j + 1].u] = m[j] * a + force[:, FINGER[j + 1].f]
        theta = [float(th_c[-1]) if c == 0 else float(th_f[-1]), float(th_c[-1]) if c == 1 else float(th_f[-1])]
        rows_t.append(tt)
        rows_x.append(x)
        rows_ph.append(np.full(tt.size, i))
        rows_u.append(u)
        rows_f.append(force)
    return Plan(status=Status.SOLVED, message="synthetic", task=task,
                     switch_times=np.asarray(switch_times, float), t=np.concatenate(rows_t),
                     phase=np.concatenate(rows_ph), x=np.vstack(rows_x), u=np.vstack(rows_u),
                     contact_force=np.vstack(rows_f), cost=0.0,
                     solver={"name": "synthetic", "status": "solved", "iterations": 0, "solve_time_s": 0.0,
                             "transcription": "none", "elements_per_phase": knots_per_phase - 1},
                     max_violation=0.0)


def synthetic_replay(plan: Plan, timestep_s: float = 1e-3) -> Replay:
    """A Replay of `plan` at `timestep_s`: the plan plus a small deterministic tracking error."""
    task = plan.task
    T = task.duration_s
    n = int(round(T / timestep_s)) + 1
    t = np.arange(n) * timestep_s
    x_plan = np.stack([plan.sample(s, t) for s in STATE_NAMES], 1)
    f_plan = np.stack([plan.sample(s, t) for s in CONTACT_FORCE_NAMES], 1)
    u = np.stack([plan.sample(s, t) for s in INPUT_NAMES], 1)
    ramp = t / T
    x_sim = x_plan.copy()
    x_sim[:, PHI] += 4e-4 * ramp * np.sin(2.1 * t)             # φ error up to ~0.02°
    x_sim[:, PHI_DOT] += 4e-4 * (ramp * 2.1 * np.cos(2.1 * t) + np.sin(2.1 * t) / T)
    for j in (0, 1):
        fc = FINGER[j + 1]
        x_sim[:, fc.r] -= 5e-5                            # tips sink 0.05 mm
        x_sim[:, fc.theta] += 3e-4 * ramp * np.sin(1.3 * t + j)
        x_sim[:, fc.theta_dot] += 3e-4 * (ramp * 1.3 * np.cos(1.3 * t + j) + np.sin(1.3 * t + j) / T)
    mode = np.searchsorted(plan.switch_times, t, side="right")
    contact_plan = np.stack([np.array([task.contact_finger(int(p)) == j + 1 for p in range(task.n_switches + 1)])[mode]
                             for j in (0, 1)], 1)
    # observed make/break a few ms after each planned switch (make first, then break: brief double support)
    events = [ContactEvent(0.0, 2, "make")]
    in_contact = contact_plan.copy()
    for i, ts in enumerate(plan.switch_times):
        new = task.contact_finger(i + 1)
        old = task.contact_finger(i)
        t_make, t_break = ts + 0.002 + 0.001 * i, ts + 0.004 + 0.001 * i
        events += [ContactEvent(round(float(t_make), 9), new, "make"), ContactEvent(round(float(t_break), 9), old, "break")]
        win_make = (t >= t_make) & (t < ts + 0.05)
        in_contact[win_make, new - 1] = True
        in_contact[(t >= ts) & (t < t_make), new - 1] = False
        in_contact[(t >= ts) & (t < t_break), old - 1] = True
    f_sim = f_plan * (1 + 0.02 * np.sin(3.0 * t))[:, None] + 0.01 * np.cos(5.0 * t)[:, None]
    f_sim *= np.repeat(in_contact, 2, axis=1)
    pen = np.where(in_contact, 5e-5 + 1e-5 * np.sin(t)[:, None], 0.0)
    fp_sim, fp_plan = polar_to_cartesian(x_sim)[0], polar_to_cartesian(x_plan)[0]
    return Replay(t=t, x_sim=x_sim, x_plan=x_plan, finger_pos_sim=fp_sim, finger_pos_plan=fp_plan, u=u,
                  contact_force_sim=f_sim, contact_force_plan=f_plan, in_contact=in_contact, penetration_m=pen,
                  mode=mode.astype(int), contact_events=tuple(events), timestep_s=timestep_s, wall_time_s=0.1)
