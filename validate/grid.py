"""Task grids for `graspgait sweep`: axes from the command line (`--grid alpha=10:45:5`) or a TOML file.

An axis is one of the sweepable plan options of the option table (`graspgait.planner.options.OPTIONS`:
`alpha`, `switches`, `rotation`, `duration`, `inertia`, `friction`, `min-normal-force`, `landing-speed`,
`transcription`, `elements`), named as on the command line, with its values as

    NAME=START:STOP:STEP     START, START+STEP, ... up to STOP inclusive (when STOP is on the grid)
    NAME=V1,V2,...           a list
    switches=auto            (or a list of counts, e.g. switches=1,2,3)

A TOML file holds the same in a `[grid]` table, each axis a string in the syntax above, a list, or a
table {start, stop, step}; an optional `[sweep]` table may give `simulate` (a list of control modes),
`axes` (the two axes of the figure) and `task_timeout_s`. The grid is the Cartesian product of its axes
in the order given; every point gets a stable key from its values.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from pathlib import Path
from typing import Any

from graspgait.models.literals import parse_decimal

MAX_POINTS = 100_000
"""A grid larger than this is refused before any work (a typo such as a step of 0.001 degrees)."""


class GridError(ValueError):
    """A grid that cannot be swept; the message says what is wrong and what would work."""


@dataclasses.dataclass(frozen=True)
class Axis:
    """One sweepable option: its command-line name, unit and value kind."""

    name: str
    unit: str
    kind: str  # "float" | "int" | "switches" | "choice"
    choices: tuple[str, ...] = ()


def _axes() -> dict[str, Axis]:
    from graspgait.planner.options import OPTIONS

    return {o.name: Axis(o.name, o.unit, o.kind, o.choices) for o in OPTIONS if o.sweepable}


AXES: dict[str, Axis] = _axes()
"""Every sweepable option, from the option table."""


def _number(text: str, axis: Axis) -> float | int:
    """A value of a numeric axis: an ASCII decimal literal (`models.literals`)."""
    text = text.strip()
    try:
        v = parse_decimal(text)
    except ValueError as e:
        raise GridError(f"--grid {axis.name}: {e}") from None
    if axis.kind == "int":
        if v != int(v):
            raise GridError(f"--grid {axis.name}: {text!r} is not a whole number")
        return int(v)
    return v


def _values(axis: Axis, spec: Any) -> tuple:
    """The values of one axis from its string, list or {start, stop, step} form."""
    if isinstance(spec, dict):
        try:
            spec = f"{spec['start']}:{spec['stop']}:{spec['step']}"
        except KeyError:
            raise GridError(f"grid axis {axis.name}: a table needs start, stop and step") from None
    if isinstance(spec, (list, tuple)):
        items = [str(v) for v in spec]
    elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
        items = [str(spec)]
    elif isinstance(spec, str):
        text = spec.strip()
        if text.count(":") == 2 and axis.kind in ("float", "int"):
            start, stop, step = (_number(p, axis) for p in text.split(":"))
            if step <= 0 or stop < start:
                raise GridError(f"--grid {axis.name}={text}: need START <= STOP and STEP > 0")
            steps = (stop - start) / step  # inf when it overflows (a step of 1e-320)
            if not math.isfinite(steps) or steps >= MAX_POINTS:
                raise GridError(f"--grid {axis.name}={text} has more than {MAX_POINTS} values; at most {MAX_POINTS} "
                                f"(a larger STEP)")
            count = math.floor(steps + 1e-9) + 1
            # rounded to 12 significant digits so 10 + 3·0.1 reads 10.3, not 10.299999999999999
            vals = [float(f"{start + k * step:.12g}") for k in range(count)]
            return tuple(int(v) for v in vals) if axis.kind == "int" else tuple(vals)
        items = [p.strip() for p in text.split(",")]
    else:
        raise GridError(f"grid axis {axis.name}: give a string, a list or a start/stop/step table, not {spec!r}")
    if not items or any(not p for p in items):
        raise GridError(f"--grid {axis.name}: empty value in {spec!r}")
    out: list = []
    for p in items:
        if axis.kind == "switches":
            out.append("auto" if p == "auto" else _number(p, Axis(axis.name, "", "int")))
            if out[-1] != "auto" and out[-1] < 0:
                raise GridError(f"--grid switches: {p!r}: a switch count is >= 0 (or auto)")
        elif axis.kind == "choice":
            if p not in axis.choices:
                raise GridError(f"--grid {axis.name}: {p!r} is not one of {', '.join(axis.choices)}")
            out.append(p)
        else:
            out.append(_number(p, axis))
    if len(set(map(str, out))) != len(out):
        raise GridError(f"--grid {axis.name}: a value is repeated in {spec!r}")
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Grid:
    """Axes in order, each with its values; points are their Cartesian product."""

    axes: tuple[tuple[str, tuple], ...]

    def __post_init__(self):
        names = [n for n, _ in self.axes]
        if not names:
            raise GridError("the grid is empty: give at least one --grid NAME=VALUES")
        if len(set(names)) != len(names):
            raise GridError(f"grid axes repeat: {names}")
        if self.size > MAX_POINTS:
            raise GridError(f"the grid has {self.size} points; at most {MAX_POINTS}")

    @property
    def size(self) -> int:
        return math.prod(len(v) for _, v in self.axes)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.axes)

    def values(self, name: str) -> tuple:
        return dict(self.axes)[name]

    def points(self) -> list[dict[str, Any]]:
        """Every grid point as {axis name: value}, in product order (last axis fastest)."""
        return [dict(zip(self.names, combo)) for combo in itertools.product(*(v for _, v in self.axes))]


def point_key(point: dict[str, Any]) -> str:
    """A stable key of a point from its values (the same point has the same key in every sweep)."""
    text = json.dumps({k: point[k] for k in sorted(point)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parse_axis(text: str) -> tuple[str, tuple]:
    """One `--grid NAME=VALUES` argument."""
    name, sep, spec = text.partition("=")
    name = name.strip().replace("_", "-")
    if not sep:
        raise GridError(f"--grid {text!r}: write NAME=VALUES, e.g. alpha=10:45:5 or rotation=30,60")
    if name not in AXES:
        raise GridError(f"--grid {name!r} is not a sweepable option; use one of {', '.join(AXES)}")
    return name, _values(AXES[name], spec)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs: the grid, the control modes to replay with, the figure's axes, a timeout."""

    grid: Grid
    simulate: tuple[str, ...] = ()
    figure_axes: tuple[str, str] | None = None
    task_timeout_s: float | None = None

    def rows_record(self) -> dict[str, Any]:
        """What decides a sweep's rows: the grid (axes in order, their values) and the replays."""
        return {"grid": [[n, list(v)] for n, v in self.grid.axes], "simulate": list(self.simulate)}

    @property
    def rows_id(self) -> str:
        """A stable hash of `rows_record`: every journal row and table carries it, and `--resume` keeps only
        rows of the same one."""
        return hashlib.sha256(json.dumps(self.rows_record(), sort_keys=True).encode()).hexdigest()[:16]


def grid_axes(grid: dict[str, Any], where: str = "grid") -> list[tuple[str, tuple]]:
    """The axes of a mapping {option name: values}, in its order (a TOML [grid] table, or a Python dict).

    Each value is a string in the `--grid` syntax ("10:45:5", "30,60", "auto"), a list of values, or a
    mapping {start, stop, step}; names are the command line's (`min-normal-force` or `min_normal_force`).

    Raises:
        GridError: a name that is not a sweepable option, or values that are not valid for it.
    """
    axes = []
    for name, spec in grid.items():
        key = str(name).replace("_", "-")
        if key not in AXES:
            raise GridError(f"{where}: {name!r} is not a sweepable option; use one of {', '.join(AXES)}")
        axes.append((key, _values(AXES[key], spec)))
    return axes


def load_toml(path: str | Path) -> tuple[list[tuple[str, tuple]], dict[str, Any]]:
    """The axes and the [sweep] table of a sweep TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise GridError(f"cannot read sweep file {str(path)!r}: {e.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise GridError(f"sweep file {str(path)!r} is not valid TOML: {e}") from None
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise GridError(f"sweep file {str(path)!r} needs a [grid] table with at least one axis")
    axes = grid_axes(grid, f"sweep file {str(path)!r}")
    extra = data.get("sweep", {})
    if not isinstance(extra, dict):
        raise GridError(f"sweep file {str(path)!r}: [sweep] must be a table")
    unknown = set(extra) - {"simulate", "axes", "task_timeout_s"}
    if unknown:
        raise GridError(f"sweep file {str(path)!r}: unknown [sweep] keys {sorted(unknown)}; "
                        f"allowed: simulate, axes, task_timeout_s")
    where = f"sweep file {str(path)!r}: [sweep]"
    sim = extra.get("simulate")
    if sim is not None and not (isinstance(sim, str) or (isinstance(sim, list) and all(isinstance(v, str) for v in sim))):
        raise GridError(f"{where} simulate must be a list of control modes (strings) such as [\"feedforward\"], "
                        f"got {sim!r}")
    fig = extra.get("axes")
    if fig is not None and not (isinstance(fig, list) and len(fig) == 2 and all(isinstance(v, str) for v in fig)):
        raise GridError(f"{where} axes must be a list of two axis names such as [\"alpha\", \"rotation\"], got {fig!r}")
    timeout = extra.get("task_timeout_s")
    if timeout is not None and not (isinstance(timeout, (int, float)) and not isinstance(timeout, bool)
                                    and math.isfinite(timeout) and timeout > 0):
        raise GridError(f"{where} task_timeout_s must be a number of seconds > 0, got {timeout!r}")
    return axes, extra
