"""Quickstart: plan the paper's grasp gait, replay it open loop in MuJoCo, write the logs.

    python examples/quickstart.py [OUT_DIR]       # the logs go to OUT_DIR (default out_api)
"""
import math
import sys

from graspgait import Task, plan, simulate, write_logs

out = sys.argv[1] if len(sys.argv) > 1 else "out_api"
task = Task(workspace_half_angle_rad=math.radians(15), rotation_rad=math.radians(60), duration_s=10.0)
p = plan(task, switches="auto")               # the variational planner: a frozen Plan of numpy arrays
print(p.status, p.switch_times, p.cost)       # Status.SOLVED [3.197 7.157] 1.3985...
report = simulate(p)                          # open-loop MuJoCo replay of the plan's forces
print("passed:", report.passed, report.metrics["final_angle_error_deg"])
print("tracking:", simulate(p, control="tracking").passed)   # the same plan with feedback around it
write_logs(report, out)                       # report.json, sim.mcap, session.rrd, figure5.png, ...
print("logs:", out)
