"""Deterministic ids for a Rerun recording: the same logged content gives the same .rrd bytes.

rerun-sdk (0.41 to 0.46) fixes the recording id (RecordingStream(recording_id=...)), the view and container ids
(their `.id`) and, with send_properties=False, leaves out the wall-clock start time. It draws the rest
from the clock and a random source, with no way to set them: the blueprint store's id, every row id
and chunk id (TUIDs: time + counter), the row ids of the SetStoreInfo messages, the blueprint's
`log_time` column, and the order of the footer's manifests (a hash map). `canonical_rrd` rewrites
those in the encoded file:

- row ids of each store are renumbered in their original order (so "latest row wins" is unchanged)
  as TUIDs (T, k), chunk ids likewise in the order of their first row, store-info row ids in file
  order; T is derived from the recording id, so different recordings get different ids;
- the blueprint store's recording id is replaced by one of the same length derived from the recording id;
- the blueprint's `log_time` values are set to 0 (it orders itself by its `blueprint` timeline);
- the footer (one manifest per store: the store's schema, and a row per chunk with its id, byte
  offset and size, and time ranges) gets the new chunk ids, offsets and sizes and zero log_time
  ranges; the manifests are put in store order (recordings first), each schema's fields in name order
  (Rerun writes both in hash-map order), and the checksum is recomputed.

The file layout read here (RRD as rerun-sdk 0.41 and 0.46 write it): the 12-byte stream header "RRF2" + version + options, then
messages of a little-endian u64 kind (1 SetStoreInfo, 2 ArrowMsg, 3 BlueprintActivationCommand,
0 End) and u64 length, each a Protobuf message; an ArrowMsg carries an LZ4-block-compressed Arrow IPC
stream; the footer's manifests too. Values are patched inside the IPC bytes (fixed-size buffers,
located through pyarrow's zero-copy reading, and fixed-length strings), so the Arrow encoding stays
Rerun's own. Anything unexpected raises RrdFormatError (the caller keeps the
file as Rerun wrote it). tests/test_logs.py checks two writes give identical bytes and that
`rerun rrd verify` accepts the result.
"""

from __future__ import annotations

import hashlib
import struct

import lz4.block
import xxhash
import numpy as np
import pyarrow as pa

MAGIC = b"RRF2"
FOOTER_MAGIC = b"RRF2FOOT"
FOOTER_CHECKSUM_SEED = 7_850_921
"""Seed of the xxHash32 checksum of the footer payload in the stream's last 32 bytes."""
KIND_END, KIND_STORE_INFO, KIND_ARROW, KIND_BLUEPRINT_ACTIVATION = 0, 1, 2, 3
STORE_KIND_RECORDING, STORE_KIND_BLUEPRINT = 1, 2
COMPRESSION_NONE, COMPRESSION_LZ4 = 1, 2
ROW_ID_COLUMN = "rerun.controls.RowId"
WALL_CLOCK_COLUMNS = ("log_time",)
_TUID_TIME_BASE_NS = 0x1800_0000_0000_0000  # a plausible nanosecond clock value (year 2024) ...
_TUID_TIME_SPAN_BITS = 40  # ... plus up to 2^40 ns (18 min) taken from the recording id


class RrdFormatError(ValueError):
    """The .rrd does not have the layout this module rewrites."""


# --- Protobuf wire format (just what the rrd's small messages need) -----------------------------------
def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = s = 0
    while True:
        if i >= len(b):
            raise RrdFormatError("truncated varint")
        c = b[i]
        i += 1
        v |= (c & 0x7F) << s
        s += 7
        if c < 0x80:
            return v, i


def _enc_varint(v: int) -> bytes:
    out = bytearray()
    while True:
        c = v & 0x7F
        v >>= 7
        if v:
            out.append(c | 0x80)
        else:
            out.append(c)
            return bytes(out)


def _fields(b: bytes) -> list[tuple[int, int, object]]:
    """Top-level (field number, wire type, value) of a Protobuf message, in order."""
    out, i = [], 0
    while i < len(b):
        key, i = _varint(b, i)
        f, w = key >> 3, key & 7
        if w == 0:
            v, i = _varint(b, i)
        elif w == 1:
            v, i = b[i:i + 8], i + 8
        elif w == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        elif w == 5:
            v, i = b[i:i + 4], i + 4
        else:
            raise RrdFormatError(f"unsupported Protobuf wire type {w}")
        out.append((f, w, v))
    return out


def _encode(fields: list[tuple[int, int, object]]) -> bytes:
    out = bytearray()
    for f, w, v in fields:
        out += _enc_varint(f << 3 | w)
        if w == 0:
            out += _enc_varint(v)
        elif w == 2:
            out += _enc_varint(len(v)) + v
        else:
            out += v
    return bytes(out)


def _field(fields, number: int):
    return next((v for f, _, v in fields if f == number), None)


def _tuid_msg(time_ns: int, inc: int) -> bytes:
    """A rerun Tuid message: fixed64 time_ns = 1, fixed64 inc = 2."""
    return b"\x09" + struct.pack("<Q", time_ns) + b"\x11" + struct.pack("<Q", inc)


def _tuid_be(time_ns: int, inc: int) -> bytes:
    """A TUID as Arrow stores it (FixedSizeBinary(16), big-endian time then counter)."""
    return struct.pack(">QQ", time_ns, inc)


def _store_key(store_id: bytes) -> tuple[int, bytes]:
    """(kind, recording id) of a StoreId message."""
    f = _fields(store_id)
    return int(_field(f, 1) or 0), bytes(_field(f, 2) or b"")


def xxh32(data: bytes, seed: int = 0) -> int:
    """The 32-bit xxHash of `data` (the footer checksum)."""
    return xxhash.xxh32_intdigest(data, seed)


# --- the stream --------------------------------------------------------------------------------------
def _messages(data: bytes) -> tuple[bytes, list[tuple[int, bytes]]]:
    if data[:4] != MAGIC or len(data) < 12:
        raise RrdFormatError("not an RRD stream (no RRF2 header)")
    header, i, msgs = data[:12], 12, []
    while i < len(data):
        if i + 16 > len(data):
            raise RrdFormatError("truncated message header")
        kind, n = struct.unpack_from("<QQ", data, i)
        i += 16
        msgs.append((kind, data[i:i + n]))
        i += n
        if kind == KIND_END:
            break
    return header, msgs


def _read_ipc(ipc: bytes) -> tuple[pa.RecordBatch, pa.Buffer]:
    buf = pa.py_buffer(ipc)
    batches = list(pa.ipc.open_stream(buf))
    if len(batches) != 1:
        raise RrdFormatError(f"expected one record batch per Arrow message, found {len(batches)}")
    return batches[0], buf


def _values_span(arr: pa.Array, base: pa.Buffer, width: int, what: str) -> tuple[int, int]:
    """(start, end) in the IPC bytes of a fixed-width array's values (pyarrow reads IPC zero-copy)."""
    values = arr.buffers()[1]
    start = values.address - base.address + arr.offset * width
    end = start + len(arr) * width
    if not (0 <= start <= end <= base.size) or base.to_pybytes()[start:end] != \
            values.to_pybytes()[arr.offset * width:arr.offset * width + len(arr) * width]:
        raise RrdFormatError(f"{what}: could not locate its values in the Arrow data")
    return start, end


def _decompress(fields) -> tuple[bytes, int]:
    comp, size = _field(fields, 2), _field(fields, 3)
    payload = bytes(_field(fields, 5) or b"")
    if comp == COMPRESSION_LZ4:
        return lz4.block.decompress(payload, uncompressed_size=size), comp
    if comp == COMPRESSION_NONE:
        return payload, comp
    raise RrdFormatError(f"unknown chunk compression {comp}")


class _Chunk:
    """One ArrowMsg, decoded enough to renumber its ids."""

    def __init__(self, body: bytes):
        self.fields = _fields(body)
        self.store = _store_key(_field(self.fields, 1) or b"")
        self.ipc, self.compression = _decompress(self.fields)
        batch, base = _read_ipc(self.ipc)
        meta = batch.schema.metadata or {}
        self.chunk_id_text = meta.get(b"rerun:id", b"")
        if not self.chunk_id_text.startswith(b"chunk_") or len(self.chunk_id_text) != 38:
            raise RrdFormatError(f"unexpected chunk id {self.chunk_id_text[:40]!r}")
        tuid = _fields(_field(self.fields, 6) or b"")
        self.chunk_id_be = bytes(_field(tuid, 1) or b"")[::-1] + bytes(_field(tuid, 2) or b"")[::-1]
        if len(self.chunk_id_be) != 16:
            raise RrdFormatError("chunk without a chunk id")
        names = batch.schema.names
        if ROW_ID_COLUMN not in names:
            raise RrdFormatError("chunk without a row-id column")
        self.row_span = _values_span(batch.column(names.index(ROW_ID_COLUMN)), base, 16, "row ids")
        self.row_ids = self.ipc[self.row_span[0]:self.row_span[1]]
        self.wall_spans = [_values_span(batch.column(names.index(c)), base, 8, c)
                           for c in WALL_CLOCK_COLUMNS if c in names]

    def rewrite(self, row_map: dict[bytes, bytes], new_chunk_id: bytes, rename) -> bytes:
        ipc = bytearray(self.ipc)
        a, b = self.row_span
        ipc[a:b] = b"".join(row_map[self.row_ids[k:k + 16]] for k in range(0, len(self.row_ids), 16))
        for a, b in self.wall_spans:
            ipc[a:b] = bytes(b - a)
        t, inc = struct.unpack(">QQ", new_chunk_id)
        ipc = _replace_once(bytes(ipc), self.chunk_id_text, f"chunk_{t:016X}{inc:016x}".encode(), "chunk id")
        payload = lz4.block.compress(ipc, store_size=False) if self.compression == COMPRESSION_LZ4 else ipc
        out = []
        for f, w, v in self.fields:
            if f == 5:
                v = payload
            elif f == 6:
                v = _tuid_msg(t, inc)
            elif f == 1:
                v = rename(bytes(v))
            out.append((f, w, v))
        return _encode(out)


def _replace_once(data: bytes, old: bytes, new: bytes, what: str) -> bytes:
    if len(old) != len(new):
        raise RrdFormatError(f"{what}: replacement of another length")
    k = data.find(old)
    if k < 0 or data.find(old, k + 1) >= 0:
        raise RrdFormatError(f"{what}: not found exactly once in the chunk's Arrow data")
    return data[:k] + new + data[k + len(old):]


def _id_base(seed: str, salt: str) -> int:
    h = hashlib.sha256(f"{seed}:{salt}".encode()).digest()
    return _TUID_TIME_BASE_NS + (int.from_bytes(h[:8], "big") >> (64 - _TUID_TIME_SPAN_BITS))


def _same_length_id(seed: str, old: bytes) -> bytes:
    if len(old) < 8:
        raise RrdFormatError("blueprint id too short to replace")
    return ("rec_" + hashlib.sha256(f"{seed}:blueprint".encode()).hexdigest() * 2).encode()[:len(old)]


def _rewrite_manifest(manifest: bytes, chunk_map: dict[bytes, tuple[bytes, int, int]], rename) -> bytes:
    """One store's manifest with new chunk ids, byte offsets and sizes, and zero log_time ranges."""
    fields = _fields(manifest)
    data = _fields(_field(fields, 4) or b"")
    comp, size, payload = _field(data, 3), _field(data, 4), bytes(_field(data, 2) or b"")
    if comp == COMPRESSION_LZ4:
        ipc = lz4.block.decompress(payload, uncompressed_size=size)
    elif comp == COMPRESSION_NONE:
        ipc = payload
    else:
        raise RrdFormatError(f"unknown manifest compression {comp}")
    batch, base = _read_ipc(ipc)
    names = batch.schema.names
    out = bytearray(ipc)
    ids_a, ids_b = _values_span(batch.column(names.index("chunk_id")), base, 16, "manifest chunk ids")
    old_ids = [ipc[k:k + 16] for k in range(ids_a, ids_b, 16)]
    if any(i not in chunk_map for i in old_ids):
        raise RrdFormatError("the footer names a chunk that is not in the file")
    out[ids_a:ids_b] = b"".join(chunk_map[i][0] for i in old_ids)
    for col, pick in (("chunk_byte_offset", 1), ("chunk_byte_size", 2)):
        a, b = _values_span(batch.column(names.index(col)), base, 8, col)
        out[a:b] = np.array([chunk_map[i][pick] for i in old_ids], "<u8").tobytes()
    for j, name in enumerate(names):
        if any(name == c or name.startswith(c + ":") for c in WALL_CLOCK_COLUMNS) and \
                pa.types.is_timestamp(batch.schema.field(j).type):
            a, b = _values_span(batch.column(j), base, 8, name)
            out[a:b] = bytes(b - a)
    ipc = bytes(out)
    payload = lz4.block.compress(ipc, store_size=False) if comp == COMPRESSION_LZ4 else ipc
    data = [(f, w, payload if f == 2 else v) for f, w, v in data]
    new = []
    for f, w, v in fields:
        if f == 1:
            v = rename(bytes(v))
        elif f == 2:
            v = _sorted_schema(bytes(v))
        elif f == 4:
            v = _encode(data)
        new.append((f, w, v))
    return _encode(new)


def _sorted_schema(schema_msg: bytes) -> bytes:
    """The manifest's store schema with its fields sorted by name (Rerun lists them in hash-map order;
    the schema's sha256 beside it does not depend on the order). Written by pyarrow's IPC writer."""
    fields = _fields(schema_msg)
    schema = pa.ipc.read_schema(pa.py_buffer(bytes(_field(fields, 1) or b"")))
    schema = pa.schema(sorted(schema, key=lambda fl: fl.name), metadata=schema.metadata)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, schema):
        pass
    return _encode([(f, w, sink.getvalue().to_pybytes() if f == 1 else v) for f, w, v in fields])


def canonical_rrd(data: bytes, seed: str) -> bytes:
    """A byte-deterministic version of a Rerun .rrd (see the module doc).

    Args:
        data: the .rrd as the SDK wrote it (with its footer).
        seed: a string that identifies the recording (its recording id): ids are derived from it.

    Raises:
        RrdFormatError: the file is not laid out as expected.
    """
    header, msgs = _messages(data)
    if not msgs or msgs[-1][0] != KIND_END:
        raise RrdFormatError("the stream has no End message")
    tail = data[-32:]
    if tail[20:28] != FOOTER_MAGIC:
        raise RrdFormatError("no RRD footer")
    footer = msgs.pop()[1]
    # blueprint stores get a recording id derived from `seed` (same length: no Protobuf lengths change)
    blueprint_ids = set()
    for kind, body in msgs:
        if kind == KIND_STORE_INFO:
            info = _field(_fields(body), 2) or b""
            sk = _store_key(_field(_fields(info), 2) or b"")
            if sk[0] == STORE_KIND_BLUEPRINT:
                blueprint_ids.add(sk[1])
    rename_map = {old: _same_length_id(f"{seed}:{j}", old) for j, old in enumerate(sorted(blueprint_ids))}

    def rename(body: bytes) -> bytes:
        for old, new in rename_map.items():
            body = body.replace(old, new)
        return body

    chunks = {i: _Chunk(body) for i, (kind, body) in enumerate(msgs) if kind == KIND_ARROW}
    # row ids renumbered per store in their original order (TUIDs order as big-endian bytes)
    row_maps: dict[tuple[int, bytes], dict[bytes, bytes]] = {}
    for store in sorted({c.store for c in chunks.values()}):
        rows = sorted({c.row_ids[k:k + 16] for c in chunks.values() if c.store == store
                       for k in range(0, len(c.row_ids), 16)})
        base = _id_base(seed, f"rows:{store[0]}:{rename(store[1]).decode(errors='replace')}")
        row_maps[store] = {old: _tuid_be(base, k + 1) for k, old in enumerate(rows)}
    chunk_count: dict[tuple[int, bytes], int] = {}
    chunk_map: dict[bytes, tuple[bytes, int, int]] = {}  # old id -> (new id, body offset, body size)
    info_count = 0
    out = bytearray(header)
    for idx, (kind, body) in enumerate(msgs):
        if kind == KIND_ARROW:
            c = chunks[idx]
            n = chunk_count.get(c.store, 0) + 1
            chunk_count[c.store] = n
            new_id = _tuid_be(_id_base(seed, f"chunks:{c.store[0]}:{rename(c.store[1]).decode(errors='replace')}"), n)
            body = c.rewrite(row_maps[c.store], new_id, rename)
            chunk_map[c.chunk_id_be] = (new_id, len(out) + 16, len(body))
        else:  # store info, blueprint activation: small messages of ids and names only
            if kind == KIND_STORE_INFO:
                info_count += 1
                f = _fields(body)
                f = [(ff, w, _tuid_msg(_id_base(seed, "store_info"), info_count) if ff == 1 else v)
                     for ff, w, v in f]
                body = _encode(f)
            body = rename(body)
        out += struct.pack("<QQ", kind, len(body)) + body
    ffields = _fields(footer)
    manifests = [_rewrite_manifest(v, chunk_map, rename) for f, _, v in ffields if f == 1]
    manifests.sort(key=lambda m: _store_key(_field(_fields(m), 1) or b""))
    new_footer = _encode([(1, 2, m) for m in manifests] + [(f, w, v) for f, w, v in ffields if f != 1])
    out += struct.pack("<QQ", KIND_END, len(new_footer))
    off = len(out)
    out += new_footer
    out += struct.pack("<QQI", off, len(new_footer), xxh32(new_footer, FOOTER_CHECKSUM_SEED)) + tail[20:]
    return bytes(out)


def row_ids(data: bytes) -> np.ndarray:
    """Every row id in the file as (n, 16) uint8 (for tests)."""
    _, msgs = _messages(data)
    ids = [np.frombuffer(_Chunk(b).row_ids, np.uint8).reshape(-1, 16) for k, b in msgs if k == KIND_ARROW]
    return np.concatenate(ids) if ids else np.zeros((0, 16), np.uint8)
