"""The wire path compiled end to end on ``rig_unix``: vectors <-> the transport's 84-byte frame records.

:mod:`drivers.can_plan` packs and unpacks a frame's data bytes.  This module
adds the record around them (:data:`drivers.can_unix.FRAME`: version, flags,
reserved, arbitration id, send stamp, data length, 64 data bytes) so that a
node's frames of one tick go from its float64 vector into one datagram, and a
drained batch of datagrams (:meth:`drivers.can_unix.UnixDatagramBus.drain_records`)
goes straight into a latest-value table, with no ``can.Message``, dict or
cantools call on the way (FIELD_NOTES: 3-8 µs per frame in cantools, about
0.1 µs here).

* :func:`pack_records` -- the frames ``ks`` of one tick, each with its rolling
  counter, into consecutive records of one buffer (the caller sends it with
  ``send_records``).
* :func:`intake_records` -- what :meth:`drivers.wire_io.FrameIntake.take` does
  for one frame, for every record of a batch: unknown ids, frames not ours
  (``accept[k] == 0``), remote/error frames and wrong lengths are dropped and
  counted; a repeated rolling counter is stale (not taken), a skipped one is
  counted and taken; a value NaN or more than half a bit outside the DBC
  range is not taken (its stamp stays, so its age grows).  Counters are the
  indices of :data:`drivers.wire_io.INTAKE_COUNTERS`; the warnings are the
  caller's, from the counters' growth (:class:`drivers.wire_io.WarnLimiter`).

A test holds both to ``CanCodec`` / ``FrameIntake`` frame by frame
(tests/unit/drivers/test_can_records.py).
"""
from __future__ import annotations

import os

import numpy as np
from numba import njit

from drivers.can_plan import (F_CNT_LENGTH, F_EXTENDED, F_FIRST, F_COUNT, F_ID, F_LENGTH, F_MODULUS, PACK_OK,
                              S_INDEX, WRONG_LENGTH, _counter, _f64_bits, find_frame, pack_frame, unpack_frame)
from drivers.can_unix import FRAME, MAX_BATCH
from drivers.posix_calls import EAGAIN, errno, recv_nowait, send_nowait

__all__ = ["pack_records", "pack_send", "intake_records", "recv_datagrams", "RECORD_SIZE"]

RECORD_SIZE = FRAME.size            #: bytes per record (84)
_DATA = 20                          #: offset of the data bytes in a record
_VERSION = 1
_F_EXT, _F_RTR, _F_ERR = 0x01, 0x02, 0x04
#: INTAKE_COUNTERS of drivers.wire_io, in that order
(_RECEIVED, _IGNORED, _DECODE, _REPEATED, _SKIPPED, _UNKNOWN, _LENGTH, _RANGE) = range(8)
#: recv_datagrams' report: bytes kept, datagrams read, datagrams refused, records kept, errno (0: drained);
#: drain_intake's: also the records marked in ``status`` (something to explain)
(D_BYTES, D_READ, D_BAD, D_RECORDS, D_ERRNO, D_MARKED) = range(6)
_EINTR = 4


@njit(cache=True, error_model="numpy", _nrt=False)
def _put_u32(buf, off, v):
    for b in range(4):
        buf[off + b] = (v >> (8 * b)) & 0xFF


@njit(cache=True, error_model="numpy", _nrt=False)
def _get_u32(buf, off):
    v = 0
    for b in range(4):
        v |= np.int64(buf[off + b]) << (8 * b)
    return v


@njit(cache=True, error_model="numpy", _nrt=False)
def pack_records(frames, sig_int, sig_real, ks, cmd_si, counters, stamp, out, codes):
    """Frames ``ks[m]`` of ``cmd_si`` [SI] with ``counters[m]`` as records back to back in ``out`` (uint8).

    ``stamp`` is the send time [s, ``time.time()``], the record's little-endian float64.  ``codes[m]``
    is :func:`drivers.can_plan.pack_frame`'s result; a frame that does not pack takes no record.
    Returns the bytes written.
    """
    stamp_bits = _f64_bits(np.float64(stamp))
    off = 0
    for m in range(ks.shape[0]):
        k = ks[m]
        if off + RECORD_SIZE > out.shape[0]:
            codes[m] = -2
            continue
        code = pack_frame(frames, sig_int, sig_real, k, cmd_si, counters[m], out, off + _DATA)
        codes[m] = code
        if code != PACK_OK:
            continue
        for b in range(frames[k, F_LENGTH], 64):
            out[off + _DATA + b] = 0
        out[off] = _VERSION
        out[off + 1] = _F_EXT if frames[k, F_EXTENDED] else 0
        out[off + 2] = 0
        out[off + 3] = 0
        _put_u32(out, off + 4, frames[k, F_ID])
        for b in range(8):
            out[off + 8 + b] = (stamp_bits >> (8 * b)) & 0xFF
        out[off + 16] = frames[k, F_LENGTH]
        out[off + 17] = 0
        out[off + 18] = 0
        out[off + 19] = 0
        off += RECORD_SIZE
    return off


@njit(cache=True, error_model="numpy", _nrt=False)
def pack_send(frames, sig_int, sig_real, ks, cmd_si, counters, stamp, out, codes, fds, errors):
    """:func:`pack_records`, then the records as one datagram to each socket of ``fds`` (int64) without
    waiting: ``errors[i]`` is 0 where it went, else the error number (``EAGAIN``: the peer's queue is
    full; the caller finishes those, :meth:`drivers.can_unix.UnixDatagramBus.settle_sent`).  Nothing
    is sent unless every frame packed.  Returns the bytes packed (fewer than ``len(ks)`` records: a
    frame did not pack, see ``codes``), or minus the number of peers the datagram did not reach."""
    size = pack_records(frames, sig_int, sig_real, ks, cmd_si, counters, stamp, out, codes)
    if size != ks.shape[0] * RECORD_SIZE:
        return size
    base = out.ctypes.data
    failed = 0
    for i in range(fds.shape[0]):
        errors[i] = 0
        while send_nowait(fds[i], base, size) < 0:
            e = errno()
            if e != _EINTR:
                errors[i] = e
                failed += 1
                break
    return -failed if failed else size


@njit(cache=True, error_model="numpy", _nrt=False)
def recv_datagrams(fd, buf, max_datagrams, report):
    """:meth:`drivers.can_unix.UnixDatagramBus.drain_records`, compiled: every queued datagram of
    socket ``fd`` into ``buf`` (uint8) without waiting.

    The same rules: at most ``max_datagrams``, stop when ``buf`` has no room for a full batch, a
    datagram that is not a whole number of version-1 records is refused (counted, not kept).  Fills
    ``report`` (int64, indices ``D_*``); ``report[D_ERRNO]`` is 0 when the queue was drained, else
    the system's error number (the caller raises).
    """
    room = RECORD_SIZE * MAX_BATCH
    base = buf.ctypes.data
    off = read = bad = records = err = 0
    while read < max_datagrams and buf.shape[0] - off >= room:
        k = recv_nowait(fd, base + off, room)
        if k < 0:
            e = errno()
            if e == _EINTR:
                continue
            if e != EAGAIN:
                err = e
            break
        read += 1
        n, rest = k // RECORD_SIZE, k % RECORD_SIZE
        if rest or n == 0 or buf[off] != _VERSION:
            bad += 1
            continue
        records += n
        off += k
    report[D_BYTES], report[D_READ], report[D_BAD], report[D_RECORDS], report[D_ERRNO] = off, read, bad, records, err
    return off


@njit(cache=True, error_model="numpy", _nrt=False)
def drain_intake(fd, max_datagrams, report, frames, sig_int, sig_real, lookup, accept, buf, now, values, stamps,
                 last_counter, counts, refused, status, detail):
    """:func:`recv_datagrams` then :func:`intake_records` in one call; returns the records taken."""
    nbytes = recv_datagrams(fd, buf, max_datagrams, report)
    report[D_MARKED] = 0
    if nbytes == 0:
        return 0
    taken = intake_records(frames, sig_int, sig_real, lookup, accept, buf, nbytes, now, values, stamps,
                           last_counter, counts, refused, status, detail)
    for r in range(report[D_RECORDS]):
        if status[r] >= 0:
            report[D_MARKED] += 1
    return taken


@njit(cache=True, error_model="numpy", _nrt=False)
def intake_records(frames, sig_int, sig_real, lookup, accept, buf, nbytes, now, values, stamps, last_counter,
                   counts, refused, status, detail):
    """Take every record of ``buf[:nbytes]`` into ``values``/``stamps`` (stamped ``now`` [s]).

    ``accept[k]`` (uint8) marks the frames this node reads; ``last_counter[k]`` (int64, -1 = none seen)
    is the rolling-counter state per frame; ``counts`` (int64) the INTAKE_COUNTERS; ``refused`` (uint8,
    one per signal row) scratch.  Per record ``r``: ``status[r]`` the counter index of what was wrong
    with it (-1: nothing), ``detail[r]`` the previous rolling counter (``counter_skipped``,
    ``counter_repeated``) or the first refused signal row (``out_of_range``).  Returns the number of
    records taken (counter repeats excluded).
    """
    taken = 0
    r = 0
    for off in range(0, nbytes - RECORD_SIZE + 1, RECORD_SIZE):
        status[r] = -1
        flags = buf[off + 1]
        k = find_frame(lookup, _get_u32(buf, off + 4), (flags & _F_EXT) != 0)
        dlc = np.int64(buf[off + 16])
        if k < 0:
            counts[_DECODE] += 1
            counts[_UNKNOWN] += 1
            status[r] = _UNKNOWN
        elif accept[k] == 0:
            counts[_IGNORED] += 1
        elif flags & (_F_RTR | _F_ERR):
            counts[_DECODE] += 1
            status[r] = _DECODE
        elif dlc != frames[k, F_LENGTH]:
            counts[_DECODE] += 1
            counts[_LENGTH] += 1
            status[r] = _LENGTH
        else:
            taken += _take(frames, sig_int, sig_real, k, buf, off + _DATA, dlc, now, values, stamps,
                           last_counter, counts, refused, status, detail, r)
        r += 1
    return taken


@njit(cache=True, error_model="numpy", _nrt=False)
def _take(frames, sig_int, sig_real, k, buf, off, dlc, now, values, stamps, last_counter, counts, refused,
          status, detail, r):
    """One frame of the right length: counter check, then the signals (FrameIntake.take's order)."""
    counts[_RECEIVED] += 1
    if frames[k, F_CNT_LENGTH] > 0:
        counter = _counter(frames, k, buf, off)     # first: a repeated frame is not taken at all
        last = last_counter[k]
        last_counter[k] = counter
        if last >= 0 and counter == last:
            counts[_REPEATED] += 1
            status[r], detail[r] = _REPEATED, last
            return 0
        if last >= 0 and counter != (last + 1) % frames[k, F_MODULUS]:
            counts[_SKIPPED] += 1
            status[r], detail[r] = _SKIPPED, last
    first = frames[k, F_FIRST]
    if unpack_frame(frames, sig_int, sig_real, k, buf, off, dlc, values, refused) == WRONG_LENGTH:
        return 0
    for j in range(first, first + frames[k, F_COUNT]):
        if refused[j]:
            counts[_RANGE] += 1
            if status[r] < 0:
                status[r], detail[r] = _RANGE, j
        else:
            i = sig_int[j, S_INDEX]
            if i >= 0:
                stamps[i] = now
    return 1


class RecordIntake:
    """The receive side of a ``rig_unix`` node: drained records -> latest-value table, compiled.

    Judges like :class:`drivers.wire_io.FrameIntake` (same counters, same warning texts through a
    :class:`drivers.wire_io.WarnLimiter`); the texts are written in Python only for the records the
    kernel marked, so a clean batch costs one kernel call.  Lost or repeated frames are reported per
    kind, not per frame (one line when several frames' counters jump together after a stall).
    Built (kernel loaded) at set-up.

    Args:
        codec: The DBC codec.
        frames: Frame name -> its signals: the frames this node reads.
        signals: The table's signal order (every signal of ``frames``).
        logger: Where the warnings go.
    """

    def __init__(self, codec, frames: dict[str, list[str]], signals: list[str], logger) -> None:
        from drivers.can_plan import CanPlan
        from drivers.wire_io import INTAKE_COUNTERS, WarnLimiter

        self.codec = codec
        self.plan = plan = CanPlan(codec, tuple(signals))
        self.accept = np.zeros(len(plan.frame_names), dtype=np.uint8)
        for name in frames:
            self.accept[plan.frame(name)] = 1
        self.last = np.full(len(plan.frame_names), -1, dtype=np.int64)
        self.refused = np.zeros(max(1, len(plan.signal_names)), dtype=np.uint8)
        self.buf = np.zeros(RECORD_SIZE * MAX_BATCH * 64, dtype=np.uint8)
        self.status = np.full(MAX_BATCH * 64, -1, dtype=np.int64)
        self.detail = np.zeros(MAX_BATCH * 64, dtype=np.int64)
        self.kinds = INTAKE_COUNTERS
        self.warn = WarnLimiter(logger)
        self.report = np.zeros(6, dtype=np.int64)
        n = len(signals)
        self.take(0, 0.0, np.zeros(n), np.zeros(n), np.zeros(len(INTAKE_COUNTERS), dtype=np.int64))
        recv_datagrams(-1, self.buf, 0, self.report)            # load both kernels now
        drain_intake(-1, 0, self.report, plan.frames, plan.sig_int, plan.sig_real, plan.lookup, self.accept,
                     self.buf, 0.0, np.zeros(n), np.zeros(n), self.last, np.zeros(len(INTAKE_COUNTERS), np.int64),
                     self.refused, self.status, self.detail)

    def take(self, nbytes: int, now: float, values: np.ndarray, stamps: np.ndarray, counts: np.ndarray) -> int:
        """Take ``self.buf[:nbytes]`` (filled by ``drain_records``); returns the records taken."""
        p = self.plan
        taken = intake_records(p.frames, p.sig_int, p.sig_real, p.lookup, self.accept, self.buf, nbytes, now,
                               values, stamps, self.last, counts, self.refused, self.status, self.detail)
        bad = np.flatnonzero(self.status[:nbytes // RECORD_SIZE] >= 0)
        for r in bad:
            self._explain(int(r), now)
        return taken

    def drain(self, fd: int, now: float, values: np.ndarray, stamps: np.ndarray, counts: np.ndarray) -> int:
        """Drain socket ``fd`` (a ``rig_unix`` bus's :meth:`fileno`) and take what came, in one kernel call;
        :attr:`report` tells what was read (indices ``D_*``).  Returns the records taken.

        Raises:
            OSError: The socket failed (not: nothing queued).
        """
        p = self.plan
        taken = drain_intake(fd, 64, self.report, p.frames, p.sig_int, p.sig_real, p.lookup, self.accept, self.buf,
                             now, values, stamps, self.last, counts, self.refused, self.status, self.detail)
        rep = self.report
        if rep[D_ERRNO]:
            raise OSError(int(rep[D_ERRNO]), os.strerror(int(rep[D_ERRNO])))
        if rep[D_MARKED]:
            bad = np.flatnonzero(self.status[:rep[D_RECORDS]] >= 0)
            for r in bad:
                self._explain(int(r), now)
        return taken

    def _explain(self, r: int, now: float) -> None:
        """FrameIntake's warning for record ``r``."""
        import can

        from drivers.can_codec import DecodeError

        rec = self.buf[r * RECORD_SIZE:(r + 1) * RECORD_SIZE]
        ident, flags, dlc = int(_get_u32(rec, 4)), int(rec[1]), int(rec[16])
        msg = can.Message(arbitration_id=ident, is_extended_id=bool(flags & _F_EXT),
                          is_remote_frame=bool(flags & _F_RTR), is_error_frame=bool(flags & _F_ERR), dlc=dlc,
                          data=None if flags & _F_RTR else rec[_DATA:_DATA + dlc].tobytes())
        kind, detail = self.kinds[int(self.status[r])], int(self.detail[r])
        if kind == "unknown_id":
            width = "29-bit" if msg.is_extended_id else "11-bit"
            self.warn.warn(kind, f"{ident:X}", f"{width} id 0x{ident:X} is not in {self.codec.path.name}: dropped", now)
            return
        try:
            name, decoded, counter = self.codec.decode(msg)
        except DecodeError as exc:
            name = self.plan.frame_names[find_frame(self.plan.lookup, ident, msg.is_extended_id)]
            self.warn.warn("wrong_length" if kind == "wrong_length" else "decode_error", name, f"{exc}: dropped", now)
            return
        if kind == "counter_repeated":
            self.warn.warn(kind, kind, f"{name}: rolling counter {counter} repeated (stale frame): not taken", now)
        elif kind == "counter_skipped":
            self.warn.warn(kind, kind, f"{name}: rolling counter {detail} -> {counter} (frames lost): taken", now)
        else:
            from drivers.can_plan import R_ACC_HI_SI, R_ACC_LO_SI

            sig = self.plan.signal_names[detail]
            lo, hi = self.plan.sig_real[detail, R_ACC_LO_SI], self.plan.sig_real[detail, R_ACC_HI_SI]
            self.warn.warn(kind, sig, f"{name}: {sig} = {decoded[sig]:.6g} is outside the DBC range "
                                      f"[{lo:.6g}, {hi:.6g}]: not taken, its age grows", now)
