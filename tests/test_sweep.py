"""graspgait sweep: grids, the table, the same rows whatever the executor, kills and resumes."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from graspgait.validate.executor import LocalExecutor
from graspgait.validate.grid import MAX_POINTS, Grid, GridError, SweepSpec, load_toml, parse_axis, point_key
from graspgait.validate.sweep import JOURNAL_NAME, TIMING_COLUMNS, read_rows, run_sweep

EXE = Path(sys.executable).with_name("graspgait")


# --- grids ---------------------------------------------------------------------------------------------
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


# --- sweeps -----------------------------------------------------------------------------------------------
def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def test_small_sweep_rows_and_infeasible_points(tmp_path):
    """One switch cannot reach 60° at alpha 15° (infeasible row with the reason); auto picks 2; the
    table has one typed row per point in grid order."""
    spec = SweepSpec(Grid((parse_axis("alpha=15"), parse_axis("switches=1,auto"))))
    from graspgait.planner.grasp import plan

    res = run_sweep(spec, tmp_path / "s", LocalExecutor(1), planner=plan)
    rows = read_rows(res.table)
    assert [r["index"] for r in rows] == [0, 1] and res.n_run == 2
    assert rows[0]["status"] == "infeasible" and "try --switches 2" in rows[0]["error"]
    assert rows[1]["status"] == "solved" and rows[1]["n_switches"] == 2 and len(rows[1]["switch_times_s"]) == 2
    assert math.isclose(rows[1]["task_workspace_half_angle_rad"], math.radians(15))
    assert not (tmp_path / "s" / JOURNAL_NAME).exists() and res.figure.stat().st_size > 10_000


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
