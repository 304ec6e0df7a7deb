"""`graspgait sweep`: plan (and optionally replay) every task of a grid, on the executor layer.

Writes into the out folder:
- `sweep.parquet` — one row per grid point (columns in docs/formats.md), in grid order; pandas
  (`pd.read_parquet`) and polars (`pl.read_parquet`) read it directly;
- `sweep.png` — heatmaps over two axes: the switch count chosen (feasibility), the cost, and whether each
  replay passed, with the geometric reach bound drawn where the axes are alpha and rotation;
- `sweep.journal.jsonl` while it runs — every finished row as soon as it finishes, so an interrupted
  sweep loses nothing: `--resume` keeps those rows and runs only the missing points. Every row carries
  the hash of its grid and replays (`SweepSpec.rows_id`), as the table's metadata does, and `--resume`
  keeps only rows it can prove are of this sweep (`resumable_rows`): anything else is an error.

The same grid gives the same rows (timing columns aside) whatever the executor or worker count.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, ContextManager

import numpy as np

from graspgait.models.files import OutputSet, atomic_write_bytes
from graspgait.planner.status import STATUSES
from graspgait.validate.executor import TaskResult
from graspgait.validate.grid import AXES, SweepSpec, point_key

TABLE_NAME, FIGURE_NAME, JOURNAL_NAME = "sweep.parquet", "sweep.png", "sweep.journal.jsonl"
SWEEP_NAMES = (TABLE_NAME, FIGURE_NAME, JOURNAL_NAME)
TIMING_COLUMNS = ("solve_time_s", "wall_s")
"""Columns that measure time: the only ones allowed to differ between two runs of the same grid."""
REPLAY_METRICS = ("final_angle_error_deg", "max_angle_error_deg", "finger_position_error_max_mm",
                  "switch_timing_error_ms", "n_spurious_contact_events", "n_missing_contact_events")
"""The replay metrics kept per control mode (report.json has them all)."""
CONTROLS = ("feedforward", "tracking")
ANNOTATE_MAX_CELLS = 200
"""Up to this many cells, the switch-count map writes its number in each cell."""


class SweepError(ValueError):
    """A sweep that cannot start as asked (the message says what would work)."""


# --- one grid point (runs in a worker) -------------------------------------------------------------
def point_task(point: dict[str, Any]):
    """(Task, PlannerOptions, switches) of a grid point (the option table's converters); options not on
    the grid keep their defaults; switches is "auto" or None (the task's count)."""
    from graspgait.planner.options import task_and_options

    task, options, switches = task_and_options(point)
    return task, options, ("auto" if switches == "auto" else None)


def run_point(item: tuple[dict[str, Any], tuple[str, ...], Callable]) -> dict[str, Any]:
    """Plan one grid point with the sweep's planner and replay it per control mode: its table row
    (without key/index). item = (point, control modes, planner), the planner being a picklable
    `plan(task, options, switches=...) -> Plan` (the grasp gait's `graspgait.planner.grasp.plan`)."""
    import time

    from graspgait.models.task import TaskError
    from graspgait.planner.status import InfeasibleTaskError

    point, controls, plan = item
    t0 = time.perf_counter()
    row: dict[str, Any] = {"status": "invalid", "n_switches": None, "switch_times_s": None, "cost": None,
                           "iterations": None, "max_violation": None, "solve_time_s": None, "error": None}
    try:
        task, options, switches = point_task(point)
    except (TaskError, ValueError) as e:
        row["error"] = str(e)
        return row
    row.update({f"task_{k}": v for k, v in task.to_dict().items() if k != "modes"})
    try:
        p = plan(task, options, switches=switches)
    except InfeasibleTaskError as e:
        row.update(status="infeasible", error=str(e))
        return row
    row.update(status=p.status.value, n_switches=p.task.n_switches,
               switch_times_s=[float(v) for v in p.switch_times], cost=float(p.cost),
               iterations=int(p.solver.get("iterations", -1)), max_violation=float(p.max_violation),
               solve_time_s=float(p.solver.get("solve_time_s", float("nan"))),
               error=None if p.ok else p.message)
    if p.ok and controls:
        from graspgait.validate.simulate import simulate  # MuJoCo: only a worker that replays loads it

        for control in controls:
            report = simulate(p) if control == "feedforward" else simulate(p, control=control)
            row[f"{control}_passed"] = bool(report.passed)
            row[f"{control}_failed"] = ",".join(report.failed)
            for m in REPLAY_METRICS:
                row[f"{control}_{m}"] = report.metrics.get(m)
    row["wall_s"] = time.perf_counter() - t0
    return row


# --- the table -------------------------------------------------------------------------------------
def _columns(spec: SweepSpec) -> list[tuple[str, str]]:
    """(name, arrow type) of every column, in order."""
    from graspgait.models.task import Task

    cols = [("index", "int64"), ("key", "string")]
    for name in spec.grid.names:
        cols.append((f"grid_{name}", "string" if AXES[name].kind in ("switches", "choice") else
                     ("int64" if AXES[name].kind == "int" else "float64")))
    for f in dataclasses.fields(Task):
        kind = "list<float64>" if f.name == "finger_mass_kg" else ("int64" if f.name == "n_switches" else "float64")
        cols.append((f"task_{f.name}", kind))
    cols += [("status", "string"), ("n_switches", "int64"), ("switch_times_s", "list<float64>"),
             ("cost", "float64"), ("iterations", "int64"), ("max_violation", "float64"),
             ("solve_time_s", "float64")]
    for c in spec.simulate:
        cols += [(f"{c}_passed", "bool"), (f"{c}_failed", "string")]
        cols += [(f"{c}_{m}", "int64" if m.startswith("n_") else "float64") for m in REPLAY_METRICS]
    cols += [("error", "string"), ("retried", "bool"), ("wall_s", "float64")]
    return cols


def _arrow_type(kind: str):
    import pyarrow as pa

    return {"int64": pa.int64(), "float64": pa.float64(), "string": pa.string(), "bool": pa.bool_(),
            "list<float64>": pa.list_(pa.float64())}[kind]


def table_bytes(rows: list[dict[str, Any]], spec: SweepSpec) -> bytes:
    """The Parquet file of the rows (sorted by index), every column typed, missing values null."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: r["index"])
    cols = _columns(spec)
    arrays = []
    for name, kind in cols:
        vals = [r.get(name) for r in rows]
        if kind == "float64":
            vals = [None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v) for v in vals]
        elif kind == "string":
            vals = [None if v is None else str(v) for v in vals]
        arrays.append(pa.array(vals, type=_arrow_type(kind)))
    table = pa.Table.from_arrays(arrays, names=[n for n, _ in cols])
    table = table.replace_schema_metadata({TABLE_METADATA_KEY: json.dumps(
        {"format": TABLE_FORMAT, "rows_id": spec.rows_id, **spec.rows_record()}, sort_keys=True)})
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def read_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a sweep.parquet as dicts."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


# --- what --resume may keep ---------------------------------------------------------------------------
TABLE_FORMAT = "graspgait.sweep/1"
TABLE_METADATA_KEY = "graspgait.sweep"
"""sweep.parquet's schema metadata key: {"format", "rows_id", "grid", "simulate"} (the spec its rows are of)."""
ROW_STATUSES = STATUSES + ("invalid", "error")
"""A row's status: how its solve ended, "infeasible" (no switch count can), "invalid" (its task is not one)
or "error" (its worker failed)."""
_FIX = "resume with the same --grid/--config and --simulate, or remove it (its points run again), or choose another --out"


def _kind_ok(v: Any, kind: str) -> bool:
    if v is None:
        return True
    if kind == "int64":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "float64":
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if kind == "string":
        return isinstance(v, str)
    if kind == "bool":
        return isinstance(v, bool)
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def _check_row(row: Any, where: str, spec: SweepSpec, index_of: dict[str, int], points: list, cols: dict) -> dict:
    """A row `--resume` may keep: an object of this spec's columns, each of its type, for a point of this
    grid (its key, the grid values of that key, the index the grid gives it). SweepError otherwise."""
    if not isinstance(row, dict):
        raise SweepError(f"{where} is not a sweep row (a JSON object) but {type(row).__name__}; {_FIX}")
    key = row.get("key")
    if key not in index_of:
        raise SweepError(f"{where} is the row of a point not on this grid (key {str(key)[:20]!r}); {_FIX}")
    i = index_of[key]
    if row.get("index") != i or isinstance(row.get("index"), bool):
        raise SweepError(f"{where} gives point {key} the index {row.get('index')!r}; the grid gives it {i} (the row "
                         f"was altered); {_FIX}")
    for name in spec.grid.names:
        want = points[i][name]
        want = str(want) if cols.get(f"grid_{name}") == "string" else want
        if row.get(f"grid_{name}") != want:
            raise SweepError(f"{where}: grid_{name} = {row.get(f'grid_{name}')!r} is not point {i}'s value "
                             f"{points[i][name]!r} (the row was altered); {_FIX}")
    unknown = sorted(set(row) - set(cols) - {"spec"})
    if unknown:
        raise SweepError(f"{where} has columns this sweep does not make ({', '.join(unknown[:3])}); {_FIX}")
    bad = next((c for c, kind in cols.items() if not _kind_ok(row.get(c), kind)), None)
    if bad is not None:
        raise SweepError(f"{where}: {bad} = {str(row.get(bad))[:40]!r} is not of type {cols[bad]}; {_FIX}")
    if row.get("status") not in ROW_STATUSES:
        raise SweepError(f"{where}: status {str(row.get('status'))[:40]!r} is not one of {', '.join(ROW_STATUSES)}; "
                         f"{_FIX}")
    return {c: row.get(c) for c in cols}


def _table_form(row: Any, cols: dict) -> Any:
    """A journal row as the table holds it (`table_bytes`: strings for the string columns, None for NaN)."""
    if not isinstance(row, dict):
        return row
    out = dict(row)
    for c, kind in cols.items():
        v = out.get(c)
        if kind == "string" and isinstance(v, (int, float)) and not isinstance(v, bool):
            out[c] = str(v)
        elif kind == "float64" and isinstance(v, float) and math.isnan(v):
            out[c] = None
    return out


def _journal_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every complete line; a last line without its newline (a sweep killed while
    writing it) is cut off the file, so rows appended from now on start on a line of their own."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as e:
        raise SweepError(f"--out's {path.name} cannot be read ({e.strerror}); choose another --out") from None
    end = data.rfind(b"\n") + 1
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    try:
        text = data[:end].decode("utf-8")
    except UnicodeDecodeError as e:
        raise SweepError(f"{path.name} is not UTF-8 text (byte {e.start}); {_FIX}") from None
    return [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip()]


def resumable_rows(spec: SweepSpec, out_dir: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The rows of an earlier run of this sweep that `--resume` keeps, by point key: from sweep.parquet
    (whose metadata must name this grid and these replays) and the journal (each row must carry this
    spec's `rows_id`), every row checked (`_check_row`); a journal row replaces the table's row of its
    point. Keys are unique in each file.

    Raises:
        SweepError: a file that cannot be read, of another spec, or with a row that is not one of this sweep
            (one line: the file, what is wrong, what to do).
    """
    out = Path(out_dir)
    points = spec.grid.points()
    index_of = {point_key(p): i for i, p in enumerate(points)}
    cols = dict(_columns(spec))
    done: dict[str, dict[str, Any]] = {}
    table = out / TABLE_NAME
    if table.exists():
        import pyarrow.parquet as pq

        try:
            t = pq.read_table(table)
            meta = json.loads((t.schema.metadata or {}).get(TABLE_METADATA_KEY.encode(), b"null"))
        except Exception as e:  # pyarrow's errors for a truncated or damaged file: no common base class
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise SweepError(f"--out's {TABLE_NAME} cannot be read ({first[:160]}); remove it (its points run "
                             f"again) or choose another --out") from None
        if not isinstance(meta, dict) or meta.get("format") != TABLE_FORMAT:
            raise SweepError(f"--out's {TABLE_NAME} does not say which sweep it is of (no {TABLE_METADATA_KEY} "
                             f"metadata: another program or graspgait version wrote it); {_FIX}")
        if meta.get("rows_id") != spec.rows_id:
            raise SweepError(f"--out's {TABLE_NAME} is of another sweep (grid {meta.get('grid')!r:.80}, simulate "
                             f"{meta.get('simulate')!r}); {_FIX}")
        if [f.name for f in t.schema] != list(cols):
            raise SweepError(f"--out's {TABLE_NAME} has other columns than this sweep makes; {_FIX}")
        for n, row in enumerate(t.to_pylist()):
            r = _check_row(row, f"{TABLE_NAME} row {n}", spec, index_of, points, cols)
            if r["key"] in done:
                raise SweepError(f"{TABLE_NAME} row {n} repeats point {r['index']}; {_FIX}")
            done[r["key"]] = r
    seen: set[str] = set()
    for n, line in _journal_lines(out / JOURNAL_NAME):
        where = f"{JOURNAL_NAME} line {n}"
        try:
            row = json.loads(line)
        except ValueError:
            raise SweepError(f"{where} is not JSON; {_FIX}") from None
        if isinstance(row, dict) and row.get("spec") != spec.rows_id:
            raise SweepError(f"{where} is a row of another sweep (another grid or --simulate, or another "
                             f"graspgait version); {_FIX}")
        r = _check_row(_table_form(row, cols), where, spec, index_of, points, cols)
        if r["key"] in seen:
            raise SweepError(f"{where} repeats point {r['index']}; {_FIX}")
        seen.add(r["key"])
        done[r["key"]] = r
    return done


def _append_journal(path: Path, row: dict[str, Any]) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row, sort_keys=True, allow_nan=True) + "\n")
        f.flush()
        os.fsync(f.fileno())


# --- the sweep -------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SweepResult:
    """A finished sweep: its rows in grid order and the files written."""

    rows: tuple[dict[str, Any], ...]
    table: Path
    figure: Path
    n_run: int  # points run in this invocation (the rest came from --resume)


def check_out_dir(out: Path, resume: bool) -> None:
    """Refuse, before any work, an out folder that would mix two sweeps."""
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {str(out)!r} exists and is not a directory")
    if not resume and ((out / JOURNAL_NAME).exists() or (out / TABLE_NAME).exists()):
        raise SweepError(f"--out {str(out)!r} already holds a sweep; add --resume to complete it, or choose "
                         f"another --out")


def run_sweep(spec: SweepSpec, out_dir: str | os.PathLike, executor, *, planner: Callable, resume: bool = False,
              progress: Callable[[int, int], None] | None = None,
              critical: Callable[[], ContextManager] = contextlib.nullcontext) -> SweepResult:
    """Run every grid point not already done, write sweep.parquet and sweep.png into `out_dir`.

    Args:
        spec: the grid, the control modes to replay with, the figure axes, the task timeout.
        out_dir: the out folder (created).
        executor: an engine of `graspgait.validate.executor` (local or ray).
        planner: `plan(task, options, switches=...) -> Plan`, picklable (a module-level function: the
            workers call it), e.g. `graspgait.planner.grasp.plan`.
        resume: keep the rows of an earlier, interrupted run of this sweep in `out_dir` (only rows it can
            prove are of this grid and these replays: `resumable_rows`).
        progress: called with (done, total) over the points run now.
        critical: holds off interrupts while the table and the figure move into place (the command line
            passes its signal handling's `deferred`).
    """
    out = Path(out_dir)
    check_out_dir(out, resume)
    out.mkdir(parents=True, exist_ok=True)
    journal = out / JOURNAL_NAME
    points = spec.grid.points()
    keys = [point_key(p) for p in points]
    done: dict[str, dict[str, Any]] = resumable_rows(spec, out) if resume else {}
    todo = [i for i, k in enumerate(keys) if k not in done]

    def on_result(res: TaskResult) -> None:
        i = todo[res.index]
        p = points[i]
        row = dict(res.value) if res.ok else {"status": "error", "error": res.error}
        row.update(index=i, key=keys[i], retried=res.retried, spec=spec.rows_id,
                   **{f"grid_{n}": p[n] for n in spec.grid.names})
        row.setdefault("wall_s", res.seconds)
        _append_journal(journal, row)
        done[keys[i]] = row

    items = [(points[i], tuple(spec.simulate), planner) for i in todo]
    if items:
        executor.map(run_point, items, on_result=on_result, progress=progress, task_timeout_s=spec.task_timeout_s)
    rows = sorted(done.values(), key=lambda r: r["index"])
    if [r["index"] for r in rows] != list(range(len(points))):  # every point once: a bug otherwise
        raise RuntimeError(f"the sweep's rows are not one per grid point ({len(rows)} rows, {len(points)} points)")
    # the table and the figure as one set (`models.files.OutputSet`); the journal goes once both are in place
    with OutputSet(out, (TABLE_NAME, FIGURE_NAME), critical=critical) as stage:
        atomic_write_bytes(stage / TABLE_NAME, table_bytes(rows, spec))
        write_figure(rows, spec, stage / FIGURE_NAME)
    journal.unlink(missing_ok=True)
    return SweepResult(rows=tuple(rows), table=out / TABLE_NAME, figure=out / FIGURE_NAME, n_run=len(items))


# --- the figure ------------------------------------------------------------------------------------
def figure_axes(spec: SweepSpec) -> tuple[str, str] | None:
    """The two axes the heatmaps are drawn over: as asked, else the first two numeric axes with at
    least two values (None when the grid has fewer)."""
    if spec.figure_axes:
        return spec.figure_axes
    numeric = [n for n, v in spec.grid.axes if AXES[n].kind in ("float", "int") and len(v) >= 2]
    return (numeric[0], numeric[1]) if len(numeric) >= 2 else None


def _cell_edges(vals: np.ndarray) -> np.ndarray:
    if vals.size == 1:
        return np.array([vals[0] - 0.5, vals[0] + 0.5])
    mid = (vals[1:] + vals[:-1]) / 2
    return np.concatenate([[vals[0] - (mid[0] - vals[0])], mid, [vals[-1] + (vals[-1] - mid[-1])]])


def write_figure(rows: list[dict[str, Any]], spec: SweepSpec, path: Path) -> None:
    """sweep.png: feasibility / fewest switches, cost, and replay pass over two axes (see module doc)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm
    from matplotlib.figure import Figure

    axes = figure_axes(spec)
    fig_panels = 2 + len(spec.simulate)
    fig = Figure(figsize=(4.6 * fig_panels, 4.4), dpi=110)
    if axes is None:
        ax = fig.subplots(1, 1)
        ok = sum(r.get("status") == "solved" for r in rows)
        ax.text(0.5, 0.5, f"{ok} of {len(rows)} tasks solved\n(no two numeric axes with >= 2 values to map)",
                ha="center", va="center")
        ax.set_axis_off()
    else:
        xa, ya = axes
        xv = np.array(sorted(set(spec.grid.values(xa))), float)
        yv = np.array(sorted(set(spec.grid.values(ya))), float)
        others = [n for n, v in spec.grid.axes if n not in axes and len(v) > 1]
        shape = (yv.size, xv.size)
        nsw, cost = np.full(shape, np.nan), np.full(shape, np.nan)
        passes = {c: np.full(shape, np.nan) for c in spec.simulate}
        cells: dict[tuple[int, int], list[dict]] = {}
        for r in rows:
            ix = int(np.searchsorted(xv, float(r[f"grid_{xa}"])))
            iy = int(np.searchsorted(yv, float(r[f"grid_{ya}"])))
            cells.setdefault((iy, ix), []).append(r)
        for (iy, ix), rs in cells.items():
            solved = [r for r in rs if r.get("status") == "solved"]
            if solved:
                nsw[iy, ix] = min(r["n_switches"] for r in solved)  # the fewest over the other axes
                cost[iy, ix] = float(np.median([r["cost"] for r in solved]))
            for c in spec.simulate:
                vals = [r.get(f"{c}_passed") for r in solved if r.get(f"{c}_passed") is not None]
                if vals:
                    passes[c][iy, ix] = float(np.mean(vals))
        xe, ye = _cell_edges(xv), _cell_edges(yv)
        panels = fig.subplots(1, fig_panels, sharey=True)
        label = {n: f"{n} ({AXES[n].unit})" if AXES[n].unit else n for n in AXES}
        top = int(np.nanmax(nsw)) if np.isfinite(nsw).any() else 0
        cmap = ListedColormap(matplotlib.colormaps["viridis"](np.linspace(0.1, 0.95, top + 1)))
        m0 = panels[0].pcolormesh(xe, ye, np.ma.masked_invalid(nsw), cmap=cmap,
                                  norm=BoundaryNorm(np.arange(-0.5, top + 1.5), cmap.N))
        fig.colorbar(m0, ax=panels[0], ticks=range(top + 1), label="switches")
        auto = "switches" in spec.grid.names and "auto" in spec.grid.values("switches")
        what = "fewest switches with a plan" if auto else "switches of the plan (as the grid sets them)"
        bound = ";\n dashed: the most n switches can reach" if {xa, ya} == {"alpha", "rotation"} else ""
        panels[0].set_title(f"{what} (blank: no plan){bound}", fontsize=9)
        if nsw.size <= ANNOTATE_MAX_CELLS:
            for (iy, ix), v in np.ndenumerate(nsw):
                if np.isfinite(v):
                    panels[0].text(xv[ix], yv[iy], f"{int(v)}", ha="center", va="center", fontsize=7,
                                   color="white" if v < 0.6 * max(top, 1) else "black")
        pos = cost[np.isfinite(cost)]
        norm = LogNorm(vmin=pos.min(), vmax=pos.max()) if pos.size and pos.min() > 0 and pos.max() > 3 * pos.min() \
            else None
        m1 = panels[1].pcolormesh(xe, ye, np.ma.masked_invalid(cost), cmap="magma_r", norm=norm)
        fig.colorbar(m1, ax=panels[1], label="cost J (N²·s)")
        panels[1].set_title("cost of that plan" + (" (median)" if others else ""), fontsize=9)
        for k, c in enumerate(spec.simulate):
            m = panels[2 + k].pcolormesh(xe, ye, np.ma.masked_invalid(passes[c]), cmap="RdYlGn", vmin=0, vmax=1)
            fig.colorbar(m, ax=panels[2 + k], label="share of replays passing")
            panels[2 + k].set_title(f"MuJoCo replay ({c}) passes", fontsize=9)
        for ax in panels:
            ax.set_xlabel(label[xa])
            _draw_reach_bound(ax, rows, xa, ya, xe, ye)
        panels[0].set_ylabel(label[ya])
        varied = f"{xa} × {ya}" + (f", over {', '.join(others)}" if others else "")
        summary = ("fewest switches" if auto else "switches") + (", median cost" if others else ", cost")
        summary += ", share of replays passing" if spec.simulate else ""
        fig.suptitle(f"sweep of {varied}: {summary} ({len(rows)} tasks)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(path, buf.getvalue())


def _draw_reach_bound(ax, rows, xa: str, ya: str, xe: np.ndarray, ye: np.ndarray) -> None:
    """Where the axes are alpha and rotation: rotation = alpha·(1 + 2n)·(R+ρ)/R, the most a gait with n
    switches can turn the disk (Task.max_rotation_rad), one dashed line per n, labelled where it leaves
    the plot (labels closer than a twentieth of the plot to the previous one are left out)."""
    if {xa, ya} != {"alpha", "rotation"} or not rows or rows[0].get("task_disk_radius_m") is None:
        return
    R, rho = rows[0]["task_disk_radius_m"], rows[0]["task_tip_radius_m"]
    ae, re_ = (xe, ye) if xa == "alpha" else (ye, xe)
    a = np.linspace(ae[0], ae[-1], 400)
    last_label = None
    for n in range(0, 13):
        rot = a * (1 + 2 * n) * (R + rho) / R
        if rot[0] > re_[-1]:
            break
        inside = rot <= re_[-1]
        xs, ys = (a, rot) if xa == "alpha" else (rot, a)
        ax.plot(xs[inside], ys[inside], color="white", lw=1.6, ls="-", alpha=0.8)
        ax.plot(xs[inside], ys[inside], color="black", lw=0.7, ls="--")
        k = int(np.flatnonzero(inside)[-1])
        where = np.array([xs[k], ys[k]])
        span = np.array([xe[-1] - xe[0], ye[-1] - ye[0]])
        if last_label is None or np.max(np.abs(where - last_label) / span) > 0.05:
            ax.annotate(f"{n}", where, fontsize=7, xytext=(-9, -9), textcoords="offset points",
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
            last_label = where
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])


# --- the Python face's sweep -----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SweepTable:
    """A finished sweep as Python reads it when pandas is not installed (with pandas: a DataFrame).

    Attributes:
        path: sweep.parquet (pyarrow reads it: `pyarrow.parquet.read_table(path)`).
        figure: sweep.png.
        rows: one dict per grid point, in grid order (the table's columns, docs/formats.md).
    """

    path: Path
    figure: Path
    rows: tuple[dict[str, Any], ...]

    def __len__(self) -> int:
        return len(self.rows)

    def __repr__(self) -> str:
        solved = sum(r.get("status") == "solved" for r in self.rows)
        return f"SweepTable({len(self.rows)} rows, {solved} solved, path={str(self.path)!r})"


def sweep_table(grid: dict[str, Any], *, planner: Callable, simulate: str | tuple[str, ...] | list[str] = (),
                executor: Any = "local", workers: int | None = None, out: str | os.PathLike | None = None,
                axes: tuple[str, str] | None = None, task_timeout_s: float | None = None, resume: bool = False,
                progress: Callable[[int, int], None] | None = None):
    """`graspgait.sweep`: plan (and replay) every task of `grid`; the table as a DataFrame if pandas is here.

    Args:
        grid: {option name: values}, in the `--grid` and TOML forms (`validate.grid.grid_axes`), e.g.
            {"alpha": "15:30:5", "rotation": [30, 60], "switches": "auto"}.
        planner: `plan(task, options, switches=...) -> Plan`, picklable (the face passes the grasp planner).
        simulate: control modes to replay each plan with ("feedforward", "tracking", or both).
        executor: "local", "ray", or an engine of `validate.executor` (left open for the caller to close).
        workers: worker processes of an engine made here (default: the core count).
        out: the folder for sweep.parquet and sweep.png (default: a new temporary folder).
        axes: the two axes of sweep.png (default: the first two numeric ones).
        task_timeout_s: record a point that runs longer as timed out, s.
        resume: keep the finished rows of an interrupted sweep in `out` and run only the rest.
        progress: called with (done, total) over the points run now.

    Returns:
        A pandas DataFrame read from sweep.parquet (`df.attrs["path"]`, `df.attrs["figure"]`), or a
        `SweepTable` without pandas.

    Raises:
        GridError: a grid, control mode or axis that cannot be swept (the message says what would).
        SweepError: `out` already holds another sweep (and `resume` is not set).
        ExecutorError: the engine cannot be used, or the caller's script starts the sweep as it is imported
            (its call is not under `if __name__ == "__main__":`, which spawned workers need).
    """
    import tempfile

    from graspgait.validate.executor import make_executor
    from graspgait.validate.grid import Grid, GridError, grid_axes

    modes = (simulate,) if isinstance(simulate, str) else tuple(simulate)
    modes = tuple(m.strip() for part in modes for m in part.split(",") if m.strip())
    bad = [m for m in modes if m not in CONTROLS]
    if bad or len(set(modes)) != len(modes):
        raise GridError(f"simulate={simulate!r}: give distinct control modes of {', '.join(CONTROLS)}")
    g = Grid(tuple(grid_axes(dict(grid))))
    if axes is not None and (len(axes) != 2 or any(n not in g.names for n in axes)):
        raise GridError(f"axes={axes!r}: give two of the grid's axes ({', '.join(g.names)})")
    spec = SweepSpec(g, modes, tuple(axes) if axes else None, task_timeout_s)
    out_dir = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="graspgait-sweep-"))
    engine = make_executor(executor, workers=workers) if isinstance(executor, str) else executor
    try:
        res = run_sweep(spec, out_dir, engine, planner=planner, resume=resume, progress=progress)
    finally:
        if engine is not executor:
            engine.close()
    try:
        import pandas as pd
    except ImportError:
        return SweepTable(res.table, res.figure, res.rows)
    df = pd.read_parquet(res.table)
    df.attrs.update(path=str(res.table), figure=str(res.figure))
    return df
