"""Multi-phase variational planner (paper §2-§3) and the grasp-gait problem built on it (§4)."""
