"""Feedback effort: report.json's feedback metrics, and the logs keeping every peak they decimate."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from graspgait.validate import scene
from graspgait.validate.events import WARNING, event_log
from graspgait.validate.logs import write_logs
from graspgait.validate.metrics import compute_report
from graspgait.validate.types import ContactEvent
from rrd_content import read_rrd_content
from synthetic import synthetic_plan, synthetic_replay

PEAK_RTOL = 0.01
"""The logged peak may differ from report.json's by 1 % (the brief's bound; the envelope keeps the very sample)."""


@pytest.fixture(scope="module")
def data():
    plan = synthetic_plan()
    return plan, synthetic_replay(plan)


def _with_spike(replay, sample: int, size_n: float):
    """The replay with a feedback series: a slow ripple and one spike on finger 2's x between two
    regular log samples (it lasts one replay step)."""
    fb = np.zeros((replay.t.size, 4))
    fb[:, 0] = 0.02 * np.sin(3.0 * replay.t)
    fb[:, 3] = 0.01 * np.cos(2.0 * replay.t)
    fb[sample, 2] = size_n
    return dataclasses.replace(replay, u_feedback=fb)


def test_feedforward_replay_has_zero_feedback(data):
    plan, replay = data
    m = compute_report(plan, replay).metrics
    for i in (1, 2):
        assert m[f"feedback_force_peak_finger{i}_N"] == 0.0 and m[f"feedback_force_rms_finger{i}_N"] == 0.0
        assert m[f"feedforward_force_rms_finger{i}_N"] > 0
    assert m["feedback_feedforward_rms_ratio"] == 0.0


def test_feedback_metrics_against_a_loop(data):
    """Peaks, their times and RMS against a plain per-sample loop over the series."""
    plan, replay = data
    rep = _with_spike(replay, 1234, 0.7)
    report = compute_report(plan, rep)
    m = report.metrics
    for k, i in enumerate((1, 2)):
        mag = [float(np.hypot(*rep.u_feedback[j, 2 * k: 2 * k + 2])) for j in range(rep.t.size)]
        ff = [float(np.hypot(*rep.u[j, 2 * k: 2 * k + 2])) for j in range(rep.t.size)]
        assert m[f"feedback_force_peak_finger{i}_N"] == pytest.approx(max(mag), rel=1e-12)
        assert m[f"feedback_force_peak_time_finger{i}_s"] == rep.t[mag.index(max(mag))]
        assert m[f"feedback_force_rms_finger{i}_N"] == pytest.approx(np.sqrt(np.mean(np.square(mag))), rel=1e-12)
        assert m[f"feedforward_force_rms_finger{i}_N"] == pytest.approx(np.sqrt(np.mean(np.square(ff))), rel=1e-12)
    assert m["feedback_force_peak_time_finger2_s"] == rep.t[1234]
    # the feedback metrics have no threshold: the verdict is the open-loop replay's
    assert report.passed == compute_report(plan, replay).passed
    assert not any("feedback" in k for k in report.thresholds)
    # the peak tracking errors come with their times
    pe = np.linalg.norm(rep.finger_pos_sim - rep.finger_pos_plan, axis=2) * 1e3
    j = int(np.argmax(pe[:, 1]))
    assert m["finger2_position_error_max_mm"] == pytest.approx(pe[j, 1]) and m["finger2_position_error_max_time_s"] == rep.t[j]
    ang = np.degrees(np.abs(rep.x_sim[:, 0] - rep.x_plan[:, 0]))
    assert m["max_angle_error_time_s"] == rep.t[int(np.argmax(ang))]
    for name in m:  # every numeric name ends in its unit or starts with n_
        assert name.startswith("n_") or name.rsplit("_", 1)[-1] in {"deg", "mm", "ms", "s", "N", "ratio"} \
            or name.endswith(("_per_s", "_deg_per_s")), name


def test_envelope_keeps_every_interval_extreme():
    """`logged_indices` with values: the regular samples, the last, and each column's min and max in every
    interval, checked against a loop over the intervals."""
    rng = np.random.default_rng(7)
    n, k = 1037, 10

    class R:  # only t and timestep_s are read
        t = np.arange(n) * 1e-3
        timestep_s = 1e-3

    v = rng.normal(size=(n, 3))
    v[5, 2] = np.nan  # non-finite entries are skipped
    idx = scene.logged_indices(R, 100.0, v)
    want = set(range(0, n, k)) | {n - 1}
    for a in range(0, n, k):
        for c in range(3):
            col = v[a:a + k, c]
            ok = np.isfinite(col)
            want |= {a + int(np.flatnonzero(ok)[np.argmin(col[ok])]), a + int(np.flatnonzero(ok)[np.argmax(col[ok])])}
    assert idx.tolist() == sorted(want)
    assert np.array_equal(scene.logged_indices(R, 100.0), np.array(sorted(set(range(0, n, k)) | {n - 1})))


def _mcap_peaks(path) -> dict[int, float]:
    peak = {1: 0.0, 2: 0.0}
    with open(path, "rb") as f:
        for *_, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/feedback"]):
            for i in (1, 2):
                peak[i] = max(peak[i], getattr(msg, f"finger{i}_feedback_N"))
    return peak


def _rrd_peaks(path) -> dict[int, float]:
    rec = read_rrd_content(path).stores["recording"]
    out = {}
    for i in (1, 2):
        col = rec[(f"/plots/feedback/finger{i}", "Scalars:scalars", False)]
        out[i] = float(dict(col.values)["[]"].reshape(-1, 2)[:, 1].max())  # columns: feedforward, feedback
    return out


def _check_logged_peaks(report, paths):
    got = json.loads(paths["report"].read_text())["metrics"]
    for source in (_mcap_peaks(paths["mcap"]), _rrd_peaks(paths["rrd"])):
        for i in (1, 2):
            assert source[i] == pytest.approx(got[f"feedback_force_peak_finger{i}_N"], rel=PEAK_RTOL)


def test_a_spike_between_log_samples_is_logged_at_its_height(data, tmp_path):
    plan, replay = data
    k = scene.decimation_step(replay.timestep_s, 100.0)
    j = 3 * k + k // 2  # half-way between two regular samples
    rep = _with_spike(replay, j, 0.561)
    report = compute_report(plan, rep)
    assert report.metrics["feedback_force_peak_finger2_N"] == pytest.approx(np.hypot(0.561, rep.u_feedback[j, 3]))
    _check_logged_peaks(report, write_logs(report, tmp_path, figure=False))


def test_tracking_run_peaks_in_mcap_and_rrd(small_plan, tmp_path):
    """A real tracking replay (the bench controller on noisy, delayed sensors): the feedback peak of the
    report, of sim.mcap and of session.rrd agree, and it is the replay's own maximum."""
    from graspgait.validate.simulate import simulate

    report = simulate(small_plan, control="tracking")
    fb = report.replay.u_feedback
    assert fb is not None and np.any(fb != 0)
    true = np.hypot(fb[:, 0::2], fb[:, 1::2]).max(axis=0)
    for i in (1, 2):
        assert report.metrics[f"feedback_force_peak_finger{i}_N"] == pytest.approx(true[i - 1], rel=1e-12)
    assert report.metrics["feedback_feedforward_rms_ratio"] > 0
    _check_logged_peaks(report, write_logs(report, tmp_path, figure=False))


def test_spurious_contact_events_are_warnings(data):
    """A make that no planned event explains is logged at WARNING; the planned ones are not."""
    plan, replay = data
    extra = ContactEvent(round(float(plan.switch_times[0]) + 0.7, 9), 1, "make")
    events = tuple(sorted(replay.contact_events + (extra,), key=lambda e: e.time_s))
    rep = dataclasses.replace(replay, contact_events=events)
    before = compute_report(plan, replay).metrics["n_spurious_contact_events"]
    report = compute_report(plan, rep)
    assert report.metrics["n_spurious_contact_events"] == before + 1
    observed = [e for e in event_log(plan, rep, report) if e.text.startswith("contact ")]
    warned = [e for e in observed if e.level == WARNING]
    assert len(warned) == before + 1 and all("spurious" in e.text for e in warned)
    assert any(e.time_s == extra.time_s and e.text.startswith("contact make: finger 1") for e in warned)
    assert len(observed) == len(events)
