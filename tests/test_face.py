"""The Python face for studies and notebooks: graspgait.sweep, executors as context managers, reprs, series
by name, Figure 5 into given axes, and MuJoCo's warnings kept out of the working folder."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import graspgait
from graspgait.validate.metrics import compute_report
from graspgait.models.state import STATE_NAMES
from graspgait.models.task import Task
from graspgait.validate.executor import make_executor
from synthetic import synthetic_plan, synthetic_replay

HAVE_PANDAS = importlib.util.find_spec("pandas") is not None
SWEEP_GRID = {"alpha": [20], "rotation": "30,40", "elements": [6]}
"""Two small tasks (6 elements per phase): a sweep that plans in seconds."""


def _script(tmp_path, body: str) -> subprocess.CompletedProcess:
    path = tmp_path / "study_script.py"
    path.write_text(textwrap.dedent(body))
    return subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=600, cwd=tmp_path)


def test_sweep_without_main_guard_is_named_in_one_line(tmp_path):
    """Spawned workers import the main script again; a sweep at its top level is refused with a line that
    names the script and the fix, instead of every row failing with "worker died twice"."""
    r = _script(tmp_path, f"""
        import graspgait
        graspgait.sweep(grid={SWEEP_GRID!r}, workers=1, out="sw")
        """)
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert "study_script.py" in last and 'if __name__ == "__main__":' in last, r.stderr[-2000:]
    assert "worker died" not in r.stderr
    assert not (tmp_path / "sw" / "sweep.parquet").exists()


def test_sweep_from_python_returns_the_table(tmp_path):
    r = _script(tmp_path, f"""
        import graspgait
        if __name__ == "__main__":
            with graspgait.make_executor("local", workers=1) as ex:
                t = graspgait.sweep(grid={SWEEP_GRID!r}, executor=ex, out="sw")
            rows = t.to_dict("records") if hasattr(t, "to_dict") else list(t.rows)
            print(type(t).__name__, len(t), sorted({{r["status"] for r in rows}}), [r["grid_rotation"] for r in rows])
        """)
    assert r.returncode == 0, r.stderr[-2000:]
    kind, n, rest = r.stdout.split(" ", 2)
    assert kind == ("DataFrame" if HAVE_PANDAS else "SweepTable") and int(n) == 2
    assert "'solved'" in rest and rest.strip().endswith("[30.0, 40.0]")  # grid order
    assert (tmp_path / "sw" / "sweep.parquet").exists() and (tmp_path / "sw" / "sweep.png").exists()


def test_executor_is_a_context_manager():
    with make_executor("local", workers=1) as ex:
        assert [r.value for r in ex.map(abs, [-1, -2])] == [1, 2]


def test_reprs_are_one_line_and_name_the_result():
    plan = synthetic_plan()
    text = repr(plan)
    assert "\n" not in text and text.startswith("Plan(") and "3.220" in text and "7.010" in text
    assert f"{plan.cost:.6g}" in text
    rep = synthetic_replay(plan)
    assert "\n" not in repr(rep) and repr(rep).startswith("Replay(")
    report = compute_report(plan, rep)
    name, score = report.worst_metric()
    text = repr(report)
    assert "\n" not in text and text.startswith("Report(") and name in text and len(text) < 200
    assert ("passed" in text) == report.passed
    ratios = {k: report.metrics[k] / v for k, v in report.thresholds.items() if v > 0 and report.metrics[k] is not None}
    assert score >= max(ratios.values())  # the worst metric is the one furthest toward its limit
    for html in (plan._repr_html_(), rep._repr_html_(), report._repr_html_()):
        assert html.startswith("<table>") and "</table>" in html


def test_series_by_name():
    plan = synthetic_plan()
    np.testing.assert_array_equal(plan.column("u1x"), plan.u[:, 0])
    np.testing.assert_array_equal(plan.column("t"), plan.t)
    rep = synthetic_replay(plan)
    j = STATE_NAMES.index("theta1")
    np.testing.assert_array_equal(rep.column("theta1"), rep.x_sim[:, j])
    np.testing.assert_array_equal(rep.column("theta1_plan"), rep.x_plan[:, j])
    np.testing.assert_array_equal(rep.column("in_contact2"), rep.in_contact[:, 1])
    assert all(rep.column(n).shape == rep.t.shape for n in rep.column_names)
    with pytest.raises(KeyError, match="theta1"):
        rep.column("theta3")


def test_to_pandas_or_a_clear_import_error():
    plan = synthetic_plan()
    if HAVE_PANDAS:
        df = plan.to_pandas()
        assert list(df.columns) == list(plan.column_names) and len(df) == plan.t.size
    else:
        with pytest.raises(ImportError, match="Plan.to_pandas needs pandas.*pip install pandas"):
            plan.to_pandas()


def _curves(ax) -> int:
    """The data curves of a Figure 5 panel (not its switch and workspace-edge rules)."""
    return sum(line.get_label().endswith((" plan", " MuJoCo")) for line in ax.lines)


def test_figure5_draws_into_given_axes():
    from matplotlib.figure import Figure

    plan = synthetic_plan()
    rep = synthetic_replay(plan)
    fig = Figure()
    axes = fig.subplots(2, 1)
    assert graspgait.figure5(plan, rep, ax=axes) == tuple(axes)
    assert [_curves(a) for a in axes] == [6, 6]  # three curves, plan and MuJoCo each
    fig2 = Figure()
    alone = fig2.subplots(2, 1)
    graspgait.figure5(plan, ax=alone)
    assert [_curves(a) for a in alone] == [3, 3]


_NAN_STEP = """
import mujoco, numpy as np
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size=".1"/></body></worldbody></mujoco>')
d = mujoco.MjData(m)
d.qpos[:] = np.nan
{wrap}mujoco.mj_step(m, d)
"""


def test_mujoco_warnings_leave_no_log_file(tmp_path):
    """A NaN state makes MuJoCo warn: by default it writes MUJOCO_LOG.TXT into the working folder (the
    oracle that the warning happens); inside simulate's handling it goes to the logger instead."""
    bare = tmp_path / "bare"
    bare.mkdir()
    subprocess.run([sys.executable, "-c", _NAN_STEP.format(wrap="")], cwd=bare, check=True, timeout=120)
    assert (bare / "MUJOCO_LOG.TXT").exists()
    ours = tmp_path / "ours"
    ours.mkdir()
    code = ("from graspgait.validate.simulate import _mujoco_warnings_logged\n"
            + _NAN_STEP.format(wrap="with _mujoco_warnings_logged(): "))
    r = subprocess.run([sys.executable, "-c", code], cwd=ours, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not (ours / "MUJOCO_LOG.TXT").exists()
    assert "MuJoCo: " in r.stderr and "QPOS" in r.stderr.upper()  # logged (root logger's last resort)
