"""`graspgait sweep --resume` keeps only rows it can prove are of this sweep (the same grid and replays,
every row checked); anything else is exit 2 with one line naming the file and what to do. Bad grid and
TOML values are exit 2 too."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from graspgait.pipeline.cli import EXIT_BAD_INPUT, EXIT_OK, main
from graspgait.validate.grid import Grid, SweepSpec, parse_axis
from graspgait.validate.sweep import JOURNAL_NAME, TABLE_NAME, read_rows

# every point is out of reach (alpha 5° cannot turn 60° with 0 or 1 switches): rows without a solve
GRID = ["--grid", "alpha=5,6", "--grid", "switches=0,1"]
SPEC = SweepSpec(Grid((parse_axis("alpha=5,6"), parse_axis("switches=0,1"))))


def _sweep(capsys, out: Path, *args: str) -> tuple[int, list[str], str]:
    code = main(["sweep", *args, "--out", str(out), "--workers", "1"])
    cap = capsys.readouterr()
    return code, [ln for ln in cap.err.splitlines() if ln.startswith("error")], cap.out


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished sweep of GRID: its table's rows."""
    out = tmp_path_factory.mktemp("done") / "s"
    assert main(["sweep", *GRID, "--out", str(out), "--workers", "1"]) == EXIT_OK
    return out, read_rows(out / TABLE_NAME)


def _journal(out: Path, rows: list[dict], spec_id: str = SPEC.rows_id) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / JOURNAL_NAME).write_text("".join(json.dumps({**r, "spec": spec_id}) + "\n" for r in rows))


def _refused(capsys, out: Path, *args: str, fragment: str) -> str:
    code, errors, _ = _sweep(capsys, out, *GRID, *args, "--resume")
    assert code == EXIT_BAD_INPUT and len(errors) == 1, (code, errors)
    assert fragment in errors[0], errors
    return errors[0]


def test_a_resumed_journal_is_kept_and_the_rest_is_run(tmp_path, capsys, finished):
    _, rows = finished
    out = tmp_path / "s"
    _journal(out, rows[1:3])
    with open(out / JOURNAL_NAME, "a") as f:
        f.write('{"index": 0, "key": "cut off wh')  # the last line of a sweep killed while writing it
    code, errors, stdout = _sweep(capsys, out, *GRID, "--resume")
    assert code == EXIT_OK, errors
    assert "(2 run now)" in stdout
    table = read_rows(out / TABLE_NAME)
    assert [r["index"] for r in table] == [0, 1, 2, 3] and len({r["key"] for r in table}) == 4
    assert not (out / JOURNAL_NAME).exists()


def test_another_grids_table_is_refused(tmp_path, capsys, finished):
    out = tmp_path / "s"
    assert main(["sweep", "--grid", "alpha=5,7", "--grid", "switches=0,1", "--out", str(out), "--workers", "1"]) == 0
    capsys.readouterr()
    before = (out / TABLE_NAME).read_bytes()
    line = _refused(capsys, out, fragment=f"{TABLE_NAME} is of another sweep")
    assert "resume with the same --grid" in line
    assert (out / TABLE_NAME).read_bytes() == before


def test_another_simulate_is_refused(tmp_path, capsys, finished):
    src, _ = finished
    out = tmp_path / "s"
    out.mkdir()
    (out / TABLE_NAME).write_bytes((src / TABLE_NAME).read_bytes())
    _refused(capsys, out, "--simulate", "feedforward", fragment="another sweep")


@pytest.mark.parametrize("damage", ["truncated", "one byte", "empty", "not parquet"])
def test_a_damaged_table_is_refused(tmp_path, capsys, finished, damage):
    src, _ = finished
    out = tmp_path / "s"
    out.mkdir()
    data = bytearray((src / TABLE_NAME).read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "one byte":
        data[len(data) // 3] ^= 0xFF
    elif damage == "empty":
        data = bytearray()
    else:
        data = bytearray(b"index,key\n0,abc\n")
    (out / TABLE_NAME).write_bytes(bytes(data))
    line = _refused(capsys, out, fragment=TABLE_NAME)
    assert "cannot be read" in line or "another" in line or "does not say" in line or "row" in line, line


def test_a_table_without_the_sweeps_record_is_refused(tmp_path, capsys, finished):
    src, _ = finished
    out = tmp_path / "s"
    out.mkdir()
    t = pq.read_table(src / TABLE_NAME).replace_schema_metadata(None)
    pq.write_table(t, out / TABLE_NAME)
    _refused(capsys, out, fragment="does not say which sweep")


JOURNAL_DAMAGE = {
    "a list, not an object": ("[1, 2]", "is not a sweep row"),
    "not JSON": ("{oops", "is not JSON"),
    "a number": ("5", "is not a sweep row"),
}


@pytest.mark.parametrize("case", list(JOURNAL_DAMAGE))
def test_a_journal_line_that_is_not_a_row_is_refused(tmp_path, capsys, finished, case):
    _, rows = finished
    out = tmp_path / "s"
    _journal(out, rows[:1])
    text, fragment = JOURNAL_DAMAGE[case]
    with open(out / JOURNAL_NAME, "a") as f:
        f.write(text + "\n")
    line = _refused(capsys, out, fragment=fragment)
    assert f"{JOURNAL_NAME} line 2" in line


def _forged(rows: list[dict], case: str) -> list[dict]:
    r = dict(rows[0])
    if case == "index of another point":
        r["index"] = 3
    elif case == "grid value altered":
        r["grid_alpha"] = 6.0
    elif case == "unknown point":
        r["key"] = "0123456789abcdef"
    elif case == "status invented":
        r["status"] = "great"
    elif case == "cost a string":
        r["cost"] = "cheap"
    elif case == "a column of another sweep":
        r["feedforward_passed"] = True
    elif case == "index a bool":
        r["index"] = False
    elif case == "point twice":
        return [rows[0], rows[0]]
    return [r]


FORGED = ["index of another point", "grid value altered", "unknown point", "status invented", "cost a string",
          "a column of another sweep", "index a bool", "point twice"]


@pytest.mark.parametrize("case", FORGED)
def test_a_forged_journal_row_is_refused(tmp_path, capsys, finished, case):
    _, rows = finished
    out = tmp_path / "s"
    _journal(out, _forged(rows, case))
    line = _refused(capsys, out, fragment=JOURNAL_NAME)
    assert "line" in line


def test_a_journal_of_another_sweep_is_refused(tmp_path, capsys, finished):
    _, rows = finished
    out = tmp_path / "s"
    _journal(out, rows[:2], spec_id="0123456789abcdef")
    _refused(capsys, out, fragment="a row of another sweep")
    _journal(out, [{k: v for k, v in r.items() if k != "spec"} for r in rows[:1]], spec_id=None)
    _refused(capsys, out, fragment="a row of another sweep")  # an older graspgait's journal: no spec


def test_a_table_with_a_forged_row_is_refused(tmp_path, capsys, finished):
    from graspgait.validate.sweep import table_bytes

    _, rows = finished
    out = tmp_path / "s"
    out.mkdir()
    bad = [dict(r) for r in rows]
    bad[2]["index"] = 0
    # table_bytes sorts by index: the same index twice, as a foreign table would have had
    (out / TABLE_NAME).write_bytes(table_bytes(bad, SPEC))
    _refused(capsys, out, fragment=TABLE_NAME)


# --- bad values -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, fragment", [
    (["--grid", "alpha=0:1:1e-320"], "more than 100000 values"),
    (["--grid", "alpha=-1e308:1e308:1"], "more than 100000 values"),
    (["--grid", "alpha=1_5"], "not a number"),
    (["--grid", "alpha=١٥"], "not a number"),
    (["--grid", "alpha=15", "--simulate", "feedforward,feedforward"], "repeated"),
    (["--grid", "alpha=15", "--connect-timeout", "0"], "--connect-timeout"),
])
def test_bad_grid_values_are_exit_2(tmp_path, capsys, args, fragment):
    code, errors, _ = _sweep(capsys, tmp_path / "s", *args)
    assert code == EXIT_BAD_INPUT and len(errors) == 1 and fragment in errors[0], errors
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("toml, fragment", [
    ("[grid]\nalpha = [15]\n[sweep]\nsimulate = 5\n", "simulate must be a list"),
    ("[grid]\nalpha = [15]\n[sweep]\nsimulate = [1]\n", "simulate must be a list"),
    ("[grid]\nalpha = [15]\n[sweep]\ntask_timeout_s = 'abc'\n", "task_timeout_s must be a number"),
    ("[grid]\nalpha = [15]\n[sweep]\ntask_timeout_s = true\n", "task_timeout_s must be a number"),
    ("[grid]\nalpha = [15]\n[sweep]\ntask_timeout_s = -1\n", "task_timeout_s must be a number"),
    ("[grid]\nalpha = [15]\n[sweep]\naxes = 5\n", "axes must be a list"),
    ("[grid]\nalpha = true\n", "give a string, a list"),
    ("[grid]\nalpha = {start = 0, stop = 1, step = 1e-320}\n", "more than 100000 values"),
    ("[grid]\nalpha = [15, [16]]\n", "not a number"),
    ("[grid]\nalpha = inf\n", "finite"),
])
def test_bad_toml_values_are_exit_2(tmp_path, capsys, toml, fragment):
    f = tmp_path / "s.toml"
    f.write_text(toml)
    code = main(["sweep", "--config", str(f), "--out", str(tmp_path / "s")])
    errors = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error")]
    assert code == EXIT_BAD_INPUT and len(errors) == 1 and fragment in errors[0], errors
    assert "internal error" not in errors[0]
