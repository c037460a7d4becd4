"""A wire stand's tick inside a compiled run of ticks (:mod:`rig.run_compiled`): its arrays, its kernels.

:class:`drivers.wire_stand.WireStand` on ``rig_unix`` with the inline, compiled receive side
(:class:`drivers.wire_inline.InlineIO`) does a tick's read and write in two kernel calls from
Python.  A compiled run of ticks makes the same calls from inside one kernel, so they are
gathered here: :func:`wire_read` and :func:`wire_write` do in a kernel exactly what
``WireStand._read`` (compiled branch) and ``WireStand._write_compiled`` do, counting into arrays
what those count into Python objects, and :class:`CompiledWire` hands the arrays over before a
run of ticks (:meth:`CompiledWire.begin`) and does afterwards what needs the interpreter
(:meth:`CompiledWire.end`): the bus's and the stand's counters, the warnings about marked
frames and bad Modbus samples, the Modbus writes, a peer that did not take a frame, a failed
receive or a command outside its DBC range (a trip, as in the Python tick).

Between two runs the peers of the channel are looked up again (``UnixDatagramBus.peer_fds``), so
a new peer is seen within one run of ticks (at most 0.5 s) instead of 50 ms.
"""
from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import can
import numpy as np
from numba import njit

from drivers.can_plan import PACK_OK
from drivers.can_records import D_BAD, D_ERRNO, D_MARKED, D_READ, D_RECORDS, RECORD_SIZE, pack_send
from drivers.wire_inline import MB_REFRESH_S, read_tick

if TYPE_CHECKING:
    from drivers.wire_stand import WireStand

__all__ = ["CompiledWire", "wire_read", "wire_write"]

#: ``acc`` (int64): records and bad datagrams drained, frames sent to every peer, heartbeats, frames
#: sent, frames of the last tick
A_RECORDS, A_BAD, A_SENT, A_HEARTBEATS, A_FRAMES, A_LAST_N = range(6)
N_ACC = 6
#: ``facc`` (float64): the largest finite age [s], when the Modbus table is next taken [s, monotonic]
F_WORST, F_MB_NEXT = range(2)
N_FACC = 2
#: ``hb`` (float64): heartbeat on, next due [s of run time; NaN: now], period [s], count
H_ON, H_NEXT, H_PERIOD, H_COUNT = range(4)

#: :func:`wire_read`'s and :func:`wire_write`'s results (bits; 0: nothing for the interpreter)
W_MARKED = 1        # frames to explain (lost or repeated counters, out of range ...)
W_FRESH_BAD = 2     # new bad Modbus samples to report
W_READ_ERROR = 4    # the receive failed: a trip
W_MB_WRITE = 8      # a Modbus command changed: to be written
W_SEND_FAILED = 16  # a peer did not take the tick's frames (full queue, or gone)
W_RANGE = 32        # a command outside its DBC range: a trip, nothing sent


@njit(cache=True, error_model="numpy")
def wire_read(now, rd, acc, facc):
    """``WireStand._read`` (compiled branch): one :func:`drivers.wire_inline.read_tick` at monotonic
    time ``now`` [s]; ``rd`` is ``(fd, InlineIO._bound)``.  Returns ``W_*`` bits."""
    fd, bound = rd
    taken, mb, worst = read_tick(now, now >= facc[F_MB_NEXT], fd, *bound)
    rep = bound[0]
    out = 0
    acc[A_RECORDS] += rep[D_RECORDS]
    acc[A_BAD] += rep[D_BAD]
    if rep[D_ERRNO]:
        return W_READ_ERROR
    if rep[D_MARKED]:
        out |= W_MARKED
    if mb >= 0:
        facc[F_MB_NEXT] = now + MB_REFRESH_S
        if mb > 0:
            out |= W_FRESH_BAD
    if worst > facc[F_WORST]:
        facc[F_WORST] = worst
    return out


@njit(cache=True, error_model="numpy")
def wire_write(t, stamp, out, wr, hb, acc):
    """``WireStand._write_compiled`` for the tick of run time ``t`` [s] with the commands ``out``
    (the loop's order): the commands into the pack vector, the heartbeat when due, one datagram to
    every peer (time stamp ``stamp`` [s, epoch]), the rolling counters on.  Returns ``W_*`` bits."""
    (frames, sig_int, sig_real, ks, vec, counters, buf, codes, fds, errors, tx_from, tx_slot, hb_slot,
     mb_from, mb_last, mb_pend) = wr
    res = 0
    for s in range(tx_from.shape[0]):
        vec[tx_slot[s]] = out[tx_from[s]]
    for j in range(mb_from.shape[0]):
        v = out[mb_from[j]]
        if v != mb_last[j]:                 # NaN: never written
            mb_last[j] = v
            mb_pend[j] = 1
            res |= W_MB_WRITE
    n = 1
    if hb[H_ON] != 0.0 and (math.isnan(hb[H_NEXT]) or t >= hb[H_NEXT] - 1e-9):
        hb[H_COUNT] = (hb[H_COUNT] + 1.0) % 256.0
        vec[hb_slot] = hb[H_COUNT]
        acc[A_HEARTBEATS] += 1
        n = 2
        nxt = t + hb[H_PERIOD] if math.isnan(hb[H_NEXT]) else hb[H_NEXT] + hb[H_PERIOD]
        hb[H_NEXT] = nxt if nxt > t else t + hb[H_PERIOD]       # after a stall: no burst
    acc[A_LAST_N] = n
    size = pack_send(frames, sig_int, sig_real, ks[:n], vec, counters[:n], stamp, buf, codes[:n], fds, errors)
    if size == n * RECORD_SIZE:
        acc[A_SENT] += n
    elif size < 0:
        res |= W_SEND_FAILED
    else:
        return res | W_RANGE
    for i in range(n):
        counters[i] += 1
    acc[A_FRAMES] += n
    return res


class CompiledWire:
    """The arrays of one :class:`drivers.wire_stand.WireStand` for :func:`wire_read` and :func:`wire_write`.

    Args:
        stand: A configured wire stand on ``rig_unix`` whose read is compiled (``io="inline"``).
        commands: The loop's command names, in the order of its command vector.
    """

    def __init__(self, stand: "WireStand", commands: tuple[str, ...]) -> None:
        self.stand = stand
        idx = {n: i for i, n in enumerate(commands)}
        slots = [(idx[n], i) for n, i in stand._tx_slots if n in idx]
        self._tx_from = np.array([a for a, _ in slots], dtype=np.int64)
        self._tx_slot = np.array([b for _, b in slots], dtype=np.int64)
        self.mb_names = tuple(n for n in stand._mb_commands if n in idx)
        self._mb_from = np.array([idx[n] for n in self.mb_names], dtype=np.int64)
        self._mb_last = np.full(len(self.mb_names), math.nan)
        self._mb_pend = np.zeros(len(self.mb_names), dtype=np.uint8)
        self.hb = np.zeros(4)
        self.acc = np.zeros(N_ACC, dtype=np.int64)
        self.facc = np.zeros(N_FACC)
        self._fds = np.zeros(0, dtype=np.int64)

    @property
    def measurements(self):
        """The stand's measurements object (its table is what :func:`wire_read` fills)."""
        return self.stand._measurements

    def begin(self) -> tuple[tuple, tuple]:
        """Before a run of ticks: ``(rd, wr)`` for the kernels, the stand's state in the arrays.

        Raises:
            DriverError: The receive side failed (a trip, as the Python tick's read does).
        """
        s = self.stand
        io = s._io
        if io is None or io._error is not None:
            s._trip(io._error if io is not None else "the receive side is closed")
        fds = s._bus.peer_fds()
        if fds.shape[0] > s._tx_errors.shape[0]:
            s._tx_errors = np.zeros(fds.shape[0], dtype=np.int64)
        self._fds = fds
        self.hb[:] = (1.0 if s._hb_on else 0.0, math.nan if s._hb_next is None else s._hb_next, s._hb_period,
                      s._hb_count)
        for j, name in enumerate(self.mb_names):
            self._mb_last[j] = s._mb_last.get(name, math.nan)
        self.acc[:] = 0
        self.facc[F_WORST], self.facc[F_MB_NEXT] = s._worst_age, io._mb_next
        plan = s._tx_plan
        rd = (io._rx_fd, io._bound)
        wr = (plan.frames, plan.sig_int, plan.sig_real, s._tx_ks, s._tx_vec, s._tx_counters, s._tx_buf,
              s._tx_codes, fds, s._tx_errors, self._tx_from, self._tx_slot, s._tx_hb_slot, self._mb_from,
              self._mb_last, self._mb_pend)
        return rd, wr

    def end(self, bits: int) -> None:
        """After a run of ticks that reported the ``W_*`` bits: the counters into the bus and the stand,
        then what needs the interpreter.

        Raises:
            DriverError: A failed receive or send, or a command outside its DBC range (the stand trips).
        """
        s, a = self.stand, self.acc
        io, bus = s._io, s._bus
        now = time.monotonic()
        if a[A_RECORDS] or a[A_BAD]:
            bus.count_drained(int(a[A_RECORDS]), int(a[A_BAD]))
        if a[A_SENT]:
            bus.count_sent(int(a[A_SENT]), self._fds.shape[0])
        s._n["heartbeats_sent"] += int(a[A_HEARTBEATS])
        s._n["frames_sent"] += int(a[A_FRAMES])
        s._hb_count = int(self.hb[H_COUNT])
        s._hb_next = None if math.isnan(self.hb[H_NEXT]) else float(self.hb[H_NEXT])
        s._worst_age = float(self.facc[F_WORST])
        io._mb_next = float(self.facc[F_MB_NEXT])
        if bits & (W_MARKED | W_READ_ERROR):
            io._settle_drain(now)               # explains the marked frames; a failed receive -> io._error
        if bits & W_READ_ERROR:
            s._trip(io._error or "CAN receive failed")
        if bits & W_FRESH_BAD:
            io.guard.report_fresh_bad(io._fresh_bad, io.poller.table_v, io._mb_src)
        try:
            if bits & W_MB_WRITE:
                for j in np.flatnonzero(self._mb_pend):
                    name, v = self.mb_names[j], float(self._mb_last[j])
                    io.mb_write(name, v)
                    s._mb_last[name] = v
                self._mb_pend[:] = 0
            if bits & W_SEND_FAILED:
                n = int(a[A_LAST_N])
                bus.settle_sent(s._tx_buf[:n * RECORD_SIZE], n, self._fds, s._tx_errors, timeout=0.0)
            if bits & W_RANGE:
                n = int(a[A_LAST_N])
                plan = s._tx_plan
                j = int(next(c for c in s._tx_codes[:n] if c != PACK_OK))
                name = plan.signal_names[j] if j >= 0 else "?"
                raise ValueError(f"{name} = {s._tx_vec[plan.index[name]]:g} is outside its DBC range" if j >= 0
                                 else "frame buffer too short")
        except (can.CanError, OSError, ValueError, KeyError, AttributeError) as exc:
            s._trip(f"write failed: {exc}", exc)
