"""The hand-written MCAP record writer against the `mcap` library's own reader."""

from __future__ import annotations

import io

import numpy as np
from mcap.reader import make_reader

from graspgait.validate.mcap_writer import CHUNK_TARGET_BYTES, mcap_bytes


def _messages(n: int, rng: np.random.Generator):
    topics = {"/a": "test.A", "/b": "test.B", "/c": "test.A"}
    channel = rng.integers(1, len(topics) + 1, n)
    log_time = np.sort(rng.integers(0, 10**10, n)).astype(np.int64)
    sequence = np.arange(n)
    payloads = [rng.bytes(int(rng.integers(0, 300))) for _ in range(n)]
    return topics, channel, log_time, sequence, payloads


def test_reader_sees_every_message_in_order_with_its_payload():
    rng = np.random.default_rng(0)
    n = 12_000  # enough bytes for several chunks
    topics, channel, log_time, sequence, payloads = _messages(n, rng)
    schemas = {"test.A": b"schema-a", "test.B": b""}
    data = mcap_bytes(schemas, topics, {"k": "v"}, channel=channel, log_time=log_time, sequence=sequence,
                      payloads=payloads)
    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary.statistics.message_count == n
    assert summary.statistics.chunk_count >= 2 and sum(map(len, payloads)) > CHUNK_TARGET_BYTES
    assert {c.topic for c in summary.channels.values()} == set(topics)
    assert {s.name: s.data for s in summary.schemas.values()} == schemas
    counts = np.bincount(channel, minlength=len(topics) + 1)
    assert summary.statistics.channel_message_counts == {i: int(counts[i]) for i in range(1, len(topics) + 1)}
    got = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data) for _, ch, m in reader.iter_messages()]
    names = list(topics)
    want = [(names[c - 1], int(t), int(t), int(s), p) for c, t, s, p in zip(channel, log_time, sequence, payloads)]
    assert got == want
    assert [md.metadata for md in reader.iter_metadata()] == [{"k": "v"}]


def test_index_lookups_by_topic_and_time():
    rng = np.random.default_rng(1)
    topics, channel, log_time, sequence, payloads = _messages(3000, rng)
    data = mcap_bytes({"test.A": b"", "test.B": b""}, topics, {}, channel=channel, log_time=log_time,
                      sequence=sequence, payloads=payloads)
    reader = make_reader(io.BytesIO(data))
    t0, t1 = int(log_time[1000]), int(log_time[2000])
    got = [m.log_time for _, _, m in reader.iter_messages(topics=["/b"], starting_at=t0, ending_before=t1)]
    want = [int(t) for c, t in zip(channel, log_time) if c == 2 and t0 <= t < t1]
    assert got == want


def test_same_input_same_bytes():
    rng = np.random.default_rng(2)
    topics, channel, log_time, sequence, payloads = _messages(500, rng)
    args = dict(channel=channel, log_time=log_time, sequence=sequence, payloads=payloads)
    assert mcap_bytes({"test.A": b"", "test.B": b""}, topics, {}, **args) == \
        mcap_bytes({"test.A": b"", "test.B": b""}, topics, {}, **args)
