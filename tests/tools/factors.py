"""Each bench factor alone at its largest magnitude on one plan, the rest nominal (no other error, no
other noise), replayed with a control mode and tabulated.

    python -m tools.factors PLAN.json [--control tracking] [--seeds K] [--workers K] [--json out.json]

A factor that draws noise (the sensors', the motors') runs with K noise seeds; the others are
deterministic and run once. The magnitudes are the bench distribution's largest (`BENCH`), the disk
offset in four directions, the initial disk angle at ±0.1° (report.json's limit on the largest angle
error, which counts t = 0).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

D = math.radians
FACTORS: dict[str, dict[str, Any]] = {
    "position noise 10 µm": {"position_noise_m": 10e-6},
    "velocity noise 1 mm/s": {"velocity_noise_m_s": 1e-3},
    "angle noise 0.003°": {"angle_noise_rad": D(0.003)},
    "rate noise 0.05°/s": {"rate_noise_rad_s": D(0.05)},
    "load cell noise 5 mN": {"force_sensor_noise_N": 5e-3},
    "loop delay 2 ms": {"loop_delay_s": 2e-3},
    "motor lag 1 ms": {"actuator_lag_s": 1e-3},
    "disk offset 0.1 mm at 0°": {"disk_offset_m": 1e-4, "disk_offset_angle_rad": 0.0},
    "disk offset 0.1 mm at 90°": {"disk_offset_m": 1e-4, "disk_offset_angle_rad": D(90)},
    "disk offset 0.1 mm at 180°": {"disk_offset_m": 1e-4, "disk_offset_angle_rad": D(180)},
    "disk offset 0.1 mm at 270°": {"disk_offset_m": 1e-4, "disk_offset_angle_rad": D(270)},
    "disk radius ×(1 + 5e-5)": {"disk_radius_factor": 1 + 5e-5},
    "disk radius ×(1 − 5e-5)": {"disk_radius_factor": 1 - 5e-5},
    "friction ×0.5": {"friction_factor": 0.5},
    "inertia ×1.2": {"disk_inertia_factor": 1.2},
    "inertia ×0.8": {"disk_inertia_factor": 0.8},
    "masses ×0.9": {"finger1_mass_factor": 0.9, "finger2_mass_factor": 0.9},
    "masses ×1.1": {"finger1_mass_factor": 1.1, "finger2_mass_factor": 1.1},
    "force noise 3 %": {"force_noise_fraction": 0.03},
    "contact damping ratio 1": {"contact_dampratio": 1.0},
    "contact time constant ×2": {"contact_timeconst_factor": 2.0},
    "initial angle +0.1°": {"initial_angle_rad": D(0.1)},
    "initial angle −0.1°": {"initial_angle_rad": -D(0.1)},
    "finger offsets ±0.6 mm": {"finger1_offset_m": 0.6e-3, "finger2_offset_m": -0.6e-3},
}
NOISY = ("position_noise_m", "velocity_noise_m_s", "angle_noise_rad", "rate_noise_rad_s", "force_sensor_noise_N",
         "force_noise_fraction")
KEEP = ("final_angle_error_deg", "max_angle_error_deg", "n_spurious_contact_events", "n_missing_contact_events",
        "landing_timing_error_max_ms", "liftoff_timing_error_max_ms", "max_slip_mm", "finger_position_error_max_mm")


def run_case(case: dict[str, Any]) -> dict[str, Any]:
    """One replay: {"plan": path, "control": mode, "set": {field: value}, "seed": noise seed}."""
    from graspgait.planner.planfile import load_plan
    from graspgait.validate.perturb import Perturbation
    from graspgait.validate.simulate import simulate

    plan = load_plan(case["plan"])
    r = simulate(plan, control=case["control"], perturbation=Perturbation(noise_seed=case["seed"], **case["set"]))
    return {"passed": r.passed, "failed": r.failed, "metrics": {k: r.metrics.get(k) for k in KEEP}}


def main(argv: list[str] | None = None) -> int:
    from graspgait.validate.executor import LocalExecutor

    ap = argparse.ArgumentParser(prog="python -m tools.factors", description=__doc__.split("\n")[0])
    ap.add_argument("plan")
    ap.add_argument("--control", default="tracking")
    ap.add_argument("--seeds", type=int, default=5, help="noise seeds of a factor that draws noise")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    cases, names = [], []
    for name, st in FACTORS.items():
        for seed in range(a.seeds if any(k in NOISY for k in st) else 1):
            cases.append({"plan": a.plan, "control": a.control, "set": st, "seed": 1000 + seed})
            names.append(name)
    rows: dict[str, list] = {}
    for name, o in zip(names, LocalExecutor(a.workers).map(run_case, cases)):
        rows.setdefault(name, []).append(o.value if o.ok else {"passed": False, "failed": ["error"], "error": o.error,
                                                                "metrics": {}})
    print(f"{'factor (alone)':<28} {'pass':>5} {'final °':>8} {'max °':>8} {'spur':>4} {'miss':>4} {'land ms':>7} "
          f"{'lift ms':>7} {'slip mm':>7}  failed")
    for name, rs in rows.items():
        def worst(k, fmt):
            v = [r["metrics"].get(k) for r in rs if r["metrics"].get(k) is not None]
            return format(max(v), fmt) if v else "-"
        failed = sorted({f for r in rs for f in r["failed"]})
        print(f"{name:<28} {sum(r['passed'] for r in rs):>2}/{len(rs):<2} {worst('final_angle_error_deg', '.4f'):>8} "
              f"{worst('max_angle_error_deg', '.4f'):>8} {worst('n_spurious_contact_events', 'd'):>4} "
              f"{worst('n_missing_contact_events', 'd'):>4} {worst('landing_timing_error_max_ms', '.1f'):>7} "
              f"{worst('liftoff_timing_error_max_ms', '.1f'):>7} {worst('max_slip_mm', '.3f'):>7}  {', '.join(failed)}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
