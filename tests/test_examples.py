"""The scripts in examples/: they run as documented, and the bouncing ball (a second hybrid system on the
general planner: two impacts as reset maps, a fixed or a free final time) meets its analytic answer."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from graspgait.planner import snapshot
from graspgait.planner.ocp import FreeTime, Problem, Status, solve, transcribe

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TRANSCRIPTIONS = ("hermite-simpson", "trapezoid")
VARIANTS = {"fixed final time": False, "free final time": True}

# Both transcriptions integrate constant-acceleration flight exactly, so times are off by IPOPT's
# convergence only (tol 1e-9; measured ~3e-13 s): the script's own bound.
TIME_TOL_S = 1e-6
# Reset, guard and apex rows hold to IPOPT's constraint tolerance (1e-10) and its bound push-off.
ROW_TOL = 1e-8
# The optimum is passive: ½∫a² is zero up to the solver's residual force (measured ~5e-24).
COST_TOL = 1e-10
# A force this large throughout the 1.46 s would cost ~1e-10 = COST_TOL, m/s².
FORCE_TOL = 1e-5
# Heights and velocities along the passive flight: TIME_TOL_S times g (velocity) or speed ≤ 4.5 m/s (height).
STATE_TOL = 1e-5
# A restitution 1 % off in the reset map moves t2 by ~2e-3 s: far beyond the time tolerance.
WRONG_E, MOVED_S = 0.79, 100 * TIME_TOL_S
# ... and the ball then needs a force to meet the analytic conditions (measured ½∫a² ≈ 5e-3).
FORCED_COST = 1e-4


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bb = _load("bouncing_ball")


def _run(script: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


# --- the scripts, as a user runs them ------------------------------------------------------------
def test_bouncing_ball_script_prints_planned_and_analytic_times(tmp_path):
    r = _run("bouncing_ball.py", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "(a) fixed final time: solved" in out and "(b) free final time: solved" in out
    assert out.count("planned") == 6 and out.count("analytic") >= 6
    assert out.rstrip().splitlines()[-1].startswith("largest difference") and ": OK" in out


def test_bouncing_ball_script_fails_on_a_wrong_model(tmp_path):
    r = _run("bouncing_ball.py", "--reset-restitution", str(WRONG_E), "--transcription", "trapezoid",
             cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAILED" in r.stdout


@pytest.mark.slow
def test_quickstart_plans_replays_and_writes_logs(tmp_path):
    r = _run("quickstart.py", "logs", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("Status.SOLVED [3.19"), lines[0]
    assert lines[1].startswith("passed: True"), lines[1]
    logs = tmp_path / "logs"
    for name in ("report.json", "sim.mcap", "session.rrd", "figure5.png", "model.xml", "scene.xml"):
        assert (logs / name).stat().st_size > 0, name
    report = json.loads((logs / "report.json").read_text())
    assert report["ok"] is True and all(report["passed"].values())  # every check passed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"], "writes only into the folder it is given"


# --- the bouncing ball's numbers -----------------------------------------------------------------
@pytest.fixture(scope="module")
def solved():
    """{(variant, transcription): result}, each solved once."""
    return {(v, tr): bb.plan(free, tr) for v, free in VARIANTS.items() for tr in TRANSCRIPTIONS}


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_switch_and_final_times_match_the_analytic_answer(solved, variant, tr):
    r = solved[variant, tr]
    assert r.status is Status.SOLVED, r.message
    ref = bb.analytic()
    assert abs(r.switch_times[0] - ref["t1"]) < TIME_TOL_S
    assert abs(r.switch_times[1] - ref["t2"]) < TIME_TOL_S
    assert abs(r.t_final - ref["t_final"]) < TIME_TOL_S
    assert r.t[-1] == r.t_final
    assert abs(r.cost) < COST_TOL
    np.testing.assert_allclose(r.u[:, 0], 0.0, atol=FORCE_TOL)  # passive: no force anywhere


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_each_impact_is_on_the_floor_and_reverses_the_velocity_by_e(solved, variant, tr):
    r = solved[variant, tr]
    ref = bb.analytic()
    y, v = r.x[:, 0], r.x[:, 1]
    for j in range(2):
        before, after = np.flatnonzero(r.phase == j)[-1], np.flatnonzero(r.phase == j + 1)[0]
        assert r.t[before] == r.t[after] == r.switch_times[j]
        assert abs(y[before]) < ROW_TOL and abs(y[after]) < ROW_TOL  # guard y = 0, y continuous
        assert abs(v[after] + bb.E * v[before]) < ROW_TOL  # v⁺ = −e·v⁻
        assert abs(v[before] - ref["v_minus"][j]) < STATE_TOL and abs(v[after] - ref["v_plus"][j]) < STATE_TOL
    # the motion is the passive flight in between: y(t) from the analytic phases at every point
    t1, t2 = ref["t1"], ref["t2"]
    v0 = math.sqrt(2 * bb.G * bb.H0)
    t = r.t
    y_ref = np.where(r.phase == 0, bb.H0 - bb.G * t**2 / 2,
                     np.where(r.phase == 1, bb.E * v0 * (t - t1) - bb.G * (t - t1) ** 2 / 2,
                              bb.E**2 * v0 * (t - t2) - bb.G * (t - t2) ** 2 / 2))
    np.testing.assert_allclose(y, y_ref, atol=STATE_TOL)


@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_the_ball_ends_at_its_apex(solved, variant, tr):
    r = solved[variant, tr]
    assert abs(r.x[-1, 1]) < ROW_TOL  # v = 0
    assert abs(r.x[-1, 0] - bb.analytic()["apex_height"]) < STATE_TOL  # e⁴·h0 (imposed in (b), reached in (a))
    assert r.x[r.phase == 2, 0].max() <= r.x[-1, 0] + ROW_TOL  # still rising until the end


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_a_wrong_restitution_in_the_reset_map_moves_the_switch_time(variant):
    r = bb.plan(VARIANTS[variant], "hermite-simpson", reset_restitution=WRONG_E)
    assert r.status is Status.SOLVED, r.message
    ref = bb.analytic()
    assert abs(r.switch_times[1] - ref["t2"]) > MOVED_S
    assert r.cost > FORCED_COST
    for j in range(2):
        before, after = np.flatnonzero(r.phase == j)[-1], np.flatnonzero(r.phase == j + 1)[0]
        assert abs(r.x[after, 1] + WRONG_E * r.x[before, 1]) < ROW_TOL  # the reset it was given


# --- a free final time without switches ----------------------------------------------------------
@pytest.mark.parametrize("tr", TRANSCRIPTIONS)
def test_a_single_phase_with_a_free_final_time(tr):
    """The ball's last flight alone: thrown up at v_up from the floor, apex v_up²/(2g) at t = v_up/g
    (no switch times: the free final time is the only time variable)."""
    v_up, g = 3.0, bb.G
    ocp = Problem(["y", "v"], ["a"], [], 0.0, FreeTime(1.0, 0.0, 5.0))
    ocp.add_phase("rise", lambda x, u, z: ca.vertcat(x[1], u[0] - g), lambda x, u, z: 0.5 * u[0] ** 2, elements=4)
    ocp.subject_to_initial(lambda pt: ca.vertcat(pt["y"], pt["v"] - v_up))
    ocp.subject_to_final(lambda pt: ca.vertcat(pt["y"] - v_up**2 / (2 * g), pt["v"]))
    r = solve(ocp, tr)
    assert r.status is Status.SOLVED, r.message
    assert r.switch_times.size == 0
    assert abs(r.t_final - v_up / g) < TIME_TOL_S


def test_a_free_final_time_snapshot_does_not_restore_for_a_fixed_final_time():
    blob = snapshot.snapshot(transcribe(bb.bouncing_ball(free_final_time=True)))
    assert snapshot.restore(bb.bouncing_ball(free_final_time=True), blob).Tf_idx.size == 1
    with pytest.raises(ValueError, match="free final time"):
        snapshot.restore(bb.bouncing_ball(free_final_time=False), blob)
