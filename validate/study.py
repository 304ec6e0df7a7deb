"""`graspgait robustness`: a Monte Carlo study of one plan under model error (docs/formats.md).

Each trial replays the nominal plan in a perturbed MuJoCo model (`validate.perturb`: inertia, masses,
friction, contact softness and damping, force noise, command delay, initial offsets), scores it with
the thresholds of report.json, and records its draws and metrics. Trial i's draws come from
`numpy.random.default_rng([seed, i])` alone, trials run on the executor layer (`validate.executor`:
local processes, or Ray tasks on a cluster), and the results are kept in trial order, so the same seed
gives the same robustness.json whatever the engine or number of workers. A trial that raises (or whose
worker dies twice, or that exceeds the task timeout) is recorded as failed with its error; the study
goes on.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from graspgait.models.files import atomic_path, atomic_write_text, json_text
from graspgait.models.sim_settings import SimSettings
from graspgait.planner.planfile import Plan
from graspgait.validate.control import resolve_control
from graspgait.validate.metrics import THRESHOLDS
from graspgait.validate.perturb import DEFAULT_DISTRIBUTION, Distribution, Perturbation

ROBUSTNESS_FORMAT = "graspgait.robustness/1"
JSON_NAME, FIGURE_NAME = "robustness.json", "robustness.png"
EXTRA_METRICS = ("max_friction_usage_ratio", "final_gap_finger1_mm", "final_gap_finger2_mm")
"""Recorded per trial beside the thresholded metrics."""
WORST_SHOWN = 8  # trials named in the figure


@dataclasses.dataclass(frozen=True)
class Study:
    """A finished study: everything robustness.json holds (no wall-clock value, so it is reproducible).

    Attributes:
        plan_name: the plan file's name.
        control: the control block (mode and gains) every trial used.
        trials, seed: the study's size and seed.
        distribution: the perturbation distribution (`Distribution.to_dict()`).
        results: one dict per trial in index order: index, perturbation, passed, failed, metrics
            (and error, for a trial that raised).
        wall_time_s: seconds the study took (not written to the file).
    """

    plan_name: str
    control: dict[str, Any]
    trials: int
    seed: int
    distribution: dict[str, Any]
    results: tuple[dict[str, Any], ...]
    wall_time_s: float = 0.0

    @property
    def n_passed(self) -> int:
        return sum(1 for r in self.results if r["passed"])

    @property
    def success_rate(self) -> float:
        return self.n_passed / self.trials if self.trials else 0.0

    def failure_causes(self) -> list[tuple[str, int]]:
        """(threshold or "error", trials that missed it), most frequent first."""
        counts: dict[str, int] = {}
        for r in self.results:
            for name in r["failed"]:
                counts[name] = counts.get(name, 0) + 1
        return sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))

    def to_dict(self) -> dict[str, Any]:
        """The robustness.json object."""
        return {"format": ROBUSTNESS_FORMAT, "plan": self.plan_name, "control": dict(self.control),
                "trials": self.trials, "seed": self.seed, "distribution": dict(self.distribution),
                "n_passed": self.n_passed, "success_rate": self.success_rate,
                "results": [dict(r) for r in self.results]}


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def run_trial(job: dict[str, Any]) -> dict[str, Any]:
    """One trial (module-level and picklable, for the executor): replay job["plan"] perturbed by
    job["perturbation"] under job["control"] and job["settings"]; its verdict and metrics."""
    from graspgait.validate.simulate import simulate

    report = simulate(job["plan"], control=job["control"], settings=job["settings"],
                      perturbation=job["perturbation"])
    keep = list(THRESHOLDS) + list(EXTRA_METRICS)
    return {"passed": report.passed, "failed": report.failed,
            "metrics": {k: _num(report.metrics.get(k)) for k in keep}}


def run_study(plan: Plan, *, trials: int, seed: int, control: str = "feedforward",
              workers: int | None = None, executor: str = "local", address: str | None = None,
              connect_timeout_s: float | None = None,
              task_timeout_s: float | None = None, distribution: Distribution = DEFAULT_DISTRIBUTION,
              settings: SimSettings | None = None, plan_name: str = "plan.json",
              progress: Callable[[int, int], None] | None = None) -> Study:
    """Run `trials` perturbed replays of `plan` on the executor layer.

    Args:
        plan: the nominal plan.
        trials: number of trials (>= 1); seed: the study's seed (trial i draws from default_rng([seed, i])).
        control: "feedforward" or "tracking".
        workers: worker processes (local) or concurrent tasks (ray); default the core count (local) or
            the cluster's CPUs (ray).
        executor: "local" or "ray" (`graspgait.validate.executor.make_executor`); address: the Ray
            cluster ("auto", "ray://HOST:PORT"; None starts a local one); connect_timeout_s: how long joining
            it may take (default `executor.CONNECT_TIMEOUT_S`).
        task_timeout_s: a trial that runs longer is recorded as failed (timed out).
        distribution: the perturbation distribution (default `DEFAULT_DISTRIBUTION`).
        settings: nominal simulator settings (default `SimSettings()`); the perturbation scales them.
        progress: called as progress(done, total) after each trial.

    Returns:
        The Study, results in trial order.

    Raises:
        ExecutorError: the engine cannot be used (e.g. Ray missing or its cluster unreachable).
    """
    import time

    from graspgait.validate.executor import make_executor

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    ctl = resolve_control(control, plan.task)
    settings = settings or SimSettings()
    perts = [distribution.sample(seed, i, settings.timestep_s) for i in range(trials)]
    jobs = [{"plan": plan, "control": ctl, "settings": settings, "perturbation": p} for p in perts]
    t0 = time.perf_counter()
    engine = make_executor(executor, workers=workers, address=address,
                           **({} if connect_timeout_s is None else {"connect_timeout_s": connect_timeout_s}))
    try:
        outcomes = engine.map(run_trial, jobs, progress=progress, task_timeout_s=task_timeout_s)
    finally:
        engine.close()
    results = []
    for i, (p, o) in enumerate(zip(perts, outcomes)):
        row: dict[str, Any] = {"index": i, "perturbation": p.to_dict()}
        if o.ok:
            row.update(o.value)
        else:
            row.update(passed=False, failed=["error"], metrics={}, error=o.error)
        if o.retried:  # its first worker died (recorded: the file then says why it differs)
            row["retried"] = True
        results.append(row)
    return Study(plan_name=str(plan_name), control=ctl.to_dict(), trials=int(trials), seed=int(seed),
                 distribution=distribution.to_dict(), results=tuple(results),
                 wall_time_s=time.perf_counter() - t0)


def study_text(study: Study) -> str:
    """The deterministic JSON text of robustness.json."""
    return json_text(study.to_dict(), sort_keys=True)


# --- the figure -----------------------------------------------------------------------------------------
FACTOR_LABELS = {
    "disk_inertia_factor": "disk inertia ×", "finger1_mass_factor": "finger 1 mass ×",
    "finger2_mass_factor": "finger 2 mass ×", "friction_factor": "friction ×",
    "contact_timeconst_factor": "contact time constant ×", "contact_dampratio": "contact damping ratio",
    "control_delay_steps": "command delay (steps)", "initial_angle_rad": "initial disk angle (°)",
    "finger1_offset_m": "finger 1 offset (mm)", "finger2_offset_m": "finger 2 offset (mm)",
}
_SCALE = {"initial_angle_rad": math.degrees(1.0), "finger1_offset_m": 1e3, "finger2_offset_m": 1e3}
ERROR_PANELS = (("final_angle_error_deg", "final angle error (°)"),
                ("landing_timing_error_max_ms", "latest landing error (ms)"),
                ("liftoff_timing_error_max_ms", "latest lift-off error (ms)"),
                ("finger_position_error_max_mm", "max finger position error (mm)"))


def _badness(r: dict[str, Any]) -> float:
    """How far a trial is from passing: the largest metric/limit ratio (an error counts as infinite)."""
    if "error" in r:
        return math.inf
    worst = 0.0
    for name, limit in THRESHOLDS.items():
        v = r["metrics"].get(name)
        if v is None:
            return math.inf
        worst = max(worst, v / limit if limit > 0 else (math.inf if v > 0 else 0.0))
    return worst


def worst_trials(study: Study, n: int = WORST_SHOWN) -> list[dict[str, Any]]:
    """The n failed trials furthest from passing (largest metric/limit ratio first)."""
    failed = [r for r in study.results if not r["passed"]]
    return sorted(failed, key=lambda r: (-_badness(r), r["index"]))[:n]


def write_figure(study: Study, path: str | os.PathLike) -> None:
    """robustness.png: pass rate against each drawn factor (binned), the distributions of the main
    errors against their thresholds, and the worst trials named with what they missed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = study.results
    passed = np.array([r["passed"] for r in res], bool)
    factors = [k for k in FACTOR_LABELS if any(r["perturbation"].get(k) is not None for r in res)]
    varied = [k for k in factors if len({r["perturbation"][k] for r in res}) > 1]
    ncol = 4
    nrow_f = max(1, math.ceil(len(varied) / ncol))
    fig = plt.figure(figsize=(16, 3.0 * (nrow_f + 2)), dpi=100)
    gs = fig.add_gridspec(nrow_f + 2, ncol, hspace=0.55, wspace=0.3)
    fig.suptitle(f"Robustness of {study.plan_name} ({study.control['mode']}): {study.n_passed} of {study.trials} "
                 f"trials pass every threshold ({100 * study.success_rate:.1f} %), seed {study.seed}",
                 fontsize=14)
    for n, key in enumerate(varied):
        ax = fig.add_subplot(gs[n // ncol, n % ncol])
        v = np.array([r["perturbation"][key] for r in res], float) * _SCALE.get(key, 1.0)
        if key == "control_delay_steps":
            edges = np.arange(v.min() - 0.5, v.max() + 1.5, max(1.0, math.ceil((v.max() - v.min() + 1) / 6)))
        else:
            edges = np.linspace(v.min(), v.max(), 7)
        idx = np.clip(np.digitize(v, edges) - 1, 0, len(edges) - 2)
        mids = 0.5 * (edges[:-1] + edges[1:])
        rate = np.array([passed[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(mids))])
        count = np.array([np.sum(idx == b) for b in range(len(mids))])
        ax.bar(mids, 100 * np.nan_to_num(rate), width=0.85 * np.diff(edges), color="#4c72b0", alpha=0.8)
        ax.scatter(v[~passed], np.full((~passed).sum(), 2.0), marker="x", color="#c44e52", s=18, zorder=3,
                   label="failed trial")
        for x, c in zip(mids, count):
            ax.text(x, 102, str(c), ha="center", va="bottom", fontsize=7, color="0.4")
        ax.set_ylim(0, 112)
        ax.set_xlabel(FACTOR_LABELS[key])
        ax.set_ylabel("pass rate (%)")
        if n == 0:
            ax.legend(loc="lower left", fontsize=7)
    row = nrow_f
    for n, (name, label) in enumerate(ERROR_PANELS):
        ax = fig.add_subplot(gs[row, n])
        vals = np.array([r["metrics"].get(name) for r in res if r["metrics"].get(name) is not None], float)
        limit = THRESHOLDS[name]
        if vals.size:
            top = max(vals.max(), limit) * 1.05
            ax.hist(vals, bins=np.linspace(0, top, 30), color="#55a868", alpha=0.85)
        ax.axvline(limit, color="#c44e52", lw=1.5, label=f"threshold {limit:g}")
        missing = sum(1 for r in res if r["metrics"].get(name) is None)
        ax.set_xlabel(label + (f"  ({missing} not measurable)" if missing else ""))
        ax.set_ylabel("trials")
        ax.legend(fontsize=7)
    ax = fig.add_subplot(gs[row + 1, :])
    ax.axis("off")
    causes = study.failure_causes()
    lines = ["Failure causes (trials missing each threshold): " +
             (", ".join(f"{k} {c}" for k, c in causes) if causes else "none")]
    worst = worst_trials(study)
    lines.append(f"Worst trials (largest metric / threshold), {len(worst)} shown:" if worst else "No trial failed.")
    for r in worst:
        p = r["perturbation"]
        desc = (f"inertia ×{p['disk_inertia_factor']:.3f}, masses ×{p['finger1_mass_factor']:.3f}/"
                f"×{p['finger2_mass_factor']:.3f}, friction ×{p['friction_factor']:.2f}, timeconst "
                f"×{p['contact_timeconst_factor']:.2f}, damping {p['contact_dampratio']:.2f}, delay "
                f"{p['control_delay_steps']} steps")
        what = r.get("error") or ", ".join(r["failed"])
        lines.append(f"  trial {r['index']:>4}: {what[:110]}  [{desc}]")
    ax.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", family="monospace", fontsize=8.5,
            transform=ax.transAxes)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def write_study(study: Study, out_dir: str | os.PathLike, *, figure: bool = True) -> dict[str, Path]:
    """Write robustness.json (and robustness.png) into out_dir, each atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / JSON_NAME}
    atomic_write_text(paths["json"], study_text(study))
    if figure:
        paths["figure"] = out / FIGURE_NAME
        write_figure(study, paths["figure"])
    return paths


def summary_text(study: Study) -> str:
    """A few lines a person reads at a glance."""
    lines = [f"robustness: {study.n_passed} of {study.trials} trials passed every threshold "
             f"({100 * study.success_rate:.1f} %), control {study.control['mode']}, seed {study.seed}"]
    causes = study.failure_causes()
    if causes:
        lines.append("failure causes: " + ", ".join(f"{k} ({c})" for k, c in causes))
    for r in worst_trials(study, 3):
        lines.append(f"  worst: trial {r['index']}: {r.get('error') or ', '.join(r['failed'])}")
    return "\n".join(lines)
