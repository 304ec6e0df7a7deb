"""A command's files appear in --out as one set or not at all: staged, then moved into place together;
an error, a full disk or an interrupt leaves --out exactly as it was."""

from __future__ import annotations

import errno
import hashlib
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

from graspgait.models import files
from graspgait.models.files import COMMIT_RECORD, OutputSet, recover_sets, target_of
from graspgait.pipeline.cli import OUTPUT_NAMES

GRASPGAIT = Path(sys.executable).with_name("graspgait")
NAMES = ("a.json", "b.bin", "c.txt")


def _digests(folder: Path) -> dict[str, str]:
    if not folder.exists():
        return {}
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.iterdir())}


def _write(stage: Path, tag: str, names=NAMES) -> None:
    for n in names:
        (stage / n).write_text(f"{tag} {n}\n")


def test_a_set_into_a_new_folder_appears_in_one_rename(tmp_path):
    out = tmp_path / "deep" / "out"
    with OutputSet(out, NAMES) as stage:
        _write(stage, "new")
        assert not out.exists() and stage.parent == out.parent
    assert sorted(p.name for p in out.iterdir()) == sorted(NAMES)
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"], "no staging folder is left"


def test_a_set_replaces_an_earlier_one_and_keeps_other_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    (out / "notes.txt").write_text("mine\n")
    (out / "replay.mp4").write_text("old video\n")
    with OutputSet(out, NAMES, remove=("replay.mp4",)) as stage:
        _write(stage, "new")
        assert stage.parent == out  # staged inside --out: its own file system
        assert (out / "a.json").read_text() == "old a.json\n", "the old set stays until the new one is complete"
    assert {n: (out / n).read_text() for n in NAMES} == {n: f"new {n}\n" for n in NAMES}
    assert (out / "notes.txt").read_text() == "mine\n" and not (out / "replay.mp4").exists()
    assert sorted(p.name for p in out.iterdir()) == sorted([*NAMES, "notes.txt"])


@pytest.mark.parametrize("fail", [OSError(errno.ENOSPC, "No space left on device"), KeyboardInterrupt()])
@pytest.mark.parametrize("existing", [False, True])
def test_a_set_that_fails_while_written_leaves_nothing(tmp_path, fail, existing):
    out = tmp_path / "a" / "out"
    if existing:
        out.mkdir(parents=True)
        _write(out, "old")
    before = _digests(tmp_path)
    with pytest.raises(type(fail)):
        with OutputSet(out, NAMES) as stage:
            _write(stage, "new", NAMES[:2])
            raise fail
    assert _digests(tmp_path) == before
    assert not (tmp_path / "a").exists() or existing, "the parents made for --out are removed again"


def test_a_failure_while_moving_the_set_puts_the_old_files_back(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    before = {n: (out / n).read_text() for n in NAMES}
    real = os.replace
    moved = []

    def flaky(src, dst, *a, **k):
        if str(dst).startswith(str(out)) and Path(dst).name in NAMES and ".old" not in str(dst):
            moved.append(dst)
            if len(moved) == 3:
                raise OSError(errno.EIO, "Input/output error", str(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(files.os, "replace", flaky)
    with pytest.raises(OSError):
        with OutputSet(out, NAMES) as stage:
            _write(stage, "new")
    assert {n: (out / n).read_text() for n in NAMES} == before
    assert sorted(p.name for p in out.iterdir()) == sorted(NAMES)


def test_interrupts_wait_while_the_set_moves(tmp_path, monkeypatch):
    """The commit runs inside `critical`: the command line passes its signal handling's `deferred`, so an
    interrupt that comes while the files move is raised once they are all in place."""
    from graspgait.pipeline.signals import SIGNALS

    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    SIGNALS.reset()
    SIGNALS.install()
    try:
        real = os.replace
        sent = []

        def replace_then_signal(src, dst, *a, **k):
            real(src, dst, *a, **k)
            if not sent and Path(dst).parent == out:
                sent.append(1)
                os.kill(os.getpid(), signal.SIGINT)  # handled at once: deferred, not raised here
        monkeypatch.setattr(files.os, "replace", replace_then_signal)
        with pytest.raises(KeyboardInterrupt):
            with OutputSet(out, NAMES, critical=SIGNALS.deferred) as stage:
                _write(stage, "new")
        assert sent
    finally:
        SIGNALS.restore()
        SIGNALS.reset()
    assert {n: (out / n).read_text() for n in NAMES} == {n: f"new {n}\n" for n in NAMES}, "all of the new set"


def test_a_set_whose_process_died_while_moving_it_is_completed(tmp_path):
    """kill -9 in the middle of the move: the commit record in the staging folder lets the next command
    into the folder complete it (the folder then holds the whole new set)."""
    out = tmp_path / "out"
    out.mkdir()
    _write(out, "old")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stage = out / f".{files.SET_MARK}{files._host()}-{dead.pid}-0123456789ab"
    stage.mkdir()
    _write(stage, "new")
    (stage / COMMIT_RECORD).write_text(json.dumps({"names": list(NAMES), "remove": []}))
    os.replace(stage / "a.json", out / "a.json")  # the dead process got this far
    unstarted = out / f".{files.SET_MARK}{files._host()}-{dead.pid}-ba9876543210"
    unstarted.mkdir()
    _write(unstarted, "other")
    sibling = tmp_path / f".out.{files.SET_MARK}{files._host()}-{dead.pid}-00000000000a"
    sibling.mkdir()
    live = out / f".{files.SET_MARK}{files._host()}-{os.getpid()}-00000000000b"
    live.mkdir()
    recover_sets(out)
    assert {n: (out / n).read_text() for n in NAMES} == {n: f"new {n}\n" for n in NAMES}
    assert not stage.exists() and not unstarted.exists() and not sibling.exists()
    assert live.exists(), "a live process's staging folder is left alone"


def test_errors_name_the_users_file_not_the_staging_folder(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OSError) as e:
        with OutputSet(out, NAMES) as stage:
            assert target_of(stage / ".sim.mcap.0123456789ab.tmp") == out / "sim.mcap"
            raise OSError(errno.ENOSPC, "No space left on device", str(stage / ".sim.mcap.0123456789ab.tmp"))
    assert e.value.filename == str(out / "sim.mcap")


# --- whole commands -----------------------------------------------------------------------------------------------
TASKS = (["--alpha", "20", "--rotation", "50"], ["--alpha", "15"])


def _complete_run(out: Path, alpha_deg: float) -> bool:
    """--out holds a complete, valid set of `run`, of the task with this alpha."""
    names = sorted(p.name for p in out.iterdir()) if out.exists() else []
    if names != sorted(OUTPUT_NAMES):
        return False
    from graspgait.planner.planfile import load_plan

    p = load_plan(out / "plan.json")
    report = json.loads((out / "report.json").read_text())
    return math.isclose(math.degrees(p.task.workspace_half_angle_rad), alpha_deg) and \
        report["format"] == "graspgait.report/1" and (out / "sim.mcap").stat().st_size > 100_000


def _mounted(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.mark.slow
def test_a_full_disk_leaves_out_as_it_was_and_names_the_file(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    # 600 kB holds no set; 6 MB holds one default run's set (about 4 MB, sim.mcap 2.3 MB of it with the
    # logs' envelopes) but not a second one staged beside it
    small, big = tmp_path / "600k", tmp_path / "6m"
    if not (_mounted(small, "600k") and _mounted(big, "6m")):
        pytest.skip("cannot mount a tmpfs here")
    try:
        r = subprocess.run([str(GRASPGAIT), "run", "--out", str(small)], capture_output=True, text=True, timeout=900)
        assert r.returncode == 2 and r.stderr.splitlines()[-1].startswith(f"error: cannot write '{small}/")
        assert "No space left on device" in r.stderr.splitlines()[-1] and ".graspgait-set" not in r.stderr
        assert list(small.iterdir()) == []
        r = subprocess.run([str(GRASPGAIT), "run", *TASKS[1], "--out", str(big)], capture_output=True, text=True,
                           timeout=900)
        assert r.returncode == 0, r.stderr  # the whole set fits in 6 MB
        before = _digests(big)
        for args, out in ((TASKS[0], big), (TASKS[0], big / "sub")):  # no room for a second set
            r = subprocess.run([str(GRASPGAIT), "run", *args, "--out", str(out)], capture_output=True, text=True,
                               timeout=900)
            assert r.returncode == 2 and "No space left on device" in r.stderr.splitlines()[-1], r.stderr
            assert str(out) in r.stderr.splitlines()[-1]
            assert _digests(big) == before, "the earlier run's files are untouched"
    finally:
        for m in (small, big):
            subprocess.run(["umount", str(m)], capture_output=True)


def _writing_window(out: Path) -> tuple[float, float, float]:
    """(start-up, when `run` starts writing, its end), s, of one run into `out`."""
    t0 = time.perf_counter()
    p = subprocess.Popen([str(GRASPGAIT), "run", *TASKS[0], "--out", str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    writing = None
    for line in p.stderr:
        if line.startswith("writing ") and writing is None:
            writing = time.perf_counter() - t0
    p.wait()
    assert p.returncode == 0 and writing is not None
    return 0.3, writing, time.perf_counter() - t0


@pytest.mark.slow
def test_thirty_interrupts_leave_out_with_the_old_set_or_the_whole_new_one(tmp_path):
    """SIGINT and SIGTERM at 30 random moments of `run` into an --out that holds an earlier run of another
    task: half anywhere in the run, half in its writing stage. Every time, --out holds exactly what it held
    before, or the complete new set."""
    out = tmp_path / "out"
    startup, writing, end = _writing_window(out)
    current = 0  # out holds a run of TASKS[0]
    rng = np.random.default_rng(24)
    outcomes = {"old set kept": 0, "new set complete": 0}
    for k in range(30):
        new = 1 - current
        sig = (signal.SIGINT, signal.SIGTERM)[k % 2]
        moment = float(rng.uniform(startup, end) if k < 15 else rng.uniform(max(startup, writing - 0.5), end + 0.5))
        before = _digests(out)
        p = subprocess.Popen([str(GRASPGAIT), "run", *TASKS[new], "--out", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        time.sleep(moment)
        p.send_signal(sig)
        _, err = p.communicate(timeout=900)
        assert "Traceback" not in err and "internal error" not in err, err
        after = _digests(out)
        if after == before:
            outcomes["old set kept"] += 1
            assert p.returncode in (130, 143, 0, 1), (moment, p.returncode, err)
        else:
            assert _complete_run(out, 15.0 if new == 1 else 20.0), (moment, sorted(after), err)
            outcomes["new set complete"] += 1
            current = new
        assert not [n for n in os.listdir(tmp_path) if "graspgait-set" in n], os.listdir(tmp_path)
        assert not [n for n in os.listdir(out) if n.startswith(".")], os.listdir(out)
    print(outcomes)
    assert sum(outcomes.values()) == 30
