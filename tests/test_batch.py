"""Batches of work: the executors (ordered results, errors recorded, a dead worker's task retried once,
timeouts, single-threaded math in the workers, Ray), sweep grids and `graspgait sweep` (the table, the
same rows whatever the executor, kills and resumes), and the robustness study (perturbation draws, the
same study whatever the worker count)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from batch_fns import always_die, pid_of_worker, square_or_fail
from graspgait.models.sim_settings import SimSettings
from graspgait.models.task import Task
from graspgait.pipeline.cli import EXIT_OK, main
from graspgait.planner.grasp import plan
from graspgait.validate.executor import WORKER_THREAD_CAPS, ExecutorError, LocalExecutor, make_executor
from graspgait.validate.grid import MAX_POINTS, Grid, GridError, SweepSpec, load_toml, parse_axis, point_key
from graspgait.validate.perturb import (BENCH, DEFAULT_DISTRIBUTION, NOMINAL, Perturbation, PerturbationError,
                                       perturbed_settings, perturbed_task)
from graspgait.validate.study import (ROBUSTNESS_FORMAT, envelope_factors, envelope_text, run_envelope, run_study,
                                     study_text, write_envelope, write_study)
from graspgait.validate.sweep import JOURNAL_NAME, TIMING_COLUMNS, read_rows, run_sweep

EXE = Path(sys.executable).with_name("graspgait")


# --- executors ----------------------------------------------------------------------------------------------
TIMEOUT_S = 3.0  # the hanging input sleeps 60 s; everything else returns in milliseconds


def _check_contract(results, n):
    assert [r.index for r in results] == list(range(n))
    by = {r.index: r for r in results}
    for x in range(n):
        r = by[x]
        if x == 3:
            assert r.value is None and "three is refused" in r.error and not r.retried
        elif x == 5:
            assert r.ok and r.value == 25 and r.retried, r
        elif x == 7:
            assert r.value is None and "timed out" in r.error
        else:
            assert r.ok and r.value == x * x and not r.retried


@pytest.mark.parametrize("workers", [1, 2])
def test_local_contract(tmp_path, workers):
    seen = []
    results = LocalExecutor(workers).map(square_or_fail, [(x, str(tmp_path)) for x in range(10)],
                                         on_result=seen.append, progress=None, task_timeout_s=TIMEOUT_S)
    _check_contract(results, 10)
    assert sorted(r.index for r in seen) == list(range(10))  # every result was handed over as it came


def test_local_worker_dying_twice_is_an_error():
    (r,) = LocalExecutor(1).map(always_die, [0])
    assert not r.ok and "died twice" in r.error and r.retried


def test_local_workers_serve_many_inputs():
    pids = [r.value for r in LocalExecutor(2).map(pid_of_worker, list(range(12)))]
    assert len(set(pids)) == 2  # two processes, each reused for several inputs (solver caches persist)


def test_local_workers_start_with_single_threaded_math(monkeypatch):
    for name in WORKER_THREAD_CAPS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # a value the caller sets is kept
    names = list(WORKER_THREAD_CAPS)
    seen = dict(zip(names, (r.value for r in LocalExecutor(2).map(os.getenv, names))))
    assert seen == {**WORKER_THREAD_CAPS, "MKL_NUM_THREADS": "3"}
    assert all(os.environ.get(n) is None for n in names if n != "MKL_NUM_THREADS")  # ours is left as it was


def test_bad_executor_arguments():
    with pytest.raises(ExecutorError):
        make_executor("dask")
    with pytest.raises(ExecutorError):
        make_executor("local", address="auto")
    with pytest.raises(ExecutorError):
        LocalExecutor(0)


@pytest.mark.slow
def test_ray_contract(tmp_path, monkeypatch):
    # Ray is installed by .ci/run: without it this test fails (ExecutorError), it is never skipped
    from graspgait.validate.executor import RayExecutor

    for name in WORKER_THREAD_CAPS:
        monkeypatch.delenv(name, raising=False)
    ex = RayExecutor(workers=2, runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).parent)}})
    try:
        results = ex.map(square_or_fail, [(x, str(tmp_path)) for x in range(10)], task_timeout_s=TIMEOUT_S)
        caps = [r.value for r in ex.map(os.getenv, list(WORKER_THREAD_CAPS))]
    finally:
        ex.close()
    _check_contract(results, 10)
    assert caps == list(WORKER_THREAD_CAPS.values())  # the caps reach Ray's workers beside the caller's env_vars


# --- sweep grids ----------------------------------------------------------------------------------------
def test_axis_syntax():
    assert parse_axis("alpha=10:45:5") == ("alpha", (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0))
    assert parse_axis("rotation=15,30,60") == ("rotation", (15.0, 30.0, 60.0))
    assert parse_axis("duration=10:10.3:0.1")[1] == (10.0, 10.1, 10.2, 10.3)  # no 10.299999999999999
    assert parse_axis("switches=auto") == ("switches", ("auto",))
    assert parse_axis("switches=1,2,auto") == ("switches", (1, 2, "auto"))
    assert parse_axis("min_normal_force=0.3,0.5") == ("min-normal-force", (0.3, 0.5))
    assert parse_axis("transcription=trapezoid")[1] == ("trapezoid",)


@pytest.mark.parametrize("text, fragment", [
    ("alpha", "NAME=VALUES"), ("beta=1,2", "not a sweepable option"), ("alpha=10:5:1", "START <= STOP"),
    ("alpha=1:5:0", "STEP > 0"), ("alpha=1,,2", "empty"), ("alpha=1,1", "repeated"), ("alpha=x", "not a number"),
    ("alpha=nan", "finite"), ("elements=2.5", "whole number"), ("switches=-1", ">= 0"),
    ("transcription=rk4", "not one of"), (f"alpha=0:{MAX_POINTS}:0.5", "at most"),
])
def test_bad_axes_say_what_would_work(text, fragment):
    with pytest.raises(GridError, match=fragment):
        parse_axis(text)


def test_grid_product_order_and_stable_keys():
    g = Grid((parse_axis("alpha=10,20"), parse_axis("rotation=30,60,90")))
    pts = g.points()
    assert g.size == 6 and pts[0] == {"alpha": 10.0, "rotation": 30.0} and pts[1] == {"alpha": 10.0, "rotation": 60.0}
    assert len({point_key(p) for p in pts}) == 6
    assert point_key({"rotation": 30.0, "alpha": 10.0}) == point_key(pts[0])  # key by value, not by order
    with pytest.raises(GridError, match="empty"):
        Grid(())


def test_toml_grid(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[grid]\nalpha = "10:20:5"\nrotation = [30, 60]\nduration = {start = 8, stop = 12, step = 2}\n'
                 'switches = "auto"\n[sweep]\nsimulate = ["feedforward"]\naxes = ["alpha", "rotation"]\n')
    axes, extra = load_toml(f)
    assert dict(axes) == {"alpha": (10.0, 15.0, 20.0), "rotation": (30.0, 60.0), "duration": (8.0, 10.0, 12.0),
                          "switches": ("auto",)}
    assert extra == {"simulate": ["feedforward"], "axes": ["alpha", "rotation"]}
    f.write_text("[grid]\nbogus = 3\n")
    with pytest.raises(GridError, match="not a sweepable option"):
        load_toml(f)
    f.write_text("[grid\n")
    with pytest.raises(GridError, match="not valid TOML"):
        load_toml(f)


# --- graspgait sweep -------------------------------------------------------------------------------------
def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_small_sweep_rows_and_infeasible_points(tmp_path):
    """One switch cannot reach 60° at alpha 15° (infeasible row with the reason); auto picks 2; the
    table has one typed row per point in grid order."""
    spec = SweepSpec(Grid((parse_axis("alpha=15"), parse_axis("switches=1,auto"))))
    res = run_sweep(spec, tmp_path / "s", LocalExecutor(1), planner=plan)
    rows = read_rows(res.table)
    assert [r["index"] for r in rows] == [0, 1] and res.n_run == 2
    assert rows[0]["status"] == "infeasible" and "try --switches 2" in rows[0]["error"]
    assert rows[1]["status"] == "solved" and rows[1]["n_switches"] == 2 and len(rows[1]["switch_times_s"]) == 2
    assert math.isclose(rows[1]["task_workspace_half_angle_rad"], math.radians(15))
    assert not (tmp_path / "s" / JOURNAL_NAME).exists() and res.figure.stat().st_size > 10_000


def test_sweep_over_landing_speeds_plans_each_and_records_it(tmp_path, capsys):
    """`graspgait sweep --grid landing_speed=...` (the option's grid name with an underscore) plans one
    task per landing speed, here on the coarsest grid and without replays; each row carries its speed,
    in the task's field and in the grid's column."""
    out = tmp_path / "s"
    code = main(["sweep", "--grid", "landing_speed=0.002,0.003", "--grid", "elements=6", "--workers", "1",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == EXIT_OK, err
    rows = read_rows(out / "sweep.parquet")
    assert [r["index"] for r in rows] == [0, 1]
    assert [r["task_landing_speed_m_s"] for r in rows] == [0.002, 0.003]
    assert [float(r["grid_landing-speed"]) for r in rows] == [0.002, 0.003]
    assert all(r["status"] == "solved" and r["n_switches"] == 2 for r in rows), rows
    assert rows[0]["cost"] != rows[1]["cost"]  # two tasks were planned, not one twice
    assert not [k for k in rows[0] if k.startswith(("feedforward_", "tracking_"))]  # nothing replayed


SWEEP48 = ["--grid", "alpha=10:45:5", "--grid", "rotation=15,30,60,90,120,180", "--grid", "switches=auto"]


@pytest.mark.slow
def test_48_task_sweep_same_table_with_every_executor(tmp_path):
    """local with 1 worker, local with 2, and Ray on a private local cluster give the same rows."""
    tables = {}
    for name, extra in (("local1", ["--workers", "1"]), ("local2", ["--workers", "2"]),
                        ("ray", ["--executor", "ray", "--workers", "2"])):
        out = tmp_path / name
        r = subprocess.run([str(EXE), "sweep", *SWEEP48, "--out", str(out), *extra], capture_output=True, text=True,
                           timeout=1800)
        assert r.returncode == 0, r.stderr[-2000:]
        tables[name] = _strip(read_rows(out / "sweep.parquet"))
    assert len(tables["local1"]) == 48
    for name in ("local2", "ray"):
        diff = [(a["index"], k, a[k], b[k]) for a, b in zip(tables["local1"], tables[name]) for k in a if a[k] != b[k]]
        assert not diff, (name, diff[:5])
    assert all(r["status"] == "solved" for r in tables["local1"])


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _wait_rows(journal: Path, k: int, proc: subprocess.Popen, timeout_s: float = 600) -> None:
    t0 = time.monotonic()
    while not (journal.exists() and len(journal.read_text().splitlines()) >= k):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < timeout_s
        time.sleep(0.05)


GRID8 = ["--grid", "alpha=15,20", "--grid", "rotation=40,50,60,70", "--grid", "switches=auto", "--simulate",
         "feedforward"]


@pytest.mark.slow
def test_killed_worker_task_is_retried_and_the_table_complete(tmp_path):
    out = tmp_path / "s"
    proc = subprocess.Popen([str(EXE), "sweep", *GRID8, "--out", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_rows(out / JOURNAL_NAME, 1, proc)
    kids = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    os.kill(kids[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-2000:]
    rows = read_rows(out / "sweep.parquet")
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8
    assert sum(r["retried"] for r in rows) == 1
    assert all(r["status"] == "solved" for r in rows)


@pytest.mark.slow
def test_interrupt_then_resume_redoes_nothing(tmp_path):
    out = tmp_path / "s"
    proc = subprocess.Popen([str(EXE), "sweep", *GRID8, "--out", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_rows(out / JOURNAL_NAME, 3, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "interrupted"
    finished = {line for line in (out / JOURNAL_NAME).read_text().splitlines()}
    assert 3 <= len(finished) < 8
    again = subprocess.run([str(EXE), "sweep", *GRID8, "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "--resume" in again.stderr  # a second sweep into it is refused
    r = subprocess.run([str(EXE), "sweep", *GRID8, "--out", str(out), "--resume", "--workers", "2"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"({8 - len(finished)} run now)" in r.stdout
    rows = read_rows(out / "sweep.parquet")
    assert sorted(r["index"] for r in rows) == list(range(8))


# --- the robustness study -----------------------------------------------------------------------------
def test_perturbation_draws_depend_on_seed_and_index_only():
    a = DEFAULT_DISTRIBUTION.sample(3, 17, 1e-4)
    assert a == DEFAULT_DISTRIBUTION.sample(3, 17, 1e-4)
    assert a != DEFAULT_DISTRIBUTION.sample(3, 18, 1e-4) and a != DEFAULT_DISTRIBUTION.sample(4, 17, 1e-4)
    draws = [DEFAULT_DISTRIBUTION.sample(0, i, 1e-4) for i in range(400)]
    inertia = np.array([d.disk_inertia_factor for d in draws])
    delay = np.array([d.control_delay_steps for d in draws])
    assert inertia.min() >= 0.9 and inertia.max() <= 1.1
    assert set(delay) == set(range(11))  # 0 .. 1 ms in 0.1 ms steps
    task = Task()
    pt = perturbed_task(task, a)
    assert pt.disk_inertia_kgm2 == pytest.approx(task.disk_inertia_kgm2 * a.disk_inertia_factor)
    assert pt.friction_coefficient == pytest.approx(task.friction_coefficient * a.friction_factor)
    ps = perturbed_settings(SimSettings(), a)
    assert ps.contact_dampratio == a.contact_dampratio
    assert ps.contact_timeconst_s == pytest.approx(SimSettings().contact_timeconst_s * a.contact_timeconst_factor)


@pytest.mark.slow
def test_robustness_study_same_file_with_one_and_two_workers(default_plan, tmp_path):
    a = run_study(default_plan, trials=6, seed=5, control="tracking", distribution="bench", workers=1)
    b = run_study(default_plan, trials=6, seed=5, control="tracking", distribution="bench", workers=2)
    assert study_text(a) == study_text(b)
    d = json.loads(study_text(a))
    assert d["format"] == ROBUSTNESS_FORMAT and d["trials"] == 6 and d["seed"] == 5
    assert set(d) == {"format", "plan", "control", "trials", "seed", "distribution", "n_passed", "success_rate",
                      "results"}
    assert d["distribution"] == BENCH.to_dict() and d["distribution"]["name"] == "bench"
    assert [r["index"] for r in d["results"]] == list(range(6))
    assert d["n_passed"] == sum(r["passed"] for r in d["results"])
    assert d["control"]["mode"] == "tracking" and set(d["control"]) == {"mode", "spec", "margins", "gains"}
    for r in d["results"]:
        assert r["passed"] == (r["failed"] == [])
        assert Perturbation(**r["perturbation"]) == BENCH.sample(5, r["index"], 1e-4)
    paths = write_study(a, tmp_path / "study")
    assert paths["json"].read_text() == study_text(a)
    assert paths["figure"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nominal_is_the_default_distribution(small_plan):
    """run_study's default is the nominal distribution, recorded by name and value."""
    study = run_study(small_plan, trials=1, seed=0, workers=1)
    assert study.distribution == NOMINAL.to_dict() and study.distribution["name"] == "nominal"
    assert study.results[0]["perturbation"] == DEFAULT_DISTRIBUTION.sample(0, 0, 1e-4).to_dict()


def test_envelope_sets_one_factor_at_a_time(small_plan, tmp_path):
    """Each value of each factor gets the same K draws of the distribution with that factor set; the
    file is deterministic, the figure is written."""
    factors = {"friction_factor": [0.5, 1.0], "control_delay_steps": [0, 3]}
    env = run_envelope(small_plan, factors=factors, trials=2, seed=4, workers=1)
    d = json.loads(envelope_text(env))
    assert d["format"] == "graspgait.envelope/1" and d["trials_per_value"] == 2 and d["seed"] == 4
    assert d["distribution"]["name"] == "nominal" and d["control"] == {"mode": "feedforward"}
    assert [f["factor"] for f in d["factors"]] == list(factors)
    for f, (name, values) in zip(d["factors"], factors.items()):
        assert [e["value"] for e in f["values"]] == values
        for e in f["values"]:
            assert e["trials"] == 2 and e["n_passed"] == sum(r["passed"] for r in e["results"])
            assert [r["index"] for r in e["results"]] == [0, 1]
    assert isinstance(d["factors"][1]["values"][1]["value"], int)
    again = run_envelope(small_plan, factors=factors, trials=2, seed=4, workers=2)
    assert envelope_text(again) == envelope_text(env)
    paths = write_envelope(env, tmp_path / "env")
    assert paths["json"].read_text() == envelope_text(env)
    assert paths["figure"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for bad, match in (({"gravity": [1.0]}, "unknown envelope factor"), ({"loop_delay_s": [-1e-3]}, ">= 0"),
                       ({"control_delay_steps": [1.5]}, "whole numbers"), ({"friction_factor": []}, "at least one")):
        with pytest.raises(PerturbationError, match=match):
            envelope_factors(bad)
