"""A bouncing ball on the general multi-phase planner: two impacts, free switch times, a known optimum.

A ball of unit mass is dropped at rest from height h0, bounces twice on the floor y = 0 and rises to
the apex of its third flight. Its state is (y, v), height and vertical velocity; its input is a
vertical force per unit mass a, so that

    ẏ = v,    v̇ = a − g,    J = ½ ∫ a² dt.

Three phases (fall, bounce, bounce) meet at two impacts. Each impact is a switch guarded by y = 0 at
the end of the phase before it, and a reset map through `link_phases(reset=...)`:

    y⁺ = y⁻,    v⁺ = −e·v⁻        (e: coefficient of restitution).

The start is y = h0, v = 0; the end is the apex, v = 0. Two variants:

(a) the final time fixed at the analytic apex time t_f below; the switch times are free;
(b) the final time free (`FreeTime`), the end given by the apex height instead: y = e⁴·h0, v = 0.

The analytic answer. J ≥ 0, and J = 0 exactly when a = 0, so if the passive (uncontrolled) motion
meets every condition it is the optimum. Passive flight has constant acceleration −g:

    fall:      y = h0 − g t²/2 reaches y = 0 at t1 = √(2h0/g), with speed v0 = g·t1 = √(2g·h0);
    bounce 1:  leaves the floor at v = e·v0 and is back (y = 0) after 2e·v0/g:  t2 = t1 + 2e·√(2g·h0)/g;
    bounce 2:  leaves at v = e²·v0 and stops rising (v = 0) after e²·v0/g:    t_f = t2 + e²·√(2g·h0)/g,
               at the height (e²·v0)²/(2g) = e⁴·h0.

So in (a) the passive motion ends with v = 0 exactly at the fixed t_f, and in (b) it ends at height
e⁴·h0 with v = 0; either way it is feasible with J = 0, and it is the only such motion with positive
phase durations: (t1, t2, t_f) above are the planner's answer. A positive minimum phase duration
matters in (b): a second phase of zero length (two resets at one instant, v⁺ = e²·v0) would also
reach the apex e⁴·h0 at zero cost.

The transcribed problem has the same answer, at any element count. Within a phase t is linear in the
planner's s (§3.2), so the passive flight is a quadratic y and a linear v in s: Hermite–Simpson
collocation is exact for cubic states, and the trapezoid rule is exact for the linear v in ẏ = v and
the constant a − g in v̇. The passive motion at the analytic switch times is therefore a feasible point
of the NLP with zero cost, hence its optimum, and the planned times match the analytic ones to the
solver's tolerance. Run from the repository root:

    python examples/bouncing_ball.py [--transcription trapezoid] [--elements N] [--reset-restitution E]

It prints planned and analytic times for both variants and exits non-zero if any differs by more
than `TIME_TOL_S`.
"""

from __future__ import annotations

import argparse
import math
import sys

import casadi as ca
import numpy as np

from graspgait.planner.ocp import FreeTime, OCPResult, Problem, solve

G = 9.81  # m/s², gravity
H0 = 1.0  # m, drop height
E = 0.8  # coefficient of restitution
ELEMENTS = 10  # per phase
MIN_PHASE_S = 0.05  # s: rules out a zero-length bounce (see the docstring)
TIME_TOL_S = 1e-6  # s: the largest difference from an analytic time the script allows
PHASES = ("fall", "bounce", "bounce")


def analytic(h0: float = H0, e: float = E, g: float = G) -> dict:
    """The passive motion's impact times t1, t2 (s), apex time t_final (s), apex height (m), and the
    velocities just before and after each impact (m/s)."""
    v0 = math.sqrt(2 * g * h0)
    t1 = v0 / g
    t2 = t1 + 2 * e * v0 / g
    return {"t1": t1, "t2": t2, "t_final": t2 + e**2 * v0 / g, "apex_height": e**4 * h0,
            "v_minus": (-v0, -e * v0), "v_plus": (e * v0, e**2 * v0)}


def bouncing_ball(h0: float = H0, e: float = E, g: float = G, free_final_time: bool = False,
                  elements: int = ELEMENTS, reset_restitution: float | None = None) -> Problem:
    """The three-phase problem: (a) `free_final_time=False`, t_final fixed at the analytic apex time;
    (b) `free_final_time=True`, t_final free and the apex height imposed.

    `reset_restitution` replaces e in the reset map only (the fixed final time and the apex height stay
    those of e): a wrong model, to see the answer move.
    """
    ref = analytic(h0, e, g)
    e_reset = e if reset_restitution is None else reset_restitution
    t_final = FreeTime(guess=1.2 * ref["t_final"], lower=0.0, upper=10.0 * ref["t_final"]) if free_final_time \
        else ref["t_final"]
    ocp = Problem(["y", "v"], ["a"], [], t_initial=0.0, t_final=t_final, min_phase_duration=MIN_PHASE_S)

    def flight(x, u, z):
        return ca.vertcat(x[1], u[0] - g)

    def effort(x, u, z):
        return 0.5 * u[0] ** 2

    phases = [ocp.add_phase(name, flight, effort, elements=elements) for name in PHASES]
    # each impact: the floor is reached at the end of the phase before it
    for ph in phases[:-1]:
        ph.subject_to_end("impact", lambda pt: pt["y"])
    ocp.link_phases(reset=lambda j, x: ca.vertcat(x[0], -e_reset * x[1]))
    ocp.subject_to_initial(lambda pt: ca.vertcat(pt["y"] - h0, pt["v"]))
    if free_final_time:
        ocp.subject_to_final(lambda pt: ca.vertcat(pt["y"] - e**4 * h0, pt["v"]), name="apex")
    else:
        ocp.subject_to_final(lambda pt: pt["v"], name="apex")
    # A rough guess, far from the answer: straight lines between the phases' end heights, the velocity
    # of that line, no force, and equal phases
    peak1, peak2 = e**2 * h0, e**4 * h0
    v_fall = math.sqrt(2 * g * h0)
    guesses = [(h0, 0.0, -v_fall), (0.0, peak1, e * v_fall), (0.0, peak2, e**2 * v_fall)]
    for ph, (y_a, y_b, v) in zip(phases, guesses):
        ph.set_guess(lambda tau, y_a=y_a, y_b=y_b, v=v: (
            np.column_stack([y_a + (y_b - y_a) * tau, np.full(tau.size, 0.5 * v)]),
            np.zeros((tau.size, 1)), np.zeros((tau.size, 0))))
    return ocp


def plan(free_final_time: bool = False, transcription: str = "hermite-simpson", elements: int = ELEMENTS,
         **kwargs) -> OCPResult:
    """Solve one variant (keyword arguments go to `bouncing_ball`)."""
    return solve(bouncing_ball(free_final_time=free_final_time, elements=elements, **kwargs), transcription)


def differences(r: OCPResult, ref: dict | None = None) -> dict:
    """Planned minus analytic: t1, t2 and t_final, s."""
    ref = analytic() if ref is None else ref
    return {"t1": r.switch_times[0] - ref["t1"], "t2": r.switch_times[1] - ref["t2"],
            "t_final": r.t_final - ref["t_final"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transcription", default="hermite-simpson", choices=("hermite-simpson", "trapezoid"))
    ap.add_argument("--elements", type=int, default=ELEMENTS, help="elements per phase")
    ap.add_argument("--reset-restitution", type=float, default=None, metavar="E",
                    help=f"model the impacts with this restitution instead of {E} (the analytic answer "
                         f"stays that of {E}: the check then fails)")
    args = ap.parse_args(argv)
    ref = analytic()
    print(f"bouncing ball: h0 = {H0} m, e = {E}, g = {G} m/s², {args.transcription} × {args.elements} "
          f"elements/phase" + ("" if args.reset_restitution is None else
                               f", impacts modelled with e = {args.reset_restitution}"))
    worst = 0.0
    for label, free in (("(a) fixed final time", False), ("(b) free final time", True)):
        r = plan(free, args.transcription, args.elements, reset_restitution=args.reset_restitution)
        d = differences(r, ref)
        worst = max(worst, *(abs(v) for v in d.values())) if r.ok else math.inf
        print(f"{label}: {r.status.value}, cost {r.cost:.3e}, apex height {r.x[-1, 0]:.9f} m "
              f"(analytic {ref['apex_height']:.9f} m)")
        planned = {"t1": r.switch_times[0], "t2": r.switch_times[1], "t_final": r.t_final}
        for k, name in (("t1", "t1 (impact 1)"), ("t2", "t2 (impact 2)"), ("t_final", "t_f (apex)")):
            print(f"  {name:14s} planned {planned[k]:.12f} s  analytic {ref[k]:.12f} s  "
                  f"difference {d[k]:+.2e} s")
    ok = worst <= TIME_TOL_S
    print(f"largest difference {worst:.2e} s: {'OK' if ok else 'FAILED'} (tolerance {TIME_TOL_S:.0e} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
