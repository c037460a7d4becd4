"""The stand's receive side in the loop's own thread: frames drained at every read (``io="inline"``).

On ``rig_unix`` the frames of a tick arrive as one datagram
(:meth:`drivers.can_unix.UnixDatagramBus.send_records`) and are taken by one
compiled call (:class:`drivers.can_records.RecordIntake`), and the socket's
reads are made inside that call too (:mod:`drivers.posix_calls`), so draining
the socket at the start of each tick -- ros2_control's read -> update -> write
-- costs one kernel call and its system calls, less than a helper process that
wakes for every datagram and a shared-memory table between the two
(measured on the emulated rig: see docs/benchmarks.md).  The latest-value
table lives in this process; no lock is needed because only the loop's thread
touches it.

The Modbus side is :class:`drivers.wire_io.ThreadIO`'s (the poller thread,
the range guard); the loop copies the poller's table at most every
:data:`MB_REFRESH_S`, since the registers change at their poll period (20 ms),
and computes the ages every tick.

What happens to bad frames is the intake's (counted as in
:mod:`drivers.wire_io`, warned per kind through a WarnLimiter); a failed
receive is :meth:`InlineIO.error`, which WireStand treats as a trip.
"""
from __future__ import annotations

import logging
import os
import time

import can
import numpy as np
from numba import njit

from drivers.can_codec import CanCodec
from drivers.can_records import D_BAD, D_ERRNO, D_MARKED, D_READ, D_RECORDS, RecordIntake, drain_intake
from drivers.modbus_map import RegisterMap
from drivers.posix_calls import AVAILABLE as POSIX_CALLS
from drivers.wire_io import INTAKE_COUNTERS, FrameIntake, ThreadIO, _take_guarded

__all__ = ["InlineIO", "MB_REFRESH_S"]

log = logging.getLogger("drivers.wire_io")

#: the Modbus table is copied from the poller at most this often [s] (its registers change every 20 ms)
MB_REFRESH_S = 0.005
#: datagrams one drain reads at most (drivers.can_records.RecordIntake.drain, rig_unix's drain_records)
DRAIN_MAX = 64


@njit(cache=True, _nrt=False)
def copy_pair(src_a, src_b, dst_a, dst_b):
    """``dst_a[:] = src_a; dst_b[:] = src_b`` in one call (two np.copyto cost four times as much)."""
    for i in range(src_a.shape[0]):
        dst_a[i] = src_a[i]
        dst_b[i] = src_b[i]


@njit(cache=True, _nrt=False)
def _ages(now, stamps, pos, values_src, values, ages):
    for k in range(pos.shape[0]):
        values[k] = values_src[pos[k]]
        ages[k] = now - stamps[pos[k]]


@njit(cache=True, error_model="numpy", _nrt=False)
def read_tick(now, mb_due, fd, report, frames, sig_int, sig_real, lookup, accept, buf, rx_v, rx_t, last, counts,
              refused, status, detail, seq, tab_v, tab_t, mb_src, lo, hi, good_v, good_t, seen_t, mb_v, mb_t,
              fresh_bad, can_pos, mb_pos, mb_idx, values, ages):
    """A tick's whole read in one call: drain socket ``fd`` into the CAN table (``rx_v``/``rx_t``,
    :func:`drivers.can_records.drain_intake`), take the poller's Modbus table when ``mb_due``
    (:meth:`drivers.wire_io.RangeGuard.take_table`'s kernel), then the tick's table: ``values[can_pos[k]]``
    and its age from CAN signal ``k``, ``values[mb_idx[k]]`` from Modbus signal ``mb_pos[k]`` (ages
    ``now - stamp`` [s]).  Returns ``(records taken, Modbus result, largest finite age [s])``; the
    Modbus result is -2 when not due, -1 while the poller was writing (not taken), else the new bad
    samples (marked in ``fresh_bad``).  (What changes from tick to tick comes first: the caller binds
    the rest once, :meth:`InlineIO.bind_table`.)"""
    taken = drain_intake(fd, 64, report, frames, sig_int, sig_real, lookup, accept, buf, now, rx_v, rx_t, last,
                         counts, refused, status, detail)
    mb = -2
    if mb_due:
        mb = _take_guarded(seq, tab_v, tab_t, mb_src, lo, hi, good_v, good_t, seen_t, mb_v, mb_t, fresh_bad)
    worst = 0.0
    for k in range(can_pos.shape[0]):
        age = now - rx_t[k]
        values[can_pos[k]] = rx_v[k]
        ages[can_pos[k]] = age
        if age > worst and age < np.inf:
            worst = age
    for k in range(mb_idx.shape[0]):
        age = now - mb_t[mb_pos[k]]
        values[mb_idx[k]] = mb_v[mb_pos[k]]
        ages[mb_idx[k]] = age
        if age > worst and age < np.inf:
            worst = age
    return taken, mb, worst


class InlineIO(ThreadIO):
    """Frames drained in the caller's thread at every :meth:`snapshot`; Modbus as :class:`ThreadIO`.

    Args:
        codec: The DBC codec.
        frames: Frame name -> its signals (the STAND frames with a cycle time).
        signals: The table's signal order.
        bus: The open ``rig_unix`` bus (sends and receives; this node's own frames never come back).
        register_map: The Modbus map (transport included).
    """

    def __init__(self, codec: CanCodec, frames: dict[str, list[str]], signals: list[str], bus: can.BusABC,
                 register_map: RegisterMap) -> None:
        super().__init__(FrameIntake(codec, frames, signals), bus, register_map)
        self.records = RecordIntake(codec, frames, signals, log)
        #: the receive socket drained by one compiled call (drivers.posix_calls), or -1: drain_records
        self._rx_fd = bus.fileno() if POSIX_CALLS and hasattr(bus, "count_drained") else -1
        self._mb_next = 0.0
        self._mb_stamp = np.full(len(self._mb_names), -np.inf)
        self._mb_src = np.array([self.poller.table_names.index(n) for n in self._mb_names], dtype=np.int64)
        self.guard.take_table(*self.poller.table(), self._mb_src[:0], self._mb_v[:0], self._mb_stamp[:0])  # load it
        self._fresh_bad = np.zeros(len(self._mb_names), dtype=np.uint8)
        if self._rx_fd >= 0:                                  # load the tick's kernel now, not in a tick
            self.read_table((), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
        copy_pair(self._values, self._stamps, self._values.copy(), self._stamps.copy())   # load it now
        _ages(0.0, self._mb_stamp, np.zeros(0, dtype=np.int64), self._mb_v, np.zeros(0), np.zeros(0))

    def start(self) -> None:
        self.intake.reset()
        self._stop.clear()
        self.poller.start()

    def stop(self) -> None:
        self._stop.set()
        self.poller.stop()

    def drain(self) -> int:
        """Take every frame that has arrived, without waiting (at most :data:`DRAIN_MAX` datagrams);
        returns the datagrams read."""
        if self._error is not None:
            return 0
        try:
            if self._rx_fd < 0:
                n, read = self.bus.drain_records(self.records.buf)
                if n:
                    self.records.take(n, time.monotonic(), self._values, self._stamps, self._counts)
                return read
            self.records.drain(self._rx_fd, time.monotonic(), self._values, self._stamps, self._counts)
        except (can.CanError, OSError, ValueError) as exc:
            self._error = f"CAN receive failed: {exc}"
            log.error("CAN receive failed: %s", exc)
            return 0
        rep = self.records.report
        if rep[D_READ]:
            self.bus.count_drained(int(rep[D_RECORDS]), int(rep[D_BAD]))
        return int(rep[D_READ])

    def discard_queued(self) -> None:
        """Read everything that waited in the queue -- several drains when more than one takes -- and
        forget the rolling counters seen: the frames a full queue refused meanwhile are not "lost" on
        the wire, and the next frame is not a skip."""
        for _ in range(10_000):
            if self.drain() < DRAIN_MAX or self._error is not None:
                break
        self.forget_counters()

    def forget_counters(self) -> None:
        """Forget the rolling counters seen (after frames that waited unread in the queue)."""
        self.records.last[:] = -1

    def snapshot(self, values: np.ndarray, stamps: np.ndarray) -> None:
        """Take what has arrived (no waiting), then copy the table out."""
        self.drain()
        copy_pair(self._values, self._stamps, values, stamps)

    def mb_latest_into(self, names: tuple[str, ...], values: np.ndarray, ages: np.ndarray) -> None:
        now = time.monotonic()
        if now >= self._mb_next:                # the poller's table, without its lock (a kernel holds the GIL)
            seq, tv, tt = self.poller.table()
            if self.guard.take_table(seq, tv, tt, self._mb_src, self._mb_v, self._mb_stamp):
                self._mb_next = now + MB_REFRESH_S  # (not taken while the poller writes it: the next tick)
        pos = self._mb_pos_cache.get(names)
        if pos is None:
            pos = np.array([self._mb_pos[n] for n in names], dtype=np.int64)
            self._mb_pos_cache[names] = pos
        _ages(now, self._mb_stamp, pos, self._mb_v, values, ages)

    def bind_table(self, names: tuple[str, ...], can_pos: np.ndarray, mb_idx: np.ndarray, values: np.ndarray,
                   ages: np.ndarray) -> None:
        """Where :meth:`read_bound` puts what it reads: CAN signal ``k`` (the intake's order) into
        ``values[can_pos[k]]``, the Modbus signals ``names`` into ``values[mb_idx]``, their ages [s]
        into ``ages``.  The kernel's arrays are gathered here once, not in every tick."""
        pos = np.array([self._mb_pos[n] for n in names], dtype=np.int64)
        r, g, p = self.records, self.guard, self.records.plan
        seq, tv, tt = self.poller.table()
        self._bound = (r.report, p.frames, p.sig_int, p.sig_real, p.lookup, r.accept, r.buf, self._values,
                       self._stamps, r.last, self._counts, r.refused, r.status, r.detail, seq, tv, tt, self._mb_src,
                       g.lo, g.hi, g._good_v, g._good_t, g._seen_t, self._mb_v, self._mb_stamp, self._fresh_bad,
                       can_pos, pos, mb_idx, values, ages)

    def read_bound(self) -> float:
        """The tick's read in one kernel call (:func:`read_tick`) into the table of :meth:`bind_table`;
        returns the largest finite age [s].  Only with the compiled socket calls (:attr:`compiled`);
        a failed receive is :meth:`error`."""
        now = time.monotonic()
        taken, mb, worst = read_tick(now, now >= self._mb_next, self._rx_fd if self._error is None else -1,
                                     *self._bound)
        rep = self.records.report
        if rep[D_READ]:
            self.bus.count_drained(int(rep[D_RECORDS]), int(rep[D_BAD]))
        if rep[D_ERRNO] or rep[D_MARKED]:       # (a receive can fail before it read anything)
            self._settle_drain(now)
        if mb >= 0:
            self._mb_next = now + MB_REFRESH_S  # (not taken while the poller writes it: the next tick)
            if mb > 0:
                self.guard.report_fresh_bad(self._fresh_bad, self.poller.table_v, self._mb_src)
        return worst

    def read_table(self, names: tuple[str, ...], can_pos: np.ndarray, mb_idx: np.ndarray, values: np.ndarray,
                   ages: np.ndarray) -> float:
        """:meth:`bind_table` then :meth:`read_bound`: one read into that table."""
        self.bind_table(names, can_pos, mb_idx, values, ages)
        return self.read_bound()

    def _settle_drain(self, now: float) -> None:
        """After :func:`read_tick`: a failed receive becomes :meth:`error`; marked records are explained."""
        rep = self.records.report
        if rep[D_ERRNO]:
            exc = OSError(int(rep[D_ERRNO]), os.strerror(int(rep[D_ERRNO])))
            self._error = f"CAN receive failed: {exc}"
            log.error("CAN receive failed: %s", exc)
            return
        for r in np.flatnonzero(self.records.status[:rep[D_RECORDS]] >= 0):
            self.records._explain(int(r), now)

    @property
    def compiled(self) -> bool:
        """Whether :meth:`read_table` can run (the socket is drained by the compiled calls)."""
        return self._rx_fd >= 0

    def counts(self) -> dict[str, int]:
        self.drain()
        return {k: int(v) for k, v in zip(INTAKE_COUNTERS, self._counts)}
