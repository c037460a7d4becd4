"""drivers/can_records.py: records packed by the kernel are the transport's own, and the compiled intake
does what FrameIntake.take does, record by record.

References: ``UnixDatagramBus._encode(CanCodec.encode(...))`` for the records (the stamp excepted, which
the test fixes), and a real :class:`drivers.wire_io.FrameIntake` fed the same frames as ``can.Message``
for the intake: values, stamps and every counter must agree exactly.
"""
from __future__ import annotations

import logging
import struct
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.can_codec import CanCodec
from drivers.can_plan import CanPlan
from drivers.can_records import RECORD_SIZE, RecordIntake, intake_records, pack_records
from drivers.can_unix import FRAME
from stands.kes.profile import KES_CAN_SIGNALS
from stands.a7v_zm44_kes.profile import A7V_PROFILE
from stands.kes.profile import KES_PROFILE
from drivers.wire_io import INTAKE_COUNTERS, FrameIntake

ROOT = Path(__file__).resolve().parents[3]
STANDS = {"a7v_zm44_kes": (A7V_PROFILE.signals, None), "kes": (KES_PROFILE.signals, KES_CAN_SIGNALS)}
_QUIET = logging.getLogger("test_can_records.quiet")
_QUIET.setLevel(logging.CRITICAL)
_QUIET.propagate = False


def _codec(stem: str) -> CanCodec:
    specs, contract = STANDS[stem]
    path = ROOT / "config" / "can" / f"{stem}.dbc"
    return CanCodec(path, specs) if contract is None else CanCodec(path, specs, required=contract)


def _stand_frames(codec: CanCodec) -> dict[str, list[str]]:
    return {f: codec.frame_signals(f) for f in codec.frames_from("STAND") if codec.cycle_time_s(f)}


def _random_values(codec: CanCodec, frame: str, rng: np.random.Generator) -> dict[str, float]:
    out = {}
    for name in codec.frame_signals(frame):
        s = codec.signal(name)
        out[name] = float(rng.uniform(s.minimum_si, s.maximum_si))
    return out


@pytest.mark.parametrize("stem", sorted(STANDS))
def test_packed_records_are_the_transports_records_of_cantools_frames(stem):
    codec = _codec(stem)
    frames = [f for f in codec.frame_names()]
    layout = tuple(sorted({n for f in frames for n in codec.frame_signals(f)}))
    plan = CanPlan(codec, layout)
    rng = np.random.default_rng(7)
    stamp = 1234.5678
    for trial in range(200):
        vec = np.zeros(len(layout))
        values = {}
        for f in frames:
            values.update(_random_values(codec, f, rng))
        for n, v in values.items():
            vec[plan.index[n]] = v
        ks = np.array([plan.frame(f) for f in frames], dtype=np.int64)
        counters = rng.integers(0, 16, len(frames)).astype(np.int64)
        out = np.zeros(RECORD_SIZE * len(frames), dtype=np.uint8)
        codes = np.zeros(len(frames), dtype=np.int64)
        n = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, stamp, out, codes)
        assert n == RECORD_SIZE * len(frames) and (codes == -1).all()
        for m, f in enumerate(frames):
            msg = codec.encode(f, {s: values[s] for s in codec.frame_signals(f)}, counter=int(counters[m]))
            ref = FRAME.pack(1, 0x01 if msg.is_extended_id else 0, 0, msg.arbitration_id, stamp, len(msg.data),
                             bytes(msg.data))
            assert bytes(out[m * RECORD_SIZE:(m + 1) * RECORD_SIZE]) == ref, (f, trial)


def _message(codec: CanCodec, frame: str, values: dict[str, float], counter: int) -> can.Message:
    return codec.encode(frame, values, counter=counter)


def _stream(codec: CanCodec, rng: np.random.Generator, n: int) -> list[can.Message]:
    """Good frames with in-order, repeated and skipped counters, other nodes' frames, unknown ids, wrong
    lengths, remote frames, and data with raw values outside the DBC range."""
    stand = list(_stand_frames(codec))
    others = [f for f in codec.frame_names() if f not in stand]
    counter = {f: 0 for f in stand}
    out = []
    for _ in range(n):
        kind = rng.choice(["good"] * 6 + ["repeat", "skip", "other", "unknown", "length", "remote", "raw"])
        f = stand[int(rng.integers(len(stand)))]
        if kind in ("good", "repeat", "skip"):
            step = {"good": 1, "repeat": 0, "skip": int(rng.integers(2, 5))}[kind]
            counter[f] = (counter[f] + step) % codec.counter_modulus(f)
            out.append(_message(codec, f, _random_values(codec, f, rng), counter[f]))
        elif kind == "other" and others:
            g = others[int(rng.integers(len(others)))]
            out.append(_message(codec, g, _random_values(codec, g, rng), 0))
        elif kind == "unknown":
            out.append(can.Message(arbitration_id=0x7EE, is_extended_id=False, data=bytes(8)))
        elif kind == "length":
            msg = _message(codec, f, _random_values(codec, f, rng), 0)
            out.append(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(msg.data)[:5]))
        elif kind == "remote":
            msg = _message(codec, f, _random_values(codec, f, rng), 0)
            out.append(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_remote_frame=True,
                                   dlc=len(msg.data)))
        else:
            msg = _message(codec, f, _random_values(codec, f, rng), 0)
            out.append(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                   data=rng.integers(0, 256, len(msg.data)).astype(np.uint8).tobytes()))
    return out


def _record(msg: can.Message) -> bytes:
    flags = (0x01 if msg.is_extended_id else 0) | (0x02 if msg.is_remote_frame else 0)
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return FRAME.pack(1, flags, 0, msg.arbitration_id, 0.0, msg.dlc if msg.is_remote_frame else len(data), data)


@pytest.mark.parametrize("stem", sorted(STANDS))
def test_the_compiled_intake_takes_what_frame_intake_takes(stem):
    codec = _codec(stem)
    frames = _stand_frames(codec)
    signals = [s for sigs in frames.values() for s in sigs]
    intake = FrameIntake(codec, frames, signals, logger=_QUIET)
    plan = CanPlan(codec, tuple(signals))
    accept = np.zeros(len(plan.frame_names), dtype=np.uint8)
    for f in frames:
        accept[plan.frame(f)] = 1
    ref_v, ref_t = np.full(len(signals), np.nan), np.full(len(signals), -np.inf)
    ref_c = np.zeros(len(INTAKE_COUNTERS), dtype=np.int64)
    got_v, got_t = ref_v.copy(), ref_t.copy()
    got_c = ref_c.copy()
    last = np.full(len(plan.frame_names), -1, dtype=np.int64)
    refused = np.zeros(len(plan.signal_names), dtype=np.uint8)
    status, detail = np.zeros(16, dtype=np.int64), np.zeros(16, dtype=np.int64)
    rng = np.random.default_rng(11)
    stream = _stream(codec, rng, 3000)
    for start in range(0, len(stream), 16):               # batches of up to 16 records, stamped per batch
        batch = stream[start:start + 16]
        now = 100.0 + start * 1e-3
        for msg in batch:
            intake.take(msg, now, ref_v, ref_t, ref_c)
        buf = np.frombuffer(b"".join(_record(m) for m in batch), dtype=np.uint8)
        intake_records(plan.frames, plan.sig_int, plan.sig_real, plan.lookup, accept, buf, len(buf), now,
                       got_v, got_t, last, got_c, refused, status, detail)
        np.testing.assert_array_equal(got_v, ref_v)
        np.testing.assert_array_equal(got_t, ref_t)
        assert dict(zip(INTAKE_COUNTERS, got_c)) == dict(zip(INTAKE_COUNTERS, ref_c)), start
    assert ref_c[INTAKE_COUNTERS.index("counter_repeated")] > 0 and ref_c[INTAKE_COUNTERS.index("out_of_range")] > 0
    assert ref_c[INTAKE_COUNTERS.index("wrong_length")] > 0 and ref_c[INTAKE_COUNTERS.index("unknown_id")] > 0


def test_record_intake_warns_with_frame_intakes_words(caplog):
    codec = _codec("a7v_zm44_kes")
    frames = _stand_frames(codec)
    signals = [s for sigs in frames.values() for s in sigs]
    log = logging.getLogger("test_can_records.intake")
    intake = RecordIntake(codec, frames, signals, log)
    good = codec.encode("STAND_Speeds", {"em/speed": 10.0, "kes1/speed": 0.0, "kes2/speed": 0.0}, counter=3)
    bad_range = codec.encode("STAND_Pressures", {"hst/pressure": 1e5, "a7v/control_pressure": 1e5}, counter=0)
    raw = bytearray(bad_range.data)
    raw[0:2] = (65535).to_bytes(2, "little")                 # 654.34 bar raw, the DBC's range ends at 400 bar
    batch = [good, good, can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8)),
             can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=bytes(5)),
             can.Message(arbitration_id=bad_range.arbitration_id, is_extended_id=False, data=bytes(raw))]
    data = b"".join(_record(m) for m in batch)
    intake.buf[:len(data)] = np.frombuffer(data, dtype=np.uint8)
    values, stamps = np.full(len(signals), np.nan), np.full(len(signals), -np.inf)
    counts = np.zeros(len(INTAKE_COUNTERS), dtype=np.int64)
    with caplog.at_level(logging.WARNING, logger="test_can_records.intake"):
        assert intake.take(len(data), 5.0, values, stamps, counts) == 2
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "STAND_Speeds: rolling counter 3 repeated (stale frame): not taken" in text
    assert "11-bit id 0x7AB is not in a7v_zm44_kes.dbc: dropped" in text
    assert "5 data bytes" in text or "length" in text
    assert "hst/pressure = 6.5" in text and "outside the DBC range" in text
    assert values[signals.index("em/speed")] == pytest.approx(10.0, abs=0.125 * 3.1416 / 30)   # one DBC bit


def _bus_pair(tmp_path):
    from drivers.can_unix import UnixDatagramBus

    rx = UnixDatagramBus(channel=str(tmp_path / "ch"))
    tx = UnixDatagramBus(channel=str(tmp_path / "ch"), receive=False)
    return rx, tx


def test_the_compiled_drain_reads_what_drain_records_reads(tmp_path):
    """Same datagrams through the Python drain and the compiled one: same bytes, same refusals, same counts."""
    from drivers.can_records import D_BAD, D_BYTES, D_ERRNO, D_READ, D_RECORDS, recv_datagrams

    rx, tx = _bus_pair(tmp_path)
    try:
        rng = np.random.default_rng(5)
        sizes = [1, 3, 16, 2, 1, 7]
        datagrams = [b"".join(FRAME.pack(1, 0, 0, int(rng.integers(0, 0x7FF)), 1.5, 8, rng.bytes(8))
                              for _ in range(n)) for n in sizes]
        datagrams.insert(2, datagrams[0][:50])                    # not a whole record: refused
        datagrams.insert(4, b"\x02" + datagrams[0][1:])           # a record of another version: refused
        for d in datagrams:
            tx._deliver(d, max(1, len(d) // RECORD_SIZE), 1.0)
        ref = np.zeros(RECORD_SIZE * 16 * 64, dtype=np.uint8)
        n_ref, read_ref = rx.drain_records(ref)
        counts_ref = rx.stats()
        for d in datagrams:
            tx._deliver(d, max(1, len(d) // RECORD_SIZE), 1.0)
        got, report = np.zeros_like(ref), np.zeros(6, dtype=np.int64)
        assert recv_datagrams(rx.fileno(), got, 64, report) == n_ref
        assert (report[D_BYTES], report[D_READ], report[D_BAD]) == (n_ref, read_ref, 2)
        assert report[D_RECORDS] == sum(sizes) and report[D_ERRNO] == 0
        np.testing.assert_array_equal(got[:n_ref], ref[:n_ref])
        rx.count_drained(int(report[D_RECORDS]), int(report[D_BAD]))
        counts = rx.stats()
        assert counts["received"] == 2 * counts_ref["received"] and counts["bad_frames"] == 2 * counts_ref["bad_frames"]
        assert recv_datagrams(rx.fileno(), got, 64, report) == 0 and report[D_ERRNO] == 0   # drained: EAGAIN
        assert recv_datagrams(10_000, got, 64, report) == 0 and report[D_ERRNO] == 9         # EBADF is reported
    finally:
        rx.shutdown()
        tx.shutdown()


def test_record_intake_drain_takes_what_take_takes(tmp_path):
    """RecordIntake.drain (socket read and intake in one kernel) against drain_records + take."""
    codec = _codec("a7v_zm44_kes")
    frames = _stand_frames(codec)
    signals = [s for sigs in frames.values() for s in sigs]
    ref, got = RecordIntake(codec, frames, signals, _QUIET), RecordIntake(codec, frames, signals, _QUIET)
    rx, tx = _bus_pair(tmp_path)
    rng = np.random.default_rng(3)
    stream = _stream(codec, rng, 600)
    arrays = lambda: (np.full(len(signals), np.nan), np.full(len(signals), -np.inf),
                      np.zeros(len(INTAKE_COUNTERS), dtype=np.int64))
    (rv, rt, rc), (gv, gt, gc) = arrays(), arrays()
    try:
        for start in range(0, len(stream), 12):
            data = b"".join(_record(m) for m in stream[start:start + 12])
            now = 10.0 + start * 1e-3
            tx._deliver(data, len(data) // RECORD_SIZE, 1.0)
            n, _ = rx.drain_records(ref.buf)
            ref.take(n, now, rv, rt, rc)
            tx._deliver(data, len(data) // RECORD_SIZE, 1.0)
            got.drain(rx.fileno(), now, gv, gt, gc)
            np.testing.assert_array_equal(gv, rv)
            np.testing.assert_array_equal(gt, rt)
            np.testing.assert_array_equal(gc, rc)
        assert rc[INTAKE_COUNTERS.index("counter_repeated")] > 0 and rc[INTAKE_COUNTERS.index("unknown_id")] > 0
        with pytest.raises(OSError):
            got.drain(10_000, 0.0, gv, gt, gc)              # a closed descriptor: the error is raised
    finally:
        rx.shutdown()
        tx.shutdown()


def _pack_send_args(codec: CanCodec, rng: np.random.Generator):
    frames = [f for f in codec.frame_names()][:3]
    layout = tuple(sorted({n for f in frames for n in codec.frame_signals(f)}))
    plan = CanPlan(codec, layout)
    vec = np.zeros(len(layout))
    for f in frames:
        for n, v in _random_values(codec, f, rng).items():
            vec[plan.index[n]] = v
    ks = np.array([plan.frame(f) for f in frames], dtype=np.int64)
    counters = rng.integers(0, 16, len(frames)).astype(np.int64)
    return plan, ks, vec, counters


def test_the_compiled_send_delivers_what_send_records_delivers(tmp_path):
    """pack_send + settle_sent against pack_records + send_records: same datagram to every peer, same counts."""
    from drivers.can_records import pack_send
    from drivers.can_unix import UnixDatagramBus

    ch = str(tmp_path / "ch")
    rx1, rx2 = UnixDatagramBus(channel=ch), UnixDatagramBus(channel=ch)
    tx_ref, tx = UnixDatagramBus(channel=ch, receive=False), UnixDatagramBus(channel=ch, receive=False)
    rng = np.random.default_rng(11)
    try:
        for _ in range(5):
            plan, ks, vec, counters = _pack_send_args(_codec("a7v_zm44_kes"), rng)
            n = ks.shape[0]
            ref, got = np.zeros(RECORD_SIZE * n, dtype=np.uint8), np.zeros(RECORD_SIZE * n, dtype=np.uint8)
            codes, errors = np.zeros(n, dtype=np.int64), np.zeros(4, dtype=np.int64)
            size = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, 2.5, ref, codes)
            tx_ref.send_records(ref[:size])
            fds = tx.peer_fds()
            assert fds.shape[0] == 2
            assert pack_send(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, 2.5, got, codes, fds,
                             errors) == size
            assert (errors[:2] == 0).all()
            tx.settle_sent(got[:size], n, fds, errors)
            np.testing.assert_array_equal(got, ref)
            for rx in (rx1, rx2):
                buf = np.zeros(RECORD_SIZE * 16 * 4, dtype=np.uint8)
                k, datagrams = rx.drain_records(buf)
                assert datagrams == 2 and k == 2 * size
                assert bytes(buf[:size]) == bytes(buf[size:k]) == bytes(ref[:size])
        assert tx.stats() == tx_ref.stats()
        assert tx.stats()["delivered"] == 2 * tx.stats()["sent"]
    finally:
        for b in (rx1, rx2, tx_ref, tx):
            b.shutdown()


def test_a_full_or_gone_peer_of_the_compiled_send_is_settled_as_send_records_settles_it(tmp_path):
    """EAGAIN from a peer whose queue is full: dropped and counted after the bound; a peer gone: removed."""
    from drivers.can_records import pack_send
    from drivers.can_unix import UnixDatagramBus

    ch = str(tmp_path / "ch")
    slow, gone = UnixDatagramBus(channel=ch), UnixDatagramBus(channel=ch)
    tx = UnixDatagramBus(channel=ch, receive=False, full_wait_s=0.01)
    plan, ks, vec, counters = _pack_send_args(_codec("a7v_zm44_kes"), np.random.default_rng(2))
    n = ks.shape[0]
    buf, codes, errors = np.zeros(RECORD_SIZE * n, dtype=np.uint8), np.zeros(n, dtype=np.int64), np.zeros(4, np.int64)
    try:
        first = tx.peer_fds()
        assert first.shape[0] == 2
        gone._rx.close()                  # a peer that died: its socket file stays, a send is refused
        sent = 0
        while True:                                      # fill `slow`'s queue until the kernel sees EAGAIN
            fds = tx.peer_fds()
            size = pack_send(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, 1.0, buf, codes, fds,
                             errors)
            assert size == RECORD_SIZE * n or size == -int((errors[:fds.shape[0]] != 0).sum())
            tx.settle_sent(buf, n, fds, errors)
            sent += 1
            if tx.stats()["dropped_full"]:
                break
            assert sent < 1000
        stats = tx.stats()
        assert stats["sent"] == sent * n
        assert stats["delivered"] + stats["dropped_full"] == stats["sent"]       # nothing lost silently
        assert stats["dropped_full"] == n and stats["peers"] == 1
        assert stats["dropped_peers_gone"] == 1 and stats["stale_removed"] == 1
        assert tx.peer_fds() is not first and tx.peer_fds().shape[0] == 1      # the peers changed: a new array
        assert tx.peer_fds() is tx.peer_fds()                                   # ... kept while they stay
    finally:
        for b in (slow, gone, tx):
            b.shutdown()
