"""A fast writer of complete indexed MCAP files from pre-serialised messages.

`mcap.writer.Writer.add_message` builds one record object per message, which for the replay's thousands
of messages costs more than the rest of the logging (docs/performance.md). Here the Message records and
the message indexes are built with numpy in bulk; every other record (header, schemas, channels, chunks, chunk
indexes, statistics, summary offsets, footer) is written by the `mcap` library's own record classes, so
the layout is the library's. The output is a standard chunked, zstd-compressed MCAP with a summary and
CRCs; tests read it back with `mcap.reader` and check it with `rerun mcap check`.
"""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema,
                          Statistics, SummaryOffset)

_MCAP_MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
_MSG_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                        ("pub", "<u8")])  # packed: 31 bytes, the fixed part of an MCAP Message record
CHUNK_TARGET_BYTES = 1 << 20  # uncompressed records per chunk


def mcap_bytes(schemas: dict[str, bytes], topics: dict[str, str], metadata: dict[str, str], *,
                      channel: np.ndarray, log_time: np.ndarray, sequence: np.ndarray,
                      payloads: list[bytes]) -> bytes:
    """A complete indexed MCAP file (chunked, zstd, message indexes, summary with CRC) as bytes.

    Message records and message indexes are built with numpy in bulk; every other record is written
    by the `mcap` library's own record classes, so the layout is the library's. Channels are numbered
    1.. in the order of `topics`; messages must come sorted by log_time.
    """
    rb = RecordBuilder()
    out = io.BytesIO()
    out.write(_MCAP_MAGIC)

    def flush() -> None:
        out.write(rb.end())

    Header(profile="", library="graspgait").write(rb)
    schema_ids = {name: i for i, name in enumerate(schemas, start=1)}
    schema_recs = [Schema(id=schema_ids[n], name=n, encoding="protobuf", data=d) for n, d in schemas.items()]
    channel_recs = [Channel(id=i, topic=tp, message_encoding="protobuf", schema_id=schema_ids[sn], metadata={})
                    for i, (tp, sn) in enumerate(topics.items(), start=1)]
    for r in schema_recs + channel_recs:
        r.write(rb)
    flush()
    md_offset = out.tell()
    Metadata(name="graspgait", metadata=metadata).write(rb)
    md_len = rb.count
    flush()

    n = len(payloads)
    lens = np.array(list(map(len, payloads)), np.int64)
    hdr = np.empty(n, _MSG_HEADER)
    hdr["op"] = Opcode.MESSAGE
    hdr["len"] = 22 + lens
    hdr["channel"], hdr["seq"], hdr["log"], hdr["pub"] = channel, sequence, log_time, log_time
    hb = hdr.tobytes()
    w = _MSG_HEADER.itemsize
    rec_len = w + lens
    # chunk boundaries by cumulative size
    csum = np.cumsum(rec_len)
    bounds = [0]
    while bounds[-1] < n:
        base = csum[bounds[-1] - 1] if bounds[-1] else 0
        nxt = int(np.searchsorted(csum, base + CHUNK_TARGET_BYTES, side="right"))
        bounds.append(min(n, max(nxt, bounds[-1] + 1)))
    chunk_indexes = []
    cctx = zstandard.ZstdCompressor(level=1)
    for a, b in zip(bounds[:-1], bounds[1:]):
        parts: list = [None] * (2 * (b - a))
        parts[0::2] = [hb[i * w:(i + 1) * w] for i in range(a, b)]
        parts[1::2] = payloads[a:b]
        records = b"".join(parts)
        offs = np.concatenate([[0], np.cumsum(rec_len[a:b])[:-1]])
        comp = cctx.compress(records)
        t0, t1 = int(log_time[a:b].min()), int(log_time[a:b].max())
        chunk = Chunk(compression="zstd", data=comp, message_start_time=t0, message_end_time=t1,
                      uncompressed_crc=zlib.crc32(records), uncompressed_size=len(records))
        chunk_start = out.tell()
        chunk.write(rb)
        chunk_len = rb.count
        flush()
        mi_start = out.tell()
        mi_offsets = {}
        ch = channel[a:b]
        for cid in np.unique(ch).tolist():
            sel = np.flatnonzero(ch == cid)
            pairs = np.empty((sel.size, 2), "<u8")
            pairs[:, 0], pairs[:, 1] = log_time[a:b][sel], offs[sel]
            body = struct.pack("<HI", cid, 16 * sel.size) + pairs.tobytes()
            mi_offsets[int(cid)] = out.tell()
            out.write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
        chunk_indexes.append(ChunkIndex(message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start,
                                        chunk_length=chunk_len, message_index_offsets=mi_offsets,
                                        message_index_length=out.tell() - mi_start, compression="zstd",
                                        compressed_size=len(comp), uncompressed_size=len(records)))
    DataEnd(data_section_crc=0).write(rb)
    flush()

    summary_start = out.tell()
    sb = RecordBuilder()
    offsets = []

    def group(opcode: int, recs) -> None:
        start = sb.count
        for r in recs:
            r.write(sb)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                     group_length=sb.count - start))

    counts = np.bincount(channel, minlength=len(topics) + 1)
    stats = Statistics(message_count=n, schema_count=len(schema_recs), channel_count=len(channel_recs),
                       attachment_count=0, metadata_count=1, chunk_count=len(chunk_indexes),
                       message_start_time=int(log_time.min()) if n else 0,
                       message_end_time=int(log_time.max()) if n else 0,
                       channel_message_counts={i: int(counts[i]) for i in range(1, len(topics) + 1)})
    group(Opcode.SCHEMA, schema_recs)
    group(Opcode.CHANNEL, channel_recs)
    group(Opcode.STATISTICS, [stats])
    group(Opcode.CHUNK_INDEX, chunk_indexes)
    group(Opcode.METADATA_INDEX, [MetadataIndex(offset=md_offset, length=md_len, name="graspgait")])
    summary_offset_start = summary_start + sb.count
    for o in offsets:
        o.write(sb)
    summary = sb.end()
    crc = zlib.crc32(summary)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
    out.write(summary)
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(rb)
    flush()
    out.write(_MCAP_MAGIC)
    return out.getvalue()
