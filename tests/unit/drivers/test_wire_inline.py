"""``InlineIO.read_table`` (the tick's whole read in one kernel) against the read it replaces:
``snapshot`` + ``mb_latest_into`` + WireStand's ``_assemble``, fed the same CAN datagrams on a real
``rig_unix`` socket and the same Modbus poller table."""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np

from drivers.can_records import RECORD_SIZE
from drivers.can_unix import UnixDatagramBus
from drivers.modbus_map import load_register_map
from drivers.wire_inline import InlineIO
from drivers.wire_stand import _assemble
from tests.unit.drivers.test_can_records import _codec, _record, _stand_frames, _stream

ROOT = Path(__file__).resolve().parents[3]


def _io(tmp_path: Path, name: str):
    codec = _codec("a7v_zm44_kes")
    frames = _stand_frames(codec)
    signals = [s for sigs in frames.values() for s in sigs]
    rmap = load_register_map(ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml")
    rx = UnixDatagramBus(channel=str(tmp_path / name))
    tx = UnixDatagramBus(channel=str(tmp_path / name), receive=False)
    return InlineIO(codec, frames, signals, rx, rmap), rx, tx, signals


def _fill_poller(io: InlineIO, rng: np.random.Generator, now: float) -> None:
    """The poller's table as its thread leaves it (sequence even): values inside each range, one outside."""
    p = io.poller
    for j, name in enumerate(p.table_names):
        lo, hi = io.guard.lo[io.guard.names.index(name)], io.guard.hi[io.guard.names.index(name)]
        p.table_v[j] = rng.uniform(lo, hi) if math.isfinite(lo) and math.isfinite(hi) else rng.normal()
        p.table_t[j] = now - rng.uniform(0.0, 0.05)
    p.table_v[0] = io.guard.hi[io.guard.names.index(p.table_names[0])] + 1e3      # refused by the guard
    p.table_seq[0] += 2


def test_read_table_gives_the_table_of_the_python_read(tmp_path, caplog):
    caplog.set_level(logging.CRITICAL, logger="drivers.wire_io")      # the refused value's warnings
    ref, ref_rx, ref_tx, signals = _io(tmp_path, "ref")
    got, got_rx, got_tx, _ = _io(tmp_path, "got")
    assert got.compiled
    try:
        mb_names = tuple(n for n in ref.poller.table_names[:6])
        width = len(signals) + len(mb_names) + 2                 # two table slots nobody fills
        order = np.random.default_rng(1).permutation(width)
        can_pos, mb_idx = order[:len(signals)].astype(np.int64), order[len(signals):-2].astype(np.int64)
        rng = np.random.default_rng(7)
        stream = _stream(ref.records.codec, rng, 240)
        ref_v, ref_a = np.full(width, np.nan), np.full(width, np.inf)
        got_v, got_a = ref_v.copy(), ref_a.copy()
        snap_v, snap_t = np.full(len(signals), np.nan), np.full(len(signals), -np.inf)
        mb_v, mb_a = np.zeros(len(mb_names)), np.zeros(len(mb_names))
        span = 0.0
        for start in range(0, len(stream), 12):
            data = b"".join(_record(m) for m in stream[start:start + 12])
            for tx in (ref_tx, got_tx):
                tx._deliver(data, len(data) // RECORD_SIZE, 1.0)
            seed = int(rng.integers(1 << 30))
            now = time.monotonic()
            for io in (ref, got):
                _fill_poller(io, np.random.default_rng(seed), now)
                io._mb_next = 0.0                                # due in both
            t_ref = time.monotonic()
            ref.snapshot(snap_v, snap_t)
            ref.mb_latest_into(mb_names, mb_v, mb_a)
            worst_ref = _assemble(snap_v, snap_t, can_pos, mb_v, mb_a, mb_idx, time.monotonic(), ref_v, ref_a)
            worst = got.read_table(mb_names, can_pos, mb_idx, got_v, got_a)
            span = max(span, time.monotonic() - t_ref)
            np.testing.assert_array_equal(got_v, ref_v)
            # the two reads stamp arrivals and ages a few µs apart, in this round and in the round a value
            # arrived: the ages agree within two of the longest such intervals
            np.testing.assert_allclose(got_a[np.isfinite(ref_a)], ref_a[np.isfinite(ref_a)], rtol=0,
                                       atol=2 * span + 1e-9)
            assert np.array_equal(np.isfinite(got_a), np.isfinite(ref_a))
            assert abs(worst - worst_ref) <= 2 * span + 1e-9
            np.testing.assert_array_equal(got._counts, ref._counts)
        assert got.guard.count == ref.guard.count > 0              # the out-of-range value counted alike
        assert got_rx.stats()["received"] == ref_rx.stats()["received"] == len(stream)
        assert np.isnan(got_v[order[-2:]]).all()
    finally:
        for bus in (ref_rx, ref_tx, got_rx, got_tx):
            bus.shutdown()
