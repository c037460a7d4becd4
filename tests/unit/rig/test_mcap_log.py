"""Tests of rig.mcap_log: exact round trips, standard decoders, truncated and killed writers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from rig.mcap_log import ChannelData, LogData, LogWriter, read_log

REPO = Path(__file__).resolve().parents[3]

# 20 signals: field numbers 1..21, so fields 16.. have two-byte protobuf tags
WIDE = [(f"node{k}/q{k}", "Pa" if k % 2 else "rad/s") for k in range(20)]


def _wide_values(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(42)
    t = np.arange(n) * 1e-3
    v = rng.normal(scale=1e5, size=(n, len(WIDE)))
    v[::7, 3] = 0.0  # explicit zeros must survive
    v[5, 4] = -0.0
    v[6, 5] = np.inf
    v[7, 6] = np.nan
    v[8, 7] = 5e-324
    return t, v


def _write_sample(path: Path, n: int = 3000, fast: bool = True, **kw) -> tuple[np.ndarray, np.ndarray]:
    t, v = _wide_values(n)
    with LogWriter(path, **kw) as log:
        log._fast = fast and log._fast
        log.add_metadata("run", {"clock": "stepped", "dt": 0.001})
        log.add_channel("/measurements", WIDE)
        log.add_channel("/commands", [("em/speed_setpoint", "rad/s")])
        sizes = [1, 2, 97, 400, 3, 1000]
        i = 0
        ticks = 0
        while i < n:
            k = sizes[i % len(sizes)]
            log.write_block("/measurements", t[i:i + k], v[i:i + k])
            log.write_block("/commands", t[i:i + k], 2.0 * t[i:i + k, None])
            if i % 5 == 0:
                log.write_event(float(t[i]), "tick", f"row {i}", {"i": float(i)})
                ticks += 1
            i += k
        log.write_event(0.0005, "step_start", "first", {"index": 0})
        log.add_metadata("provenance", {"git": "abc123"})
    _write_sample.ticks = ticks
    return t, v


def _message_rows(data: bytes) -> int:
    """Rows in one of our messages: the byte length of its first field (t, packed doubles) over 8."""
    assert data[0] == 0x0A  # field 1, wire type 2
    length, shift, pos = 0, 0, 1
    while True:
        b = data[pos]
        pos += 1
        length |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return length // 8


def _legacy_class(schema_name: str, fields: list[str]):
    """A message class of singular double fields (older logs, per-row writers) named like ``schema_name``."""
    package, _, name = schema_name.rpartition(".")
    msg = descriptor_pb2.DescriptorProto(name=name)
    for number, field in enumerate(fields, start=1):
        msg.field.add(name=field, number=number, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    fdp = descriptor_pb2.FileDescriptorProto(name=f"legacy/{name}.proto", package=package, syntax="proto3")
    fdp.message_type.append(msg)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name)), fds.SerializeToString()


def _messages_of_blocks(n: int, sizes: list[int], per: int = 100) -> tuple[int, int]:
    """(messages, first row of the last message) of _write_sample's blocks split at ``per`` rows."""
    i, count, last = 0, 0, 0
    while i < n:
        k = min(sizes[i % len(sizes)], n - i)
        for j in range(0, k, per):
            count, last = count + 1, i + j
        i += k
    return count, last


def test_round_trip_is_exact(tmp_path):
    path = tmp_path / "run.mcap"
    t, v = _write_sample(path)
    log = read_log(path)
    assert not log.truncated
    assert set(log.channels) == {"/measurements", "/commands"}
    ch = log.channels["/measurements"]
    assert ch.signals == [name for name, _ in WIDE]
    assert ch.units == {"t": "s", **dict(WIDE)}
    np.testing.assert_array_equal(ch.t, t)
    np.testing.assert_array_equal(ch.values, v)  # NaN compared as equal, -0.0 == 0.0
    assert np.signbit(ch.values[5, 4])
    np.testing.assert_array_equal(log.channels["/commands"]["em/speed_setpoint"], 2.0 * t)
    assert log.metadata == {"run": {"clock": "stepped", "dt": "0.001"}, "provenance": {"git": "abc123"}}
    assert [e["t"] for e in log.events] == sorted(e["t"] for e in log.events)
    assert log.events[1] == {"t": 0.0005, "kind": "step_start", "message": "first", "values": {"index": 0.0}}
    ticks = [e for e in log.events if e["kind"] == "tick"]
    assert len(log.events) == 1 + len(ticks) and len(ticks) == _write_sample.ticks > 3
    assert all(e["values"] == {"i": float(e["message"].split()[1])} for e in ticks)


def test_signal_lookup(tmp_path):
    path = tmp_path / "run.mcap"
    t, v = _write_sample(path, n=50)
    log = read_log(path)
    tt, vals, unit = log.signal("node1/q1")
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(vals, v[:, 1])
    assert unit == "Pa"
    assert log.has("em/speed_setpoint") and not log.has("nope/x")
    with pytest.raises(KeyError, match="nope/x.*em/speed_setpoint"):
        log.signal("nope/x")
    np.testing.assert_array_equal(log.channels["/measurements"]["t"], t)


def test_fast_path_writes_the_same_bytes_as_add_message(tmp_path):
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    _write_sample(fast, fast=True, chunk_size=8 * 1024)
    _write_sample(slow, fast=False, chunk_size=8 * 1024)
    assert fast.read_bytes() == slow.read_bytes()


def test_standard_protobuf_runtime_decodes_messages(tmp_path):
    path = tmp_path / "run.mcap"
    t, v = _write_sample(path, n=200)
    classes = {}
    rows = []
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(topics=["/measurements"]):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fdp in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fdp)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            msg = classes[schema.id].FromString(message.data)
            assert message.log_time == message.publish_time == round(msg.t[0] * 1e9)
            assert 1 <= len(msg.t) <= 100
            rows.append(np.column_stack([list(msg.t)] + [list(getattr(msg, f"node{k}_q{k}"))
                                                         for k in range(len(WIDE))]))
            meta = channel.metadata
    rows = np.concatenate(rows)
    np.testing.assert_array_equal(rows[:, 0], t)
    np.testing.assert_array_equal(rows[:, 1:], v)
    assert json.loads(meta["signals"]) == ["t"] + [n for n, _ in WIDE]
    assert json.loads(meta["units"]) == ["s"] + [u for _, u in WIDE]


def test_summary_statistics_and_message_indexes_are_consistent(tmp_path):
    path = tmp_path / "run.mcap"
    _write_sample(path, n=1500, chunk_size=8 * 1024)
    log = read_log(path)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    by_topic = {ch.topic: cid for cid, ch in summary.channels.items()}
    counts = summary.statistics.channel_message_counts
    messages, last = _messages_of_blocks(1500, [1, 2, 97, 400, 3, 1000])
    assert counts[by_topic["/measurements"]] == messages
    assert counts[by_topic["/commands"]] == messages
    assert counts[by_topic["/events"]] == len(log.events)
    assert summary.statistics.message_end_time == round(last * 1e-3 * 1e9)
    # every message-index entry points at a message record of its channel with that log time
    chunk = b""
    checked = 0
    with open(path, "rb") as fh:
        for rec in StreamReader(fh, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                chunk = zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)
            elif isinstance(rec, MessageIndex):
                for log_time, offset in rec.records:
                    assert chunk[offset] == 0x05  # a message record ...
                    assert int.from_bytes(chunk[offset + 9:offset + 11], "little") == rec.channel_id
                    assert int.from_bytes(chunk[offset + 15:offset + 23], "little") == log_time
                    checked += 1
    assert checked == sum(counts.values())


def test_identifiers_are_unique_and_valid(tmp_path):
    path = tmp_path / "names.mcap"
    names = [("a/b", "m"), ("a_b", "m"), ("3d/x", "-"), ("em/speed", "rad/s"), ("a.b", "m")]
    with LogWriter(path) as log:
        log.add_channel("/x", names)
        log.write_block("/x", np.array([0.0, 1.0]), np.arange(10.0).reshape(2, 5))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        schema = next(iter(reader.get_summary().schemas.values()))
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    fields = [f.name for f in fds.file[0].message_type[0].field]
    assert fields[0] == "t" and "em_speed" in fields and len(set(fields)) == len(fields) == 6
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fds.file[0])  # the standard runtime accepts the names
    log = read_log(path)
    assert log.channels["/x"].signals == [n for n, _ in names]
    np.testing.assert_array_equal(log.channels["/x"].values, np.arange(10.0).reshape(2, 5))


def test_writer_rejects_bad_input(tmp_path):
    log = LogWriter(tmp_path / "bad.mcap")
    log.add_channel("/m", [("a/x", "m"), ("a/y", "m")])
    with pytest.raises(ValueError, match="already exists"):
        log.add_channel("/m", [("b", "m")])
    with pytest.raises(ValueError, match="duplicate"):
        log.add_channel("/n", [("t", "s")])
    with pytest.raises(KeyError, match="/nope"):
        log.write_block("/nope", np.zeros(1), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="shape"):
        log.write_block("/m", np.zeros(3), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=">= 0"):
        log.write_block("/m", np.array([-1.0]), np.zeros((1, 2)))
    log.write_block("/m", np.zeros(0), np.zeros((0, 2)))  # empty block is a no-op
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.write_block("/m", np.zeros(1), np.zeros((1, 2)))
    assert not read_log(tmp_path / "bad.mcap").truncated


def test_not_an_mcap_file(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello, this is not MCAP\n")
    with pytest.raises(ValueError, match="notes.mcap.*not an MCAP file"):
        read_log(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.mcap"):
        read_log(empty)


def _complete_chunks_end_time(path: Path) -> int | None:
    """Largest message_end_time over the complete chunks of a (possibly cut) file, via mcap itself."""
    end = None
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    end = rec.message_end_time if end is None else max(end, rec.message_end_time)
    except Exception:  # noqa: BLE001 - the cut
        pass
    return end


def test_truncated_file_keeps_everything_before_the_cut(tmp_path):
    path = tmp_path / "full.mcap"
    n = 4000
    t = np.arange(n) * 1e-3
    v = np.column_stack([np.sin(t), 1e5 * np.cos(t), t * t])
    with LogWriter(path, chunk_size=16 * 1024) as log:
        log.add_metadata("run", {"clock": "wall"})
        log.add_channel("/measurements", [("a/x", "m"), ("b/p", "Pa"), ("c/y", "-")])
        for i in range(0, n, 50):
            log.write_block("/measurements", t[i:i + 50], v[i:i + 50])
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 5
    cuts = [9, 40, chunks[0].chunk_start_offset + 10, chunks[1].chunk_start_offset,
            chunks[2].chunk_start_offset + chunks[2].chunk_length,
            chunks[3].chunk_start_offset + chunks[3].chunk_length // 2, len(data) - 1, len(data) - 100]
    cut_path = tmp_path / "cut.mcap"
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        log = read_log(cut_path)
        assert log.truncated, cut
        # everything in complete chunks: chunk index says which chunks ended before the cut
        complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
        rows = 0 if not complete else round(max(c.message_end_time for c in complete) / 1e6) + 50
        ch = log.channels.get("/measurements")
        got = 0 if ch is None else len(ch)
        assert got == rows, cut
        if got:
            np.testing.assert_array_equal(ch.t, t[:rows])
            np.testing.assert_array_equal(ch.values, v[:rows])
        if cut > 100:
            assert log.metadata == {"run": {"clock": "wall"}}


_KILLED_WRITER = r"""
import sys, numpy as np
from rig.mcap_log import LogWriter
log = LogWriter(sys.argv[1])
log.add_metadata("run", {"clock": "stepped"})
log.add_channel("/measurements", [(f"s{k}/x", "m") for k in range(10)])
k = np.arange(10)
i = 0
print("ready", flush=True)
while True:
    t = np.arange(i, i + 100) * 1e-3
    log.write_block("/measurements", t, t[:, None] * k + 1.0)
    if i % 1000 == 0:
        log.write_event(float(t[0]), "tick", str(i))
    i += 100
"""


def test_killed_writer_is_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while (not path.exists() or path.stat().st_size < 300_000) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert path.stat().st_size >= 300_000
    log = read_log(path)
    assert log.truncated
    end = _complete_chunks_end_time(path)
    assert end is not None
    ch = log.channels["/measurements"]
    rows = round(end / 1e6) + 100     # the last complete message starts at ``end`` and holds 100 rows
    assert len(ch) == rows >= 1000
    t = np.arange(rows) * 1e-3
    np.testing.assert_array_equal(ch.t, t)
    np.testing.assert_array_equal(ch.values, t[:, None] * np.arange(10) + 1.0)
    assert log.metadata == {"run": {"clock": "stepped"}}
    assert [e["message"] for e in log.events] == [str(i) for i in range(0, 1000 * len(log.events), 1000)]


@pytest.mark.parametrize("chunked", [True, False])
def test_messages_from_other_writers_are_decoded(tmp_path, chunked):
    """Per-row messages of singular fields (older logs), from a standard protobuf serializer that omits
    zero fields: the reader still gets the rows right."""
    src = tmp_path / "ours.mcap"
    with LogWriter(src) as log:
        log.add_channel("/m", [("a/x", "m"), ("b/y", "m")])
        log.write_block("/m", np.array([0.0]), np.zeros((1, 2)))
    with open(src, "rb") as fh:
        summary = make_reader(fh).get_summary()
    schema = next(iter(summary.schemas.values()))
    channel = next(iter(summary.channels.values()))
    cls, legacy_schema = _legacy_class(schema.name, ["t", "a_x", "b_y"])
    rows = [(0.0, 0.0, 1.5), (0.1, 2.0, 0.0), (0.2, -1.0, 3.0), (0.3, 0.0, 0.0), (0.4, 4.0, 5.0),
            (0.5, 6.0, 7.0), (0.6, 8.0, 9.0), (0.7, 1.0, 2.0), (0.8, 3.0, 0.0)]
    other = tmp_path / "other.mcap"
    with open(other, "wb") as fh:
        w = Writer(fh, use_chunking=chunked)
        w.start()
        sid = w.register_schema(schema.name, schema.encoding, legacy_schema)
        cid = w.register_channel(channel.topic, channel.message_encoding, sid, dict(channel.metadata))
        for t, a, b in rows:
            data = cls(t=t, a_x=a, b_y=b).SerializeToString()
            w.add_message(cid, round(t * 1e9), data, round(t * 1e9))
        w.finish()
    ch = read_log(other).channels["/m"]
    np.testing.assert_array_equal(ch.t, [r[0] for r in rows])
    np.testing.assert_array_equal(ch.values, [r[1:] for r in rows])


def test_slow_channel_chunks_close_by_duration(tmp_path):
    path = tmp_path / "slow.mcap"
    with LogWriter(path, chunk_duration_s=0.5) as log:
        log.add_channel("/slow", [("a/x", "m")])
        for i in range(50):
            log.write_block("/slow", np.array([i * 0.1]), np.array([[float(i)]]))
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 8
    assert max(c.message_end_time - c.message_start_time for c in chunks) <= 0.6e9
    np.testing.assert_array_equal(read_log(path).channels["/slow"]["a/x"], np.arange(50.0))


def test_channel_without_signals_and_too_wide_channel(tmp_path):
    path = tmp_path / "t_only.mcap"
    with LogWriter(path) as log:
        log.add_channel("/clock", [])
        log.write_block("/clock", np.arange(20) * 0.5, np.zeros((20, 0)))
        with pytest.raises(ValueError, match="at most"):
            log.add_channel("/wide", [(f"s/{k}", "-") for k in range(2047)])
    ch = read_log(path).channels["/clock"]
    assert ch.signals == [] and ch.values.shape == (20, 0)
    np.testing.assert_array_equal(ch.t, np.arange(20) * 0.5)


def test_channel_and_log_data_types():
    ch = ChannelData("/x", ["a"], {"t": "s", "a": "m"}, np.array([0.0, 1.0]), np.array([[1.0], [2.0]]))
    log = LogData(Path("x.mcap"), {"/x": ch}, [], {}, False)
    assert len(ch) == 2 and log.signal("a")[2] == "m"
    with pytest.raises(KeyError, match="b"):
        ch["b"]


def test_chunks_close_every_chunk_duration_of_small_blocks(tmp_path):
    """The logger process's setting (10-row blocks at 1 kHz, 0.1 s): a killed writer loses at most ~0.1 s."""
    from rig.log_process import CHUNK_S

    path = tmp_path / "timed.mcap"
    t, v = _wide_values(3000)
    with LogWriter(path, chunk_duration_s=CHUNK_S) as log:
        log.add_channel("/measurements", WIDE)
        for i in range(0, 3000, 10):
            log.write_block("/measurements", t[i:i + 10], v[i:i + 10])
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert len(chunks) >= 25
    assert max(spans) <= CHUNK_S + 0.01 + 1e-9          # closed after the block that passed CHUNK_S
    np.testing.assert_array_equal(read_log(path).channels["/measurements"].values, v)


_ORPHANED_LOGGER = r"""
import os, signal, sys, time
import numpy as np
from rig.log_process import ChannelSpec, LogProcess
specs = [ChannelSpec("/a", (("x", "m"),), 1, 2)]
lp = LogProcess(sys.argv[1], specs, 2, {"run": {"clock": "wall"}}, capacity=4096).start()
print(lp.pid, flush=True)
rows = np.zeros((3000, 2))
rows[:, 0] = np.arange(3000) * 1e-3
rows[:, 1] = np.arange(3000)
lp.push_block_wait(rows[:2000])
lp.event(0.5, "step_start", "one", {"index": 0.0})
time.sleep(0.3)                      # the event is in the queue's pipe
lp.push_block_wait(rows[2000:])      # most of these are still in the ring at the kill
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_logger_outliving_its_killed_parent_drains_the_ring_and_closes_the_log(tmp_path):
    path = tmp_path / "orphan.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", _ORPHANED_LOGGER, str(path)], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    logger_pid = int(res.stdout.split()[0])
    deadline = time.monotonic() + 30
    while True:                          # the orphaned logger finishes the file on its own
        log = read_log(path)
        if not log.truncated or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not log.truncated
    ch = log.channels["/a"]
    np.testing.assert_array_equal(ch["x"], np.arange(3000.0))   # every row the parent pushed
    assert log.metadata["log_stats"]["orphaned"] == "True"
    assert log.metadata["log_stats"]["rows_written"] == "3000"
    assert [e["kind"] for e in log.events] == ["step_start", "controller_lost"]   # no run_end
    assert log.events[-1]["t"] == pytest.approx(2.999)
    deadline = time.monotonic() + 10
    while Path(f"/proc/{logger_pid}").exists() and time.monotonic() < deadline:
        try:
            if Path(f"/proc/{logger_pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                break                    # exited, not yet reaped by its new parent
        except OSError:
            break
        time.sleep(0.05)
    else:
        assert not Path(f"/proc/{logger_pid}").exists(), "the orphaned logger kept running"


# --------------------------------------------------------------------------- compression and the fast reader
def _smooth_rows(n: int, m: int = 12, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Rows like a stand's: smooth signals plus noise, some held (full-precision float64)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    v = np.sin(t[:, None] / rng.uniform(1, 30, m) + rng.uniform(0, 6, m)) * rng.uniform(1, 1e6, m)
    v[:, : m // 2] += rng.normal(scale=1e-3, size=(n, m // 2)) * v[:, : m // 2].std(axis=0)
    v[:, -2:] = np.floor(t[:, None] / 7.0)  # held, like commands
    return t, v


def _write_blocks(path: Path, t, v, block: int, **kw) -> None:
    from rig.log_process import CHUNK_S

    with LogWriter(path, chunk_duration_s=CHUNK_S, **kw) as log:
        log.add_channel("/a", [(f"a/s{k}", "Pa") for k in range(v.shape[1] // 2)])
        log.add_channel("/b", [(f"b/s{k}", "m") for k in range(v.shape[1] - v.shape[1] // 2)])
        h = v.shape[1] // 2
        for i in range(0, len(t), block):
            log.write_block("/a", t[i:i + block], v[i:i + block, :h])
            log.write_block("/b", t[i:i + block], v[i:i + block, h:])


def _chunk_records(path: Path) -> list[Chunk]:
    with open(path, "rb") as fh:
        return [r for r in StreamReader(fh, emit_chunks=True).records if isinstance(r, Chunk)]


def test_chunks_are_plain_zstd_with_parameters_by_how_rows_arrive(tmp_path):
    """Rows as they come (the real-time logger's 10-row blocks): the tuned parameters; bulk blocks: the fast ones."""
    from rig.mcap_writer import ZSTD_FAST, ZSTD_SMALL, _compressor

    t, v = _smooth_rows(6000)
    for block, params in ((10, ZSTD_SMALL), (2000, ZSTD_FAST)):
        path = tmp_path / f"b{block}.mcap"
        _write_blocks(path, t, v, block)
        chunks = _chunk_records(path)
        assert len(chunks) >= 10
        plain = zstandard.ZstdDecompressor()          # any zstd decoder reads the chunks
        redo = _compressor(params, 64 * 1024)
        for c in chunks[:-1]:                         # (the last one is closed by the file's end)
            assert c.compression == "zstd"
            data = plain.decompress(c.data, max_output_size=c.uncompressed_size)
            assert redo.compress(data) == c.data
        log = read_log(path)
        np.testing.assert_array_equal(log.channels["/a"].values, v[:, :6])
        np.testing.assert_array_equal(log.channels["/b"].values, v[:, 6:])
        np.testing.assert_array_equal(log.channels["/b"].t, t)


def test_tuned_compression_is_smaller_than_zstd_level_3(tmp_path):
    t, v = _smooth_rows(6000)
    _write_blocks(tmp_path / "tuned.mcap", t, v, 10)
    _write_blocks(tmp_path / "level3.mcap", t, v, 10, compression_level=3)
    tuned = sum(len(c.data) for c in _chunk_records(tmp_path / "tuned.mcap"))
    level3 = sum(len(c.data) for c in _chunk_records(tmp_path / "level3.mcap"))
    assert tuned < 0.97 * level3       # measured: 0.94 (6-7 % smaller) on these columns
    a, b = read_log(tmp_path / "tuned.mcap"), read_log(tmp_path / "level3.mcap")
    for topic in ("/a", "/b"):
        np.testing.assert_array_equal(a.channels[topic].values, b.channels[topic].values)


def test_cut_inside_a_chunk_or_its_message_indexes_keeps_the_complete_chunks(tmp_path):
    """The real-time logger's layout (10-row blocks, chunks closed every 0.1 s), cut anywhere near chunk ends."""
    path = tmp_path / "full.mcap"
    t, v = _smooth_rows(3000)
    _write_blocks(path, t, v, 10)
    data = path.read_bytes()
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    cut_path = tmp_path / "cut.mcap"
    for c in chunks[3:6]:
        end = c.chunk_start_offset + c.chunk_length
        for cut in (c.chunk_start_offset + c.chunk_length // 2, end - 1, end, end + 5, end + 30,
                    end + c.message_index_length - 1, end + c.message_index_length):
            cut_path.write_bytes(data[:cut])
            log = read_log(cut_path)
            assert log.truncated
            # what the mcap library itself gets out of the cut file: the messages of the complete chunks
            got: dict[int, int] = {}
            try:
                with open(cut_path, "rb") as fh:
                    for rec in StreamReader(fh).records:
                        if isinstance(rec, Message):
                            got[rec.channel_id] = got.get(rec.channel_id, 0) + _message_rows(rec.data)
            except Exception:  # noqa: BLE001 - the cut
                pass
            assert sum(got.values()) > 0
            for cid, topic, cols in ((1, "/a", slice(0, 6)), (2, "/b", slice(6, 12))):
                ch = log.channels[topic]
                rows = got.get(cid, 0)
                assert len(ch) == rows, (cut, topic)
                np.testing.assert_array_equal(ch.t, t[:rows])
                np.testing.assert_array_equal(ch.values, v[:rows, cols])


def test_damaged_chunk_is_skipped_and_the_rest_read(tmp_path):
    path = tmp_path / "run.mcap"
    t, v = _smooth_rows(3000)
    _write_blocks(path, t, v, 10)
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    bad = chunks[4]
    data[bad.chunk_start_offset + bad.chunk_length - 20] ^= 0x55   # inside the compressed records
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.truncated
    ch = log.channels["/a"]
    # (message times are those of their first row; a message holds a 10-row block)
    lost = (t * 1e9 >= bad.message_start_time - 1) & (t * 1e9 <= bad.message_end_time + 10e6 + 1)
    assert 0 < len(t) - len(ch) <= lost.sum()
    keep = np.isin(t, ch.t)
    np.testing.assert_array_equal(ch.values, v[keep, :6])
    assert keep[:round(bad.message_start_time / 1e6)].all() and keep[round(bad.message_end_time / 1e6) + 10:].all()


def test_reader_without_row_counts_and_with_small_batches_reads_the_same(tmp_path, monkeypatch):
    """No summary counts and no message indexes: the arrays grow; tiny batches: many decoded in flight."""
    import rig.mcap_reader as reader

    path = tmp_path / "run.mcap"
    t, v = _write_sample(path, n=6000)
    ref = read_log(path)
    monkeypatch.setattr(reader, "_summary_counts", lambda fh, size: None)
    monkeypatch.setattr(reader, "_index_counts", lambda fh, size: ({}, 0))
    monkeypatch.setattr(reader, "_BATCH_BYTES", 3000)
    log = read_log(path)
    assert log.truncated is False and log.events == ref.events and log.metadata == ref.metadata
    for topic, ch in ref.channels.items():
        np.testing.assert_array_equal(log.channels[topic].t, ch.t)
        np.testing.assert_array_equal(log.channels[topic].values, ch.values)
    np.testing.assert_array_equal(log.channels["/measurements"].values, v)


def test_channel_added_mid_run_and_many_rows_outside_the_fixed_layout(tmp_path):
    """A channel record inside a later chunk; thousands of rows a standard serializer wrote (zeros omitted)."""
    path = tmp_path / "late.mcap"
    t = np.arange(3000) * 1e-3
    with LogWriter(path) as log:
        log.add_channel("/a", [("a/x", "m")])
        log.write_block("/a", t[:2000], t[:2000, None])
        log.add_channel("/late", [("l/x", "m"), ("l/y", "m")])
        log.write_block("/a", t[2000:], t[2000:, None])
        log.write_block("/late", t[2000:], np.column_stack([t[2000:], -t[2000:]]))
    log = read_log(path)
    np.testing.assert_array_equal(log.channels["/a"]["a/x"], t)
    np.testing.assert_array_equal(log.channels["/late"].values, np.column_stack([t[2000:], -t[2000:]]))

    src = log.channels
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    schema = next(s for s in summary.schemas.values() if s.name.endswith("Late"))
    channel = next(c for c in summary.channels.values() if c.topic == "/late")
    cls, legacy_schema = _legacy_class(schema.name, ["t", "l_x", "l_y"])
    n = 10000
    tt = np.arange(n) * 1e-3
    x = np.where(np.arange(n) % 3 == 0, 0.0, tt)                    # every third row omits l/x
    other = tmp_path / "other.mcap"
    with open(other, "wb") as fh:
        w = Writer(fh, chunk_size=256 * 1024)
        w.start()
        sid = w.register_schema(schema.name, schema.encoding, legacy_schema)
        cid = w.register_channel(channel.topic, channel.message_encoding, sid, dict(channel.metadata))
        for ti, xi in zip(tt.tolist(), x.tolist()):
            w.add_message(cid, round(ti * 1e9), cls(t=ti, l_x=xi, l_y=1.5).SerializeToString(), round(ti * 1e9))
        w.finish()
    ch = read_log(other).channels["/late"]
    assert src["/late"].signals == ch.signals
    np.testing.assert_array_equal(ch.t, tt)
    np.testing.assert_array_equal(ch.values, np.column_stack([x, np.full(n, 1.5)]))


def test_float32_channels_batches_and_one_row_per_message(tmp_path):
    """precision="float32": the values come back as the float32 nearest to them (t exactly); a block is cut
    into messages of at most 100 rows (statistics count messages); max_rows_per_message=1 is a message per row."""
    t = np.arange(250) * 1e-3 + 1.0
    v = np.column_stack([np.sin(t) * 1e5, 1.0 / 3.0 + t])
    for per, messages in ((100, 3), (1, 250)):
        path = tmp_path / f"p{per}.mcap"
        with LogWriter(path, max_rows_per_message=per) as log:
            log.add_channel("/m", [("a/p", "Pa"), ("b/x", "m")], precision="float32")
            log.add_channel("/c", [("c/u", "-")])
            log.write_block("/m", t, v)
            log.write_block("/c", t, v[:, :1])
        data = read_log(path)
        m, c = data.channels["/m"], data.channels["/c"]
        assert (m.precision, c.precision) == ("float32", "float64")
        np.testing.assert_array_equal(m.t, t)
        np.testing.assert_array_equal(m.values, v.astype(np.float32).astype(np.float64))
        np.testing.assert_array_equal(m.as_stored(v), m.values)
        np.testing.assert_array_equal(c.values[:, 0], v[:, 0])
        assert np.max(np.abs(m.values - v) / np.abs(v)) <= 2.0 ** -24
        assert data.metadata == {}                       # the row-count record is the reader's, not the user's
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            by_topic = {ch.topic: cid for cid, ch in summary.channels.items()}
            assert summary.statistics.channel_message_counts[by_topic["/m"]] == messages
            rows = {k: 0 for k in by_topic}
            for schema, channel, message in reader.iter_messages():
                rows[channel.topic] += _message_rows(message.data)
            assert rows == {"/m": 250, "/c": 250}
            assert json.loads(summary.channels[by_topic["/m"]].metadata["max_rows_per_message"]) == per
    with pytest.raises(ValueError, match="precision"):
        LogWriter(tmp_path / "bad.mcap").add_channel("/x", [("x", "-")], precision="float16")


def test_metadata_with_a_lone_surrogate_is_written_escaped(tmp_path):
    """A file name decoded with surrogateescape (bytes that are not UTF-8) must not stop the log."""
    path = tmp_path / "meta.mcap"
    with LogWriter(path) as log:
        log.add_metadata("provenance", {"cyclogram": "/data/r\udcfcn.yaml", "ok": "plain"})
    assert read_log(path).metadata["provenance"] == {"cyclogram": "/data/r\\udcfcn.yaml", "ok": "plain"}
