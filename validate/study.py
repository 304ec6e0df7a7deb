"""`graspgait robustness`: a Monte Carlo study of one plan under model error, and its envelope
(docs/formats.md).

Each trial replays the nominal plan in a perturbed MuJoCo world (`validate.perturb`: the `nominal`
distribution's inertia, masses, friction, contact softness and damping, force noise, command delay and
initial offsets, or the `bench` distribution's, which adds sensor noise, a delay inside the loop, motor
lag and the disk's machining errors), scores it with the thresholds of report.json, and records its
draws and metrics. The envelope (`run_envelope`) sets one factor at a time to each of a list of
magnitudes, the rest drawn from the distribution, K trials per magnitude (the same K draws for every
magnitude), and records the success rate against the magnitude. Trial i's draws come from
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
from graspgait.validate.metrics import severity as metric_severity
from graspgait.validate.perturb import (DEFAULT_DISTRIBUTION, FACTORS, Distribution, Perturbation,
                                       PerturbationError, resolve_distribution)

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
        distribution: the perturbation distribution by name and value (`Distribution.to_dict()`).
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
              task_timeout_s: float | None = None, distribution: Distribution | str = DEFAULT_DISTRIBUTION,
              settings: SimSettings | None = None, plan_name: str = "plan.json",
              progress: Callable[[int, int], None] | None = None) -> Study:
    """Run `trials` perturbed replays of `plan` on the executor layer.

    Args:
        plan: the nominal plan.
        trials: number of trials (>= 1); seed: the study's seed (trial i draws from default_rng([seed, i])).
        control: "feedforward", "tracking" or a `Control`.
        workers: worker processes (local) or concurrent tasks (ray); default the core count (local) or
            the cluster's CPUs (ray).
        executor: "local" or "ray" (`graspgait.validate.executor.make_executor`); address: the Ray
            cluster ("auto", "ray://HOST:PORT"; None starts a local one); connect_timeout_s: how long joining
            it may take (default `executor.CONNECT_TIMEOUT_S`).
        task_timeout_s: a trial that runs longer is recorded as failed (timed out).
        distribution: "nominal" (the default, `DEFAULT_DISTRIBUTION`), "bench", or a `Distribution`.
        settings: nominal simulator settings (default `SimSettings()`); the perturbation scales them.
        progress: called as progress(done, total) after each trial.

    Returns:
        The Study, results in trial order.

    Raises:
        ExecutorError: the engine cannot be used (e.g. Ray missing or its cluster unreachable).
        PerturbationError: an unknown distribution name.
    """
    import time

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    dist = resolve_distribution(distribution)
    ctl = resolve_control(control, plan)
    settings = settings or SimSettings()
    perts = [dist.sample(seed, i, settings.timestep_s) for i in range(trials)]
    t0 = time.perf_counter()
    outcomes = _run_trials(plan, ctl, settings, perts, workers, executor, address, connect_timeout_s, task_timeout_s,
                           progress)
    results = []
    for i, (p, o) in enumerate(zip(perts, outcomes)):
        row: dict[str, Any] = {"index": i, "perturbation": p.to_dict()}
        row.update(_outcome_row(o))
        results.append(row)
    return Study(plan_name=str(plan_name), control=ctl.to_dict(), trials=int(trials), seed=int(seed),
                 distribution=dist.to_dict(), results=tuple(results),
                 wall_time_s=time.perf_counter() - t0)


def _run_trials(plan, ctl, settings, perts, workers, executor, address, connect_timeout_s, task_timeout_s,
                           progress):
    """Each perturbation's trial on the executor layer, outcomes in order."""
    from graspgait.validate.executor import make_executor

    jobs = [{"plan": plan, "control": ctl, "settings": settings, "perturbation": p} for p in perts]
    engine = make_executor(executor, workers=workers, address=address,
                           **({} if connect_timeout_s is None else {"connect_timeout_s": connect_timeout_s}))
    try:
        return engine.map(run_trial, jobs, progress=progress, task_timeout_s=task_timeout_s)
    finally:
        engine.close()


def _outcome_row(o) -> dict[str, Any]:
    """A trial's verdict and metrics (or its error), as the results rows record them."""
    row: dict[str, Any] = dict(o.value) if o.ok else {"passed": False, "failed": ["error"], "metrics": {},
                                                      "error": o.error}
    if o.retried:  # its first worker died (recorded: the file then says why it differs)
        row["retried"] = True
    return row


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
    "force_noise_fraction": "motor force noise (% of max |u|)",
    "position_noise_m": "position noise σ (µm)", "velocity_noise_m_s": "velocity noise σ (mm/s)",
    "angle_noise_rad": "disk angle noise σ (°)", "rate_noise_rad_s": "disk rate noise σ (°/s)",
    "force_sensor_noise_N": "load cell noise σ (mN)",
    "loop_delay_s": "loop delay (ms)", "actuator_lag_s": "motor lag (ms)", "disk_offset_m": "disk centre offset (mm)",
    "disk_offset_angle_rad": "disk offset direction (°)", "disk_radius_factor": "disk radius error (ppm)",
}
_SCALE = {"initial_angle_rad": math.degrees(1.0), "finger1_offset_m": 1e3, "finger2_offset_m": 1e3,
          "force_noise_fraction": 100.0, "position_noise_m": 1e6, "velocity_noise_m_s": 1e3,
          "angle_noise_rad": math.degrees(1.0), "rate_noise_rad_s": math.degrees(1.0), "force_sensor_noise_N": 1e3,
          "loop_delay_s": 1e3, "actuator_lag_s": 1e3, "disk_offset_m": 1e3, "disk_offset_angle_rad": math.degrees(1.0)}
_OFFSET = {"disk_radius_factor": (1.0, 1e6)}
"""Shown as (value − offset) × scale (the radius factor as parts per million)."""


def shown(key: str, v):
    """A factor's value in its figure unit (FACTOR_LABELS)."""
    off, scale = _OFFSET.get(key, (0.0, _SCALE.get(key, 1.0)))
    return (np.asarray(v, float) - off) * scale
ERROR_PANELS = (("final_angle_error_deg", "final angle error (°)"),
                ("landing_timing_error_max_ms", "latest landing error (ms)"),
                ("liftoff_timing_error_max_ms", "latest lift-off error (ms)"),
                ("finger_position_error_max_mm", "max finger position error (mm)"))


def severity(r: dict[str, Any]) -> tuple[float, str | None]:
    """A trial's (severity, metric name) by report.json's thresholds (`metrics.severity`)."""
    return metric_severity(r.get("metrics", {}), THRESHOLDS)


def _rank(r: dict[str, Any]) -> tuple:
    """Sort key of a failed trial, worst first: an error (no result at all), then by severity, then index."""
    return (0 if r.get("error") else 1, -severity(r)[0], r["index"])


def severity_text(r: dict[str, Any]) -> str:
    """A failed trial's severity in words: "error", "4 × n_spurious_contact_events", "3.2 × limit of ..."."""
    if r.get("error"):
        return "error"
    score, name = severity(r)
    if name is None:
        return "not measurable"
    return f"{score:g} {name}" if THRESHOLDS[name] == 0 else f"{score:.3g}× the {name} limit"


def trial_text(p: dict[str, Any]) -> str:
    """A trial's draws in one short line (the bench's only where they are drawn)."""
    text = (f"inertia ×{p['disk_inertia_factor']:.3f}, masses ×{p['finger1_mass_factor']:.3f}/"
            f"×{p['finger2_mass_factor']:.3f}, friction ×{p['friction_factor']:.2f}, timeconst "
            f"×{p['contact_timeconst_factor']:.2f}, damping {p['contact_dampratio']:.2f}")
    if p.get("control_delay_steps"):
        text += f", delay {p['control_delay_steps']} steps"
    if p.get("loop_delay_s"):
        text += f", loop {p['loop_delay_s'] * 1e3:.2f} ms"
    if p.get("actuator_lag_s"):
        text += f", lag {p['actuator_lag_s'] * 1e3:.2f} ms"
    if p.get("disk_offset_m"):
        text += f", offset {p['disk_offset_m'] * 1e3:.3f} mm"
    text += f", angle0 {math.degrees(p['initial_angle_rad']):+.3f}°"
    return text


def worst_trials(study: Study, n: int = WORST_SHOWN) -> list[dict[str, Any]]:
    """The n failed trials furthest from passing: errors first, then by `severity` (the same order in
    the command's summary and in robustness.png)."""
    failed = [r for r in study.results if not r["passed"]]
    return sorted(failed, key=_rank)[:n]


FAILURE_TEXT_CHARS = 200
"""Characters per line of robustness.png's failure text (16 in of 8.5 pt monospace hold about 215)."""


def _failure_lines(study: Study, worst: list[dict[str, Any]]) -> list[str]:
    """robustness.png's failure text, wrapped to FAILURE_TEXT_CHARS (nothing is cut at the figure's edge)."""
    import textwrap

    causes = study.failure_causes()
    head = ("Failure causes (trials missing each threshold): " +
            (", ".join(f"{k} {c}" for k, c in causes) if causes else "none"))
    lines = textwrap.wrap(head, FAILURE_TEXT_CHARS, subsequent_indent="  ")
    lines.append(f"Worst trials (errors, then the largest metric / threshold; a count for a limit of 0), "
                 f"{len(worst)} shown:" if worst else "No trial failed.")
    for r in worst:
        what = r.get("error") or ", ".join(r["failed"])
        lines += textwrap.wrap(f"trial {r['index']:>4} ({severity_text(r)}): {what}", FAILURE_TEXT_CHARS,
                               initial_indent="  ", subsequent_indent=" " * 14)
        lines.append(f"              [{trial_text(r['perturbation'])}]")
    return lines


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
    worst = worst_trials(study)
    lines = _failure_lines(study, worst)
    n_lines = len(lines)
    empty = nrow_f * ncol - len(varied)
    text_in_row = empty >= 2 and 0.155 * n_lines <= 2.5  # the failure text fills the last factor row's empty cells
    # inches: a row of panels each, the failure text as tall as its lines; a title band and a foot
    heights = [2.5] * (nrow_f + 1) + ([] if text_in_row else [max(0.45, 0.155 * n_lines)])
    gap = 0.55 * 2.5
    grid_h = sum(heights) + gap * (len(heights) - 1)
    foot = 0.65 if text_in_row else 0.25  # inches below the last row: the histograms' axis labels, else the text's
    fig_h = grid_h + 0.75 + foot
    fig = plt.figure(figsize=(16, fig_h), dpi=100)
    gs = fig.add_gridspec(len(heights), ncol, height_ratios=heights, hspace=gap / (grid_h / len(heights)),
                          wspace=0.3, top=1 - 0.75 / fig_h, bottom=foot / fig_h, left=0.05, right=0.98)
    fig.suptitle(f"Robustness of {study.plan_name} ({study.control['mode']}, {study.distribution.get('name', 'custom')} "
                 f"distribution): {study.n_passed} of {study.trials} "
                 f"trials pass every threshold ({100 * study.success_rate:.1f} %), seed {study.seed}",
                 fontsize=14, y=1 - 0.3 / fig_h)
    for n, key in enumerate(varied):
        ax = fig.add_subplot(gs[n // ncol, n % ncol])
        v = shown(key, [r["perturbation"][key] for r in res])
        if key == "control_delay_steps":
            edges = np.arange(v.min() - 0.5, v.max() + 1.5, max(1.0, math.ceil((v.max() - v.min() + 1) / 6)))
        else:
            edges = np.linspace(v.min(), v.max(), 7)
        idx = np.clip(np.digitize(v, edges) - 1, 0, len(edges) - 2)
        mids = 0.5 * (edges[:-1] + edges[1:])
        rate = np.array([passed[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(mids))])
        count = np.array([np.sum(idx == b) for b in range(len(mids))])
        full = count > 0  # a bin no trial fell in has no pass rate: no bar (a 0 % bar would claim one)
        ax.bar(mids[full], 100 * rate[full], width=0.85 * np.diff(edges)[full], color="#4c72b0", alpha=0.8)
        if not passed.all():
            ax.scatter(v[~passed], np.full((~passed).sum(), 2.0), marker="x", color="#c44e52", s=18, zorder=3,
                       label="failed trial")
        for x, c in zip(mids[full], count[full]):
            ax.text(x, 102, str(c), ha="center", va="bottom", fontsize=7, color="0.4")
        ax.set_ylim(0, 112)
        ax.set_xlabel(FACTOR_LABELS[key])
        if n % ncol == 0:
            ax.set_ylabel("pass rate (%)")
        if n == 0 and not passed.all():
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
    ax = fig.add_subplot(gs[nrow_f - 1, ncol - empty:] if text_in_row else gs[row + 1, :])
    ax.axis("off")
    ax.text(0.04 if text_in_row else 0.0, 1.0, "\n".join(lines), va="top", ha="left", family="monospace",
            fontsize=8.5, transform=ax.transAxes, wrap=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _write_pair(out_dir, json_name: str, text: str, figure_name: str | None, draw) -> dict[str, Path]:
    """A result's JSON (and, with `figure_name`, its figure drawn by `draw(path)`) into out_dir, each atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / json_name}
    atomic_write_text(paths["json"], text)
    if figure_name is not None:
        paths["figure"] = out / figure_name
        draw(paths["figure"])
    return paths


def write_study(study: Study, out_dir: str | os.PathLike, *, figure: bool = True) -> dict[str, Path]:
    """Write robustness.json (and robustness.png) into out_dir, each atomically."""
    return _write_pair(out_dir, JSON_NAME, study_text(study), FIGURE_NAME if figure else None,
                       lambda path: write_figure(study, path))


def summary_text(study: Study) -> str:
    """A few lines a person reads at a glance."""
    lines = [f"robustness: {study.n_passed} of {study.trials} trials passed every threshold "
             f"({100 * study.success_rate:.1f} %), control {study.control['mode']}, "
             f"{study.distribution.get('name', 'custom')} distribution, seed {study.seed}"]
    causes = study.failure_causes()
    if causes:
        lines.append("failure causes: " + ", ".join(f"{k} ({c})" for k, c in causes))
    for r in worst_trials(study, 3):
        lines.append(f"  worst: trial {r['index']} ({severity_text(r)}): {r.get('error') or ', '.join(r['failed'])}")
    return "\n".join(lines)


# --- the envelope ---------------------------------------------------------------------------------------
ENVELOPE_FORMAT = "graspgait.envelope/1"
ENVELOPE_JSON, ENVELOPE_FIGURE = "envelope.json", "envelope.png"
INTEGER_FACTORS = ("control_delay_steps",)
ENVELOPE_PASS_LINE = 0.95
"""The success rate the envelope's figure marks (the bench study's target)."""


@dataclasses.dataclass(frozen=True)
class Envelope:
    """A finished envelope: everything envelope.json holds (no wall-clock value).

    Attributes:
        plan_name, control, seed, distribution: as in a Study.
        trials_per_value: K, the trials at each magnitude (trial i of every magnitude is the
            distribution's trial i with the factor set).
        factors: one dict per factor, in the order given: {"factor", "values": [{"value", "trials",
            "n_passed", "success_rate", "failure_causes", "results"}, ...]}.
        wall_time_s: seconds it took (not written to the file).
    """

    plan_name: str
    control: dict[str, Any]
    seed: int
    distribution: dict[str, Any]
    trials_per_value: int
    factors: tuple[dict[str, Any], ...]
    wall_time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The envelope.json object."""
        return {"format": ENVELOPE_FORMAT, "plan": self.plan_name, "control": dict(self.control), "seed": self.seed,
                "distribution": dict(self.distribution), "trials_per_value": self.trials_per_value,
                "factors": [dict(f) for f in self.factors]}


def envelope_factors(spec: dict[str, Any]) -> dict[str, tuple]:
    """{factor: values} checked: each a `Perturbation` factor (`validate.perturb.FACTORS`), its values
    numbers a perturbation accepts (whole numbers for the integer factors).

    Raises:
        PerturbationError: an unknown factor, no values, or a value out of the factor's range.
    """
    out: dict[str, tuple] = {}
    for name, values in spec.items():
        if name not in FACTORS:
            raise PerturbationError(f"unknown envelope factor {name!r}; use a perturbation field: {', '.join(FACTORS)}")
        values = tuple(values)
        if not values:
            raise PerturbationError(f"envelope factor {name}: give at least one value")
        checked = []
        for v in values:
            if name in INTEGER_FACTORS:
                if float(v) != int(float(v)):
                    raise PerturbationError(f"envelope factor {name} takes whole numbers, got {v!r}")
                v = int(float(v))
            else:
                v = float(v)
            Perturbation(**{name: v})  # its range check
            checked.append(v)
        out[name] = tuple(checked)
    return out


def run_envelope(plan: Plan, *, factors: dict[str, Any], trials: int, seed: int, control: str = "feedforward",
                 workers: int | None = None, executor: str = "local", address: str | None = None,
                 connect_timeout_s: float | None = None,
                 task_timeout_s: float | None = None, distribution: Distribution | str = DEFAULT_DISTRIBUTION,
                 settings: SimSettings | None = None, plan_name: str = "plan.json",
                 progress: Callable[[int, int], None] | None = None) -> Envelope:
    """One factor at a time: for each factor and each of its values, `trials` replays whose other
    factors are the distribution's draws (trial i = the distribution's trial i, the factor set to the
    value), scored by report.json's thresholds. Arguments as `run_study`; `factors` is
    {Perturbation field: values}.

    Raises:
        PerturbationError: an unknown factor or distribution, or a value out of range.
        ExecutorError: the engine cannot be used.
    """
    import time

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    checked = envelope_factors(factors)
    dist = resolve_distribution(distribution)
    ctl = resolve_control(control, plan)
    settings = settings or SimSettings()
    base = [dist.sample(seed, i, settings.timestep_s) for i in range(trials)]
    cells = [(name, v) for name, values in checked.items() for v in values]
    perts = [dataclasses.replace(b, **{name: v}) for name, v in cells for b in base]
    t0 = time.perf_counter()
    outcomes = _run_trials(plan, ctl, settings, perts, workers, executor, address, connect_timeout_s, task_timeout_s,
                           progress)
    rows = iter(outcomes)
    out = []
    for name, values in checked.items():
        entries = []
        for v in values:
            results = []
            for i in range(trials):
                results.append({"index": i, **_outcome_row(next(rows))})
            causes: dict[str, int] = {}
            for r in results:
                for f in r["failed"]:
                    causes[f] = causes.get(f, 0) + 1
            n_passed = sum(1 for r in results if r["passed"])
            entries.append({"value": v, "trials": trials, "n_passed": n_passed, "success_rate": n_passed / trials,
                            "failure_causes": dict(sorted(causes.items())), "results": results})
        out.append({"factor": name, "values": entries})
    return Envelope(plan_name=str(plan_name), control=ctl.to_dict(), seed=int(seed), distribution=dist.to_dict(),
                    trials_per_value=int(trials), factors=tuple(out), wall_time_s=time.perf_counter() - t0)


def envelope_text(envelope: Envelope) -> str:
    """The deterministic JSON text of envelope.json."""
    return json_text(envelope.to_dict(), sort_keys=True)


def _drawn_range(distribution: dict[str, Any], factor: str) -> tuple[float, float] | None:
    """The (low, high) the distribution draws a factor from (its constant as both), if it has one."""
    d = distribution.get(factor)
    if not isinstance(d, dict):
        return None
    if d.get("kind") == "uniform":
        return d["low"], d["high"]
    if d.get("kind") == "constant":
        return d["value"], d["value"]
    if d.get("kind") == "normal":
        return -3 * d["std"], 3 * d["std"]
    if d.get("kind") == "plus_minus_uniform":
        return 1 - d["max_rel"], 1 + d["max_rel"]
    return None


def write_envelope_figure(envelope: Envelope, path: str | os.PathLike) -> None:
    """envelope.png: one panel per factor, the success rate against the factor's magnitude, the range
    the distribution draws it from shaded, the 95 % line marked, each point labelled with its count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(envelope.factors)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.5 * nrow + 0.9), dpi=110, squeeze=False)
    dist_name = envelope.distribution.get("name", "custom")
    fig.suptitle(f"Envelope of {envelope.plan_name} ({envelope.control['mode']}): success against one factor's "
                 f"magnitude, the others drawn from the {dist_name} distribution, {envelope.trials_per_value} "
                 f"trials per point, seed {envelope.seed}", fontsize=11)
    for k, f in enumerate(envelope.factors):
        ax = axes[k // ncol][k % ncol]
        name = f["factor"]
        x = shown(name, [e["value"] for e in f["values"]])
        y = np.array([100 * e["success_rate"] for e in f["values"]])
        rng = _drawn_range(envelope.distribution, name)
        if rng is not None and name not in ("initial_angle_rad", "finger1_offset_m", "finger2_offset_m"):
            lo, hi = shown(name, list(rng))
            if hi > lo:
                ax.axvspan(lo, hi, color="#4c72b0", alpha=0.12, lw=0, label=f"{dist_name} draws")
            else:
                ax.axvline(lo, color="#4c72b0", alpha=0.5, lw=2, label=f"{dist_name} value")
        ax.axhline(100 * ENVELOPE_PASS_LINE, color="#c44e52", lw=1, ls="--", label=f"{100 * ENVELOPE_PASS_LINE:g} %")
        ax.plot(x, y, "o-", color="#4c72b0", ms=5)
        for xi, yi, e in zip(x, y, f["values"]):
            ax.annotate(f"{e['n_passed']}/{e['trials']}", (xi, yi), textcoords="offset points", xytext=(0, 6),
                        ha="center", fontsize=7, color="0.3")
        ax.set_ylim(-4, 112)
        ax.set_xlabel(FACTOR_LABELS.get(name, name))
        ax.set_ylabel("trials passing (%)")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(loc="lower left", fontsize=7)
    for k in range(n, nrow * ncol):
        axes[k // ncol][k % ncol].axis("off")
    fig.tight_layout(rect=(0, 0, 1, 0.97 if nrow > 1 else 0.93))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def write_envelope(envelope: Envelope, out_dir: str | os.PathLike, *, figure: bool = True) -> dict[str, Path]:
    """Write envelope.json (and envelope.png) into out_dir, each atomically."""
    return _write_pair(out_dir, ENVELOPE_JSON, envelope_text(envelope), ENVELOPE_FIGURE if figure else None,
                       lambda path: write_envelope_figure(envelope, path))


def envelope_summary(envelope: Envelope) -> str:
    """One line per factor: its success rate at each magnitude."""
    lines = [f"envelope: {envelope.trials_per_value} trials per value, control {envelope.control['mode']}, "
             f"{envelope.distribution.get('name', 'custom')} distribution, seed {envelope.seed}"]
    for f in envelope.factors:
        lines.append(f"  {f['factor']}: " + ", ".join(f"{e['value']:g} {100 * e['success_rate']:.0f} %"
                                                      for e in f["values"]))
    return "\n".join(lines)
