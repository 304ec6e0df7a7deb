"""The tracking controller: `Controller.step(j, readings) -> (command, feedforward)`, once per tick.

It knows the plan, the nominal task and its design (`validate.control`: the bench specification, the
margins and the gains derived from them); it never sees the simulator's state or the trial's
perturbation, only the bench's readings (`validate.bench.Readings`). docs/bench.md describes it.

- Estimation: a steady-state Kalman filter per finger axis on [position, rate, bias] (input: the
  command in effect minus the load cell's force, over the mass) and one for the disk (input: the load
  cells' torque over the inertia); a least-squares rim model r(β) − (R+ρ) = δR + e_x cos β + e_y sin β
  (information form, the machining tolerances as its prior) fed by both fingers at t = 0 and by every
  holding finger's measured radius. Estimates are predicted to the time the command acts, and the
  plan is sampled there.
- Modes per finger, switched on sensed events with timeouts:
  HOLD    force control in contact: the normal force (the plan's, the floor, what the weakest friction
          cone needs, the press while the other lands, the landing push) along the measured radial
          direction, no position feedback normal to the rim; tangentially the holder supplies the
          plan's force on the disk plus the disk-angle PD, a co-holder only its own mass with the rim;
  RELEASE a decisive outward pull, no position feedback, until the touch is off and the tip is clear,
          or a timeout;
  FREE    PD on the estimated state around the plan (its angle shifted with the disk's angle error),
          kept a hover height above the estimated rim; the landing push (a pure force toward the axis)
          from √(2h/a) before the aimed touch until the latched touch fires.
- Hand-over at each switch: the holder presses harder while the other lands, back to its floor after
  the sensed touch, and is released at the switch (or liftoff_wait_s after it without a touch).
"""

from __future__ import annotations

import math

import numpy as np

from graspgait.models.state import FINGER, PHI, PHI_DOT
from graspgait.planner.controls import control_averages, hold_controls
from graspgait.planner.interp import sample_knots
from graspgait.planner.planfile import Plan
from graspgait.validate.control import Control
from graspgait.validate.plansample import sample_plan_states

HOLD, RELEASE, FREE = 0, 1, 2
MODE_NAMES = ("hold", "release", "free")


def _smoothstep(x: float) -> float:
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    return x * x * (3 - 2 * x)


class Controller:
    """One run's controller: its estimates, modes and the plan sampled at each tick's act time."""

    def __init__(self, plan: Plan, control: Control, settle_s: float):
        g, mg, spec = control.gains, control.margins, control.spec
        if g is None:
            raise ValueError("the tracking controller needs a Control with gains (validate.control.resolve_control)")
        self.g, self.mg = g, mg
        task = plan.task
        T = self.T = spec.tick_s
        self.R, self.Rc = task.disk_radius_m, task.contact_radius_m
        self.m = list(task.finger_mass_kg)
        self.I = task.disk_inertia_kgm2
        self.mu = task.friction_coefficient
        d = self.d_act = g.predict_s
        # --- the plan at the time each tick's command acts (held at rest after the end)
        n = self.n_ticks = int(math.ceil((task.duration_s + settle_s) / T)) + 2
        ta = np.arange(n) * T + d
        tc = np.minimum(ta, task.duration_s)
        after = ta > task.duration_s
        x = sample_plan_states(plan, tc)
        x[after] = np.asarray(plan.x[-1], float)
        x[np.ix_(after, [PHI_DOT] + [FINGER[i].r_dot for i in (1, 2)] + [FINGER[i].theta_dot for i in (1, 2)])] = 0.0
        u = control_averages(plan, ta, T)
        u[after] = hold_controls(plan)
        F = sample_knots(plan.t, plan.contact_force, tc)
        Fn, Ft = np.zeros((n, 2)), np.zeros((n, 2))
        for k, i in enumerate((1, 2)):
            f = FINGER[i]
            c, s = np.cos(x[:, f.theta]), np.sin(x[:, f.theta])
            Fn[:, k] = -(F[:, f.fx] * c + F[:, f.fy] * s)
            Ft[:, k] = -F[:, f.fx] * s + F[:, f.fy] * c
        Fn[after] = task.min_normal_force_N
        Ft[after] = 0.0
        phase = np.asarray(plan.phase)[np.clip(np.searchsorted(np.asarray(plan.t), tc, side="right") - 1,
                                               0, len(plan.t) - 1)]
        holder = np.array([task.contact_finger(int(p)) for p in phase])
        holder[after] = 0  # both hold after the end
        self.t_act = ta.tolist()
        self.x_plan = x.tolist()
        self.u_plan = u.tolist()
        self.Fn_p = Fn.tolist()
        # the plan's tangential force on the disk (whichever finger the plan has holding): the holder
        # supplies it, whoever that is at the moment (a hand-over need not coincide with the plan's switch)
        self.Ft_tot = Ft.sum(axis=1).tolist()
        self.plan_holder = holder.tolist()
        self.phi_dd = np.gradient(x[:, PHI_DOT], T).tolist()
        self.theta_cols = [(FINGER[i].r, FINGER[i].theta, FINGER[i].r_dot, FINGER[i].theta_dot) for i in (1, 2)]
        self.x0 = list(self.x_plan[0])
        # --- gains and constants
        self.kp_f, self.kd_f = list(g.kp_N_per_m), list(g.kd_N_s_per_m)
        self.M_eff = list(g.effective_mass_kg)
        self.F_floor = g.normal_force_floor_N
        self.F_pull = list(g.release_pull_N)
        self.kp_phi, self.kd_phi = g.angle_bandwidth_rad_s**2, 2 * g.angle_bandwidth_rad_s
        self.Kf, self.Kd = list(g.finger_filter_gain), list(g.disk_filter_gain)
        self.Pf_pp = g.finger_filter_sigma_m**2
        self.cone = mg.friction_usage * spec.friction_low_factor * self.mu
        self.clear_m = mg.release_clear_sigmas * spec.position_noise_m
        kb = 1 + (spec.loop_delay_s + spec.actuator_lag_s) / T   # ticks back to the command in effect
        self.k0 = int(kb)
        self.kw = kb - self.k0
        self.extra_gap = (mg.land_gap_sigmas - mg.hover_sigmas) / mg.hover_sigmas  # 2σ, in hover heights (3σ)
        self.approach_cut = 1 - mg.approach_position_ratio**2
        # --- the rim model, information form with the tolerance prior
        s_dr, s_e = g.rim_prior_sigma_m
        self.sig_rim_prior2 = s_dr**2 + s_e**2
        self.rimA = np.diag([1 / s_dr**2, 1 / s_e**2, 1 / s_e**2])
        self.rimb = np.zeros(3)
        self.rim_w = g.rim_sample_weight_per_m2
        self.rim_acc = [0.0] * 9          # pending Σ w h hᵀ (6 unique) and Σ w h r (3)
        self.rim_pending = 0
        self.rim_par = [0.0, 0.0, 0.0]
        self.rim_cov = np.linalg.inv(self.rimA).tolist()
        # --- schedule: landings (t, landing finger, lifting finger or None)
        self.landings = [(float(ts), task.contact_finger(j), 3 - task.contact_finger(j))
                         for j, ts in enumerate(plan.switch_times, start=1)]
        self.landings.append((float(task.duration_s), 3 - task.contact_finger(task.n_switches), None))
        self.next_land = [None, self._first_landing(1, 0), self._first_landing(2, 0)]
        self.released: set[int] = set()
        self.last_land = [None, -1, -1]
        self.push_a = [None, None, None]      # the push of the landing under way (m/s²), per finger 1, 2
        self.land_a = [None, None, None]      # ... of the last landing (held as the landing push)
        # --- state (per finger lists are indexed by the finger number 1, 2)
        self.p = [0.0] * 4
        self.v = [0.0] * 4
        self.b = [0.0] * 4
        self.phi = self.phid = self.phib = 0.0
        self.mode = [None, RELEASE, HOLD]
        self.holder = 2
        self.cmd_hist = [[0.0] * 4 for _ in range(self.k0 + 2)]
        self.started = False
        self.touch_time = [None, None, None]
        self.release_start = [None, 0.0, None]
        self.release_r = [None, None, None]
        self.dep = [None, None, None]
        self.e_phi0 = 0.0
        self.e_th0 = [0.0, 0.0]

    def _first_landing(self, i: int, start: int) -> int:
        k = start
        while k < len(self.landings) and self.landings[k][1] != i:
            k += 1
        return k

    # ------------------------------------------------------------------ rim model
    def _rim_measure(self, r: float, beta: float) -> None:
        c, s = math.cos(beta), math.sin(beta)
        w = self.rim_w
        a = self.rim_acc
        y = r - self.Rc
        a[0] += w; a[1] += w * c; a[2] += w * s; a[3] += w * c * c; a[4] += w * c * s; a[5] += w * s * s  # noqa: E702
        a[6] += w * y; a[7] += w * c * y; a[8] += w * s * y  # noqa: E702
        self.rim_pending += 1

    def _rim_fold(self) -> None:
        a = self.rim_acc
        self.rimA += np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])
        self.rimb += np.array(a[6:9])
        self.rim_acc = [0.0] * 9
        self.rim_pending = 0
        C = np.linalg.inv(self.rimA)
        self.rim_cov = C.tolist()
        self.rim_par = (C @ self.rimb).tolist()

    def _rim(self, beta: float) -> tuple[float, float]:
        """(estimated tip-centre radius at contact at body angle β, its σ²)."""
        c, s = math.cos(beta), math.sin(beta)
        d = self.rim_par
        C = self.rim_cov
        var = (C[0][0] + 2 * c * C[0][1] + 2 * s * C[0][2] + c * c * C[1][1] + 2 * c * s * C[1][2] + s * s * C[2][2])
        return self.Rc + d[0] + d[1] * c + d[2] * s, var

    def _hover(self, var: float) -> float:
        return max(self.mg.hover_min_m, self.mg.hover_sigmas * math.sqrt(var + self.Pf_pp))

    # ------------------------------------------------------------------ estimation
    def _estimate(self, rd) -> None:
        T = self.T
        pos, vel, frc = rd.pos, rd.vel, rd.force
        if not self.started:
            self.p, self.v = list(pos), list(vel)
            self.phi, self.phid = rd.phi, rd.phi_dot
            return
        k0, w = self.k0, self.kw
        h0, h1 = self.cmd_hist[-k0], self.cmd_hist[-k0 - 1]
        K00, K01, K10, K11, K20, K21 = self.Kf
        p, v, b = self.p, self.v, self.b
        m = self.m
        for ax in range(4):
            a = ((1 - w) * h0[ax] + w * h1[ax] - frc[ax]) / m[ax >> 1] + b[ax]
            pp = p[ax] + v[ax] * T + 0.5 * a * T * T
            vp = v[ax] + a * T
            ip, iv = pos[ax] - pp, vel[ax] - vp
            p[ax] = pp + K00 * ip + K01 * iv
            v[ax] = vp + K10 * ip + K11 * iv
            b[ax] += K20 * ip + K21 * iv
        tq = 0.0
        R = self.R
        for k in range(2):
            th = math.atan2(p[2 * k + 1], p[2 * k])
            tq += R * (-frc[2 * k] * math.sin(th) + frc[2 * k + 1] * math.cos(th))
        ad = tq / self.I + self.phib
        php = self.phi + self.phid * T + 0.5 * ad * T * T
        pdp = self.phid + ad * T
        i1, i2 = rd.phi - php, rd.phi_dot - pdp
        K00, K01, K10, K11, K20, K21 = self.Kd
        self.phi = php + K00 * i1 + K01 * i2
        self.phid = pdp + K10 * i1 + K11 * i2
        self.phib += K20 * i1 + K21 * i2

    # ------------------------------------------------------------------ the tick
    def step(self, j: int, rd) -> tuple[list, list]:
        """Command (world forces u1x, u1y, u2x, u2y) for tick j from its readings, and the feedforward
        share of it (the plan's input averaged over the tick at the time the command acts)."""
        mg = self.mg
        self._estimate(rd)
        jj = j if j < self.n_ticks else self.n_ticks - 1
        ta = self.t_act[jj]
        xp = self.x_plan[jj]
        d = self.d_act
        R, Rc = self.R, self.Rc
        phi_a = self.phi + self.phid * d
        phid_a = self.phid
        if not self.started:
            self.started = True
            self.e_phi0 = self.phi - self.x0[PHI]
            for k in (0, 1):
                px, py = self.p[2 * k], self.p[2 * k + 1]
                th = math.atan2(py, px)
                self.e_th0[k] = th - self.x0[self.theta_cols[k][1]]
                self._rim_measure(math.hypot(px, py), th - self.phi)
            self.release_r[1] = math.hypot(self.p[0], self.p[1])
            self._rim_fold()
        elif self.rim_pending >= mg.rim_update_ticks:
            self._rim_fold()
        xb = ta / mg.angle_blend_s
        wb = 1 - _smoothstep(xb)
        wbd = (-6 * xb * (1 - xb) / mg.angle_blend_s) if xb < 1 else 0.0
        e_phi = phi_a - (xp[PHI] + self.e_phi0 * wb)
        e_phid = phid_a - (xp[PHI_DOT] + self.e_phi0 * wbd)
        rim_acc = R * self.phi_dd[jj]
        ff = self.u_plan[jj]
        cmd = [0.0] * 4
        touch = rd.touch
        p, v = self.p, self.v
        landings = self.landings
        for k in (0, 1):
            i = k + 1
            m = self.m[k]
            px, py = p[2 * k] + v[2 * k] * d, p[2 * k + 1] + v[2 * k + 1] * d
            r_hat = math.hypot(px, py)
            c, s = px / r_hat, py / r_hat
            tch = touch[k]
            mode = self.mode[i]
            li = self.next_land[i]
            land = landings[li] if li < len(landings) else None
            # ---------------- transitions
            if mode == FREE:
                if tch and land is not None and ta > land[0] - mg.touch_window_s:
                    mode = HOLD
                    self.touch_time[i] = ta
                    self.last_land[i] = li
                    self.land_a[i] = self.push_a[i]
                    self.push_a[i] = None
                    self.next_land[i] = self._first_landing(i, li + 1)
                    if self.holder is None:
                        self.holder = i
            elif mode == RELEASE:
                clear = r_hat - (self.release_r[i] or r_hat)
                if (not tch and clear >= self.clear_m) or ta - self.release_start[i] > mg.release_timeout_s:
                    mode = FREE
                    rim, _ = self._rim(math.atan2(py, px) - phi_a)
                    self.dep[i] = (ta, r_hat - rim)
                    if self.holder is None and self.mode[3 - i] == HOLD:
                        self.holder = 3 - i
            elif mode == HOLD and self.holder == i:
                o = 3 - i
                # the switch at which this finger hands over: the other finger's latest/next landing
                for idx in (self.last_land[o], self.next_land[o]):
                    if 0 <= idx < len(landings) and landings[idx][2] == i and idx not in self.released:
                        ts, L, _ = landings[idx]
                        if abs(ta - ts) > mg.handover_window_s:
                            continue
                        tt = self.touch_time[L]
                        touched = self.mode[L] == HOLD and tt is not None and abs(tt - ts) < mg.touch_window_s
                        if ta >= ts and ((touched and ta >= tt + mg.release_ramp_s) or ta >= ts + mg.liftoff_wait_s):
                            mode = RELEASE
                            self.released.add(idx)
                            self.release_start[i] = ta
                            self.release_r[i] = r_hat
                            self.holder = L if touched else None
                        break
            self.mode[i] = mode
            # ---------------- commands
            if mode == HOLD:
                tt = self.touch_time[i]
                if tch and (tt is None or ta - tt > mg.landing_push_s):
                    pr = rd.pos
                    self._rim_measure(math.hypot(pr[2 * k], pr[2 * k + 1]),
                                      math.atan2(pr[2 * k + 1], pr[2 * k]) - rd.phi)
                is_holder = self.holder == i
                ph = self.plan_holder[jj]
                fn = self.F_floor
                if ph == i or ph == 0:
                    fn = max(fn, self.Fn_p[jj][k])
                if is_holder:   # own mass with the rim + the plan's force on the disk + angle feedback
                    fb = -self.M_eff[k] * R * (self.kp_phi * e_phi + self.kd_phi * e_phid)
                    ft = self.Ft_tot[jj] + fb * (self.I / R**2) / self.M_eff[k]
                    ut = m * rim_acc + self.Ft_tot[jj] + fb
                else:           # a co-holder carries its own mass only
                    ut = m * rim_acc
                    ft = 0.0
                # the weakest friction cone, used at most to friction_usage
                fn = max(fn, abs(ft) / self.cone)
                if tt is not None and ta - tt < mg.landing_push_s + mg.press_ramp_s:
                    gl = 1 - _smoothstep((ta - tt - mg.landing_push_s) / mg.press_ramp_s)
                    fn = max(fn, m * (self.land_a[i] or mg.land_accel_m_s2) * gl)
                if is_holder:
                    o = 3 - i
                    lo = self.next_land[o]
                    for idx in (self.last_land[o], lo):
                        if not 0 <= idx < len(landings):
                            continue
                        ts = landings[idx][0]
                        if abs(ts - ta) > mg.handover_window_s:
                            continue
                        hand_over = landings[idx][2] == i
                        t_start = ts - mg.early_s - mg.push_lead_s - mg.press_lead_s - mg.press_ramp_s
                        tto = self.touch_time[o]
                        if self.mode[o] == HOLD and tto is not None and abs(tto - ts) < mg.touch_window_s:
                            if hand_over:  # the other finger has landed: back to the floor before the release
                                gp = 1 - _smoothstep((ta - tto) / mg.release_ramp_s)
                            else:          # the final landing: keep pressing through its landing push
                                gp = 1 - _smoothstep((ta - tto - mg.landing_push_s) / mg.press_ramp_s)
                        elif idx == lo:
                            gp = _smoothstep((ta - t_start) / mg.press_ramp_s)
                        else:
                            gp = 0.0
                        if mg.press_N > fn:
                            fn += (mg.press_N - fn) * gp
                        break
                w = phid_a * R / Rc
                ur = -fn - m * r_hat * w * w
                cmd[2 * k] = ur * c - ut * s
                cmd[2 * k + 1] = ur * s + ut * c
            elif mode == RELEASE:   # a pure outward pull, moving with the rim tangentially
                ur = self.F_pull[k]
                ut = m * rim_acc
                cmd[2 * k] = ur * c - ut * s
                cmd[2 * k + 1] = ur * s + ut * c
            else:  # FREE
                cr, cth, cr_d, cth_d = self.theta_cols[k]
                rp, thp, rdp, thdp = xp[cr], xp[cth], xp[cr_d], xp[cth_d]
                kf = R / Rc
                th_ref = thp + kf * (phi_a - xp[PHI]) + self.e_th0[k] * (1 - _smoothstep(ta / mg.finger_blend_s))
                thd_ref = thdp + kf * (phid_a - xp[PHI_DOT])
                rim, var = self._rim(th_ref - phi_a)
                h, hd = rp - Rc, rdp
                pushing = False
                hov = self._hover(var)
                hg, hgd = hov, 0.0
                dep = self.dep[i]
                if dep is not None:
                    hdep = dep[1] + mg.v_depart_m_s * (ta - dep[0])
                    if hdep < hov:
                        hg, hgd = hdep, mg.v_depart_m_s
                wbl = mg.hover_blend_m
                x = h - hg
                sq = math.sqrt(x * x + wbl * wbl)
                h, hd = hg + 0.5 * (x + sq), hgd + 0.5 * (1 + x / sq) * (hd - hgd)
                # the push meets the reference's height above the estimated rim (h: the smooth max of the
                # plan's clearance and the hover) plus 2σ of what is not known about the rim and the tip
                a_land = max(mg.land_accel_m_s2, mg.land_accel_per_gap_s2 * (h + self.extra_gap * hov))
                if land is not None and ta >= land[0] - mg.early_s - math.sqrt(2 * h / a_land):
                    pushing = True
                    if self.push_a[i] is None:
                        self.push_a[i] = a_land
                r_ref = rim + h
                cth_, sth_ = math.cos(th_ref), math.sin(th_ref)
                vt = r_ref * thd_ref
                kp, kd = self.kp_f[k], self.kd_f[k]
                ex, ey = r_ref * cth_ - px, r_ref * sth_ - py
                ux = ff[2 * k] + kp * ex + kd * (hd * cth_ - vt * sth_ - v[2 * k])
                uy = ff[2 * k + 1] + kp * ey + kd * (hd * sth_ + vt * cth_ - v[2 * k + 1])
                if land is not None and ta >= land[0] - mg.early_s - mg.approach_s:
                    # the approach: what matters at the touch is the tangential *velocity* relative to the
                    # rim, so the tangential position gain drops (a position error of tens of µm is harmless)
                    et = -ex * s + ey * c
                    ux -= self.approach_cut * kp * et * (-s)
                    uy -= self.approach_cut * kp * et * c
                if pushing:  # the landing push: a pure force toward the axis; the tangential loop stays
                    ut = -ux * s + uy * c
                    ur = -m * self.push_a[i] - m * r_hat * thd_ref * thd_ref
                    ux, uy = ur * c - ut * s, ur * s + ut * c
                cmd[2 * k] = ux
                cmd[2 * k + 1] = uy
        self.cmd_hist.append(cmd)
        del self.cmd_hist[0]
        return cmd, ff
