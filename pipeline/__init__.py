"""The graspgait command line and the plan-then-simulate orchestration (no physics here)."""
