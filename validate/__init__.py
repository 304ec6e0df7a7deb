"""Open-loop MuJoCo replay of a plan, its metrics, and the MCAP / Rerun / figure loggers."""
