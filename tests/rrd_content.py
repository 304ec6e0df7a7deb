"""An .rrd's content, read back with Rerun's own reader, in a form two files can be compared by.

Identical runs must give session.rrd files whose content is identical; the bytes may differ (Rerun
draws row ids, chunk ids and the blueprint store's id from the clock and a random source, and chooses
how rows are cut into chunks). `read_rrd_content` reads a file with `rerun.chunk.RrdReader` and keeps
what a viewer sees:

- the recording store's application id and recording id;
- per store (the recording, then each blueprint), per (entity path, component, static or not), a
  `Column`: the component's archetype, component type and Arrow type, its timelines (name and Arrow
  type) with the index values of every row, and the values, flattened to numpy arrays;
- temporal rows of all chunks merged and sorted by their index values, rows at equal index values
  kept in logging order (row id order): chunk boundaries and the ids themselves are not content;
- static data as Rerun resolves it: the latest write (highest row id) of each component;
- rows in which a chunk holds no value for a component (a null cell) are not that component's rows.

The `log_time` and `log_tick` timelines (wall clock and per-process counter, added by the SDK to what
it logs itself, e.g. the blueprint) are left out. `content_differences` lists what differs between two
contents, empty when they are the same.

`rerun rrd compare` is not used for this: it compares the recording store only (not the blueprint),
chunk by chunk, so the same data cut into other chunks differs.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pyarrow as pa

try:  # rerun-sdk 0.47
    from rerun.chunk import RrdReader
except ImportError:  # earlier releases had it among the experimental features
    from rerun.experimental import RrdReader

IGNORED_TIMELINES = frozenset({"log_time", "log_tick"})
ROW_ID = "rerun.controls.RowId"


@dataclasses.dataclass(frozen=True)
class Column:
    """One component of one entity: its rows in index order (static: the one row Rerun resolves)."""

    archetype: str
    component_type: str
    datatype: str
    timelines: tuple[tuple[str, str], ...]  # (name, Arrow type), by name; () when static
    index: tuple[np.ndarray, ...]  # int64 values per row, one array per timeline
    values: tuple[tuple[str, np.ndarray], ...]  # the flattened values (see `_flatten`)


@dataclasses.dataclass(frozen=True)
class RrdContent:
    application_id: str
    recording_id: str
    stores: dict[str, dict[tuple[str, str, bool], Column]]  # "recording", "blueprint", "blueprint 2", ...


def _flatten(arr: pa.Array, name: str = "") -> list[tuple[str, np.ndarray]]:
    """An Arrow array as named numpy arrays: list lengths per level, leaf values, null masks where any."""
    out: list[tuple[str, np.ndarray]] = []
    if arr.null_count:
        out.append((f"{name}#valid", arr.is_valid().to_numpy(zero_copy_only=False)))
    t = arr.type
    if pa.types.is_dictionary(t):
        return out + _flatten(arr.dictionary_decode(), name)
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_map(t):
        out.append((f"{name}#len", arr.value_lengths().fill_null(0).to_numpy(zero_copy_only=False)))
        return out + _flatten(arr.flatten(), f"{name}[]")
    if pa.types.is_fixed_size_list(t):
        return out + _flatten(arr.flatten(), f"{name}[{t.list_size}]")
    if pa.types.is_struct(t):
        # flatten() merges the struct's nulls into each child, which Arrow refuses for a union child (a
        # union has no validity buffer; a blueprint's time range holds one): those take the raw field
        unions = any(pa.types.is_union(f.type) for f in t)
        children = [arr.field(k) for k in range(t.num_fields)] if unions else arr.flatten()
        for field, child in zip(t, children):
            out += _flatten(child, f"{name}.{field.name}")
        return out
    if pa.types.is_null(t):
        return out + [(name, np.zeros(len(arr), bool))]
    if (pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)
            or pa.types.is_temporal(t)):
        if pa.types.is_temporal(t):
            arr = arr.cast(pa.int64())
        if arr.null_count:  # the mask is kept above; what a null slot holds is not content
            arr = arr.fill_null(False if pa.types.is_boolean(t) else 0)
        return out + [(name, arr.to_numpy(zero_copy_only=False))]
    # strings, binaries, unions, ...: Python values
    return out + [(name, _objects(arr.to_pylist()))]


def _objects(values: list) -> np.ndarray:
    """A 1-d object array of `values` (numpy would make nested lists into more dimensions)."""
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


def _meta(field: pa.Field, key: str) -> str:
    return (field.metadata or {}).get(key.encode(), b"").decode()


def _store_content(reader, store) -> dict[tuple[str, str, bool], Column]:
    # (entity, component, static) -> Arrow type, timelines, then per chunk: index arrays, row ids, values
    groups: dict[tuple[str, str, bool], dict] = {}
    for chunk in reader.stream(store=store).to_chunks():
        rb = chunk.to_record_batch()
        fields = list(rb.schema)
        row_ids = _objects(rb.column(ROW_ID).to_pylist())  # 16-byte TUIDs: byte order is time order
        timelines = sorted((f.name, str(f.type)) for f in fields
                           if _meta(f, "rerun:kind") == "index" and f.name not in IGNORED_TIMELINES)
        index = [rb.column(name).cast(pa.int64()).to_numpy(zero_copy_only=False) for name, _ in timelines]
        for j, f in enumerate(fields):
            if _meta(f, "rerun:kind") != "data":
                continue
            col = rb.column(j)
            keep = col.is_valid().to_numpy(zero_copy_only=False)
            key = (chunk.entity_path, _meta(f, "rerun:component") or f.name, chunk.is_static)
            g = groups.setdefault(key, {"meta": (_meta(f, "rerun:archetype"), _meta(f, "rerun:component_type"),
                                                 str(f.type)),
                                        "timelines": tuple(timelines), "parts": []})
            if g["meta"][2] != str(f.type) or g["timelines"] != tuple(timelines):
                raise ValueError(f"{key}: chunks with other Arrow types or timelines for one component "
                                 "(not handled here)")
            g["parts"].append(([ix[keep] for ix in index], row_ids[keep], col.filter(pa.array(keep))))
    content = {}
    for key, g in sorted(groups.items()):
        n_tl = len(g["timelines"])
        index = [np.concatenate([p[0][k] for p in g["parts"]]) for k in range(n_tl)]
        rows = np.concatenate([p[1] for p in g["parts"]])
        values = pa.concat_arrays([p[2] for p in g["parts"]])
        order = sorted(range(rows.size), key=lambda r: (*(ix[r] for ix in index), rows[r]))
        if key[2] and order:  # static: the latest write wins
            order = [max(range(rows.size), key=lambda r: rows[r])]
        order = np.asarray(order, dtype=np.int64)
        archetype, component_type, datatype = g["meta"]
        content[key] = Column(archetype, component_type, datatype, g["timelines"],
                              tuple(ix[order] for ix in index),
                              tuple(_flatten(values.take(pa.array(order)))))
    return content


def read_rrd_content(path: str | os.PathLike) -> RrdContent:
    """The content of the .rrd at `path` (one recording store and its blueprints), as Rerun reads it."""
    reader = RrdReader(path)
    recordings = reader.recordings()
    if len(recordings) != 1:
        raise ValueError(f"{path}: {len(recordings)} recording stores (one expected)")
    stores = {"recording": _store_content(reader, recordings[0])}
    for k, bp in enumerate(reader.blueprints()):
        stores["blueprint" if k == 0 else f"blueprint {k + 1}"] = _store_content(reader, bp)
    return RrdContent(recordings[0].application_id, recordings[0].recording_id, stores)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a, b, equal_nan=True))
    if a.dtype.kind == "O":
        return a.tolist() == b.tolist()
    return bool(np.array_equal(a, b))


def _column_differences(a: Column, b: Column) -> list[str]:
    out = [f"{name}: {getattr(a, name)!r} != {getattr(b, name)!r}"
           for name in ("archetype", "component_type", "datatype", "timelines") if getattr(a, name) != getattr(b, name)]
    if out:
        return out
    out += [f"index {tl}" for (tl, _), x, y in zip(a.timelines, a.index, b.index) if not _same(x, y)]
    if [n for n, _ in a.values] != [n for n, _ in b.values]:
        return out + ["value layout (nulls or nesting)"]
    return out + [f"values {n or '(leaf)'}" for (n, x), (_, y) in zip(a.values, b.values) if not _same(x, y)]


def content_differences(a: RrdContent, b: RrdContent) -> list[str]:
    """What differs between two contents, one line each (empty: the same content)."""
    out = [f"{name}: {getattr(a, name)!r} != {getattr(b, name)!r}"
           for name in ("application_id", "recording_id") if getattr(a, name) != getattr(b, name)]
    for store in sorted(a.stores.keys() | b.stores.keys()):
        if store not in a.stores or store not in b.stores:
            out.append(f"{store}: only in {'the first' if store in a.stores else 'the second'}")
            continue
        sa, sb = a.stores[store], b.stores[store]
        for key in sorted(sa.keys() | sb.keys()):
            where = f"{store} {key[0]} {key[1]}{' (static)' if key[2] else ''}"
            if key not in sa or key not in sb:
                out.append(f"{where}: only in {'the first' if key in sa else 'the second'}")
            else:
                out += [f"{where}: {d}" for d in _column_differences(sa[key], sb[key])]
    return out
