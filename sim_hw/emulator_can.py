"""The emulator's CAN side: publishing the STAND frames and handling the frames it receives.

A mixin of :class:`sim_hw.emulator.Emulator` (split out to keep the module
readable); it uses the emulator's codec, bus, counters and fault switches.
Publishing and reception both run in the emulator's loop (:meth:`CanSide._drain_rx`).

Received frames, like the stand's I/O controller would judge them (each kind
counted in the emulator's counters, logged at WARNING the first time per
kind and frame, then at most one summary line per kind every 10 s through
:class:`drivers.wire_io.WarnLimiter`):

* an id not in the DBC: dropped, ``can_rx_unknown_id``;
* a known id with a length other than the DBC's: dropped, ``can_rx_wrong_length``;
* a remote or error frame, undecodable data: dropped, ``can_rx_bad_frame``
  (all three also in ``can_rx_decode_errors``);
* a rolling counter equal to the previous one: ``can_rx_counter_repeated``;
  a repeated ``RIG_Command`` is stale and not applied, a repeated
  ``RIG_Heartbeat`` does not feed the watchdog (``heartbeats_stale``);
* a rolling counter other than previous + 1: ``can_rx_counter_skipped``,
  the frame is taken;
* a decoded value that is NaN or more than half a bit outside the DBC's
  ``[min|max]``: the whole frame is refused, ``can_rx_out_of_range`` — a
  command frame is one order from one owner, half of it is not applied; the
  previous command stays in force (and a refused heartbeat frame does not
  feed the watchdog);
* a frame of another STAND node: ``can_rx_ignored``.

A ``TEST_Echo`` frame is answered at once with ``STAND_Echo`` carrying its token (``echoes``), from
wherever the loop takes it: the loop waits for its next tick on the receive socket
(:meth:`CanSide._wait_tick`), so a frame that arrives between ticks is read when it arrives -- a
command is applied then, an echo answered then -- not at the next tick.
"""
from __future__ import annotations

import logging
import select
import time

import can
import numpy as np
from numba import njit

from drivers.can_codec import DecodeError
from drivers.can_plan import F_EXTENDED, F_ID, F_LENGTH, NO_COUNTER, PACK_OK, CanPlan, decode_frame
from drivers.can_records import D_BAD, D_ERRNO, D_RECORDS, RECORD_SIZE, pack_records, pack_send, recv_datagrams
from drivers.can_unix import MAX_BATCH
from drivers.posix_calls import AVAILABLE as POSIX_CALLS
from drivers.wire_io import WarnLimiter

log = logging.getLogger("sim_hw.emulator")

#: the test harness's echo request and the emulator's answer (optional in a DBC: see _echo_setup)
ECHO_REQUEST, ECHO_ANSWER = "TEST_Echo", "STAND_Echo"


@njit(cache=True, _nrt=False)
def _all_within(x, lo, hi):
    """Whether ``lo <= x <= hi`` everywhere (False for a NaN)."""
    for i in range(x.shape[0]):
        if not lo[i] <= x[i] <= hi[i]:
            return False
    return True


class CanSide:
    """STAND frames out at their DBC cycle times; RIG_Command, RIG_Heartbeat, TEST_FaultInjection in."""

    def _tx_setup(self) -> None:
        """The compiled plan of the frames this node sends (called once, after ``self._tx`` is known)."""
        names = tuple(sig for _name, _p, sigs in self._tx for sig, _lo, _hi in sigs)
        self._tx_plan = CanPlan(self.codec, names)
        self._tx_names = names
        self._tx_k = {name: self._tx_plan.frame(name) for name, _p, _s in self._tx}
        self._tx_vec = np.zeros(len(names))
        self._tx_lo = np.array([lo for _n, _p, sigs in self._tx for _s, lo, _h in sigs])
        self._tx_hi = np.array([hi for _n, _p, sigs in self._tx for _s, _l, hi in sigs])
        self._tx_ks = np.zeros(len(self._tx), dtype=np.int64)
        self._tx_counters = np.zeros(len(self._tx), dtype=np.int64)
        self._tx_codes = np.zeros(len(self._tx), dtype=np.int64)
        self._tx_buf = np.zeros(RECORD_SIZE * len(self._tx), dtype=np.uint8)
        self._tx_records = hasattr(self.bus, "send_records")
        self._tx_fds = POSIX_CALLS and hasattr(self.bus, "peer_fds") and hasattr(self.bus, "count_sent")
        self._tx_errors = np.zeros(4, dtype=np.int64)
        p = self._tx_plan                       # load the kernel now: its first call costs 0.1-0.3 s
        pack_records(p.frames, p.sig_int, p.sig_real, self._tx_ks[:0], self._tx_vec, self._tx_counters[:0], 0.0,
                     self._tx_buf, self._tx_codes[:0])
        _all_within(self._tx_vec, self._tx_lo, self._tx_hi)
        if POSIX_CALLS:
            pack_send(p.frames, p.sig_int, p.sig_real, self._tx_ks[:0], self._tx_vec, self._tx_counters[:0], 0.0,
                      self._tx_buf, self._tx_codes[:0], np.zeros(0, dtype=np.int64), self._tx_errors)
        self._tx_modulus = {name: self.codec.counter_modulus(name) for name, _p, _s in self._tx}
        self._tx_slice, start = {}, 0
        for name, _p, sigs in self._tx:
            self._tx_slice[name] = (start, start + len(sigs))
            start += len(sigs)
        self._echo_setup()

    def _echo_setup(self) -> None:
        """The echo answer's plan, when the DBC has the request and the answer (``TEST_Echo`` in,
        ``STAND_Echo`` out, one token each); without them a ``TEST_Echo`` is not expected."""
        names = self.codec.frame_names()
        self._echo = None
        if ECHO_REQUEST not in names or ECHO_ANSWER not in names:
            return
        layout = tuple(self.codec.frame_signals(ECHO_ANSWER))
        plan = CanPlan(self.codec, layout)
        self._echo = (plan, np.array([plan.frame(ECHO_ANSWER)], dtype=np.int64), np.zeros(len(layout)),
                      np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(RECORD_SIZE, dtype=np.uint8))
        self._echo_counter = 0
        self._echo_modulus = self.codec.counter_modulus(ECHO_ANSWER)
        self._echo_in = tuple(self.codec.frame_signals(ECHO_REQUEST))
        p, ks, vec, counters, codes, buf = self._echo
        pack_records(p.frames, p.sig_int, p.sig_real, ks[:0], vec, counters[:0], 0.0, buf, codes[:0])   # load it now

    def _answer_echo(self, values: dict[str, float]) -> None:
        """Send ``STAND_Echo`` with the request's token at once, outside the cyclic schedule (one datagram)."""
        if self._echo is None:
            self._count("can_rx_ignored")
            return
        p, ks, vec, counters, codes, buf = self._echo
        for i, name in enumerate(self._echo_in):
            vec[i] = values[name]
        counters[0] = self._echo_counter
        self._echo_counter = (self._echo_counter + 1) % self._echo_modulus
        try:
            sent = self._pack_send(p, ks, vec, counters, codes, buf)
        except (can.CanError, ValueError) as exc:
            self._count("can_tx_errors")
            self._warn("echo_failed", ECHO_ANSWER, f"cannot send {ECHO_ANSWER}: {exc}")
            return
        if sent == 0:                               # did not pack (counted in can_tx_errors)
            return
        self._count("echoes")
        self._n["can_tx"] += 1

    def _publish(self, now: int) -> None:
        """Every due STAND frame of this iteration, packed by the compiled codec and sent as one batch."""
        values = self._measurements()
        values.update(self._status_values())
        vec = self._tx_vec
        for i, name in enumerate(self._tx_names):
            vec[i] = values[name]
        ok = None if _all_within(vec, self._tx_lo, self._tx_hi) else (vec >= self._tx_lo) & (vec <= self._tx_hi)
        n = saturated = 0
        for name, period, sigs in self._tx:
            if now < self._tx_due[name]:
                continue
            nxt = self._tx_due[name] + period
            self._tx_due[name] = nxt if nxt > now else now + period   # no burst after a stall
            counter = self._tx_counter[name]
            self._tx_counter[name] = (counter + 1) % self._tx_modulus[name]
            if self.faults.drop_frame():
                self._n["can_tx_dropped_fault"] += 1
                continue
            self._tx_ks[n], self._tx_counters[n] = self._tx_k[name], counter
            n += 1
            if ok is not None:                  # a value outside its range (rare): in this frame?
                a, b = self._tx_slice[name]
                saturated += b - a - int(ok[a:b].sum())
        if saturated:
            self._saturate(vec, ok, saturated)
        if n:
            self._send_batch(n)
        self._push_modbus(now=now)

    def _saturate(self, vec: np.ndarray, ok: np.ndarray, count: int) -> None:
        """A value outside the DBC range reads as the range's end (NaN as the low end), like a transducer;
        ``count`` such values are in the frames sent now."""
        bad = ~ok
        self._n["sensor_saturated"] += count
        self._flags["sensor"] = True
        low = np.isnan(vec) | (vec < self._tx_lo)
        vec[bad & low] = self._tx_lo[bad & low]
        vec[bad & ~low] = self._tx_hi[bad & ~low]

    def _send_batch(self, n: int) -> None:
        plan = self._tx_plan
        try:
            size = self._pack_send(plan, self._tx_ks[:n], self._tx_vec, self._tx_counters[:n], self._tx_codes[:n],
                                   self._tx_buf)
        except (can.CanError, ValueError) as exc:
            self._n["can_tx_errors"] += n
            if self._n["can_tx_errors"] <= n:
                log.warning("emulator: cannot send STAND frames: %s", exc)
            return
        self._n["can_tx"] += size // RECORD_SIZE

    def _send_records(self, size: int) -> None:
        """Send the first ``size`` bytes of ``self._tx_buf``, whole records packed by the caller (a stand's
        compiled iteration), as one datagram on ``rig_unix``."""
        try:
            self._send_packed(self._tx_buf, size)
        except (can.CanError, ValueError) as exc:
            self._n["can_tx_errors"] += size // RECORD_SIZE
            if self._n["can_tx_errors"] <= size // RECORD_SIZE:
                log.warning("emulator: cannot send STAND frames: %s", exc)
            return
        self._n["can_tx"] += size // RECORD_SIZE

    def _pack_send(self, plan: CanPlan, ks: np.ndarray, vec: np.ndarray, counters: np.ndarray, codes: np.ndarray,
                   buf: np.ndarray) -> int:
        """Frames ``ks`` of ``vec`` packed and sent as one datagram; returns the bytes sent (a frame that does
        not pack is counted in ``can_tx_errors`` and left out).  On ``rig_unix`` packed and sent to every
        peer by one kernel call (:func:`drivers.can_records.pack_send`), a full or gone peer settled by the bus.

        Raises:
            can.CanError: The bus failed.
        """
        n, fds = ks.shape[0], None
        if self._tx_fds:
            fds = self.bus.peer_fds()
            if fds.shape[0] > self._tx_errors.shape[0]:
                self._tx_errors = np.zeros(fds.shape[0], dtype=np.int64)
            size = pack_send(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, time.time(), buf, codes,
                             fds, self._tx_errors)
        else:
            size = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, time.time(), buf, codes)
        if size < 0:                                # pack_send: a peer's queue full or a peer gone
            self.bus.settle_sent(buf[:n * RECORD_SIZE], n, fds, self._tx_errors)
            return n * RECORD_SIZE
        if size != n * RECORD_SIZE:                 # (pack_send then sent nothing)
            self._n["can_tx_errors"] += int((codes != PACK_OK).sum())
            fds = None
        if size == 0:
            return 0
        if fds is not None:
            self.bus.count_sent(n, fds.shape[0])   # every peer took it
        else:
            self._send_packed(buf, size)
        return size

    def _send_packed(self, buf: np.ndarray, size: int) -> None:
        """``buf[:size]`` (whole records) as one datagram on ``rig_unix``, frame by frame elsewhere."""
        if self._tx_records:
            self.bus.send_records(buf[:size])
            return
        for off in range(0, size, RECORD_SIZE):
            rec = buf[off:off + RECORD_SIZE]
            ident = int.from_bytes(rec[4:8].tobytes(), "little")
            self.bus.send(can.Message(arbitration_id=ident, is_extended_id=bool(rec[1] & 1),
                                      data=rec[20:20 + int(rec[16])].tobytes()))

    def _send(self, name: str, values: dict[str, float], count_drop: bool = True) -> None:
        counter = self._tx_counter[name]
        self._tx_counter[name] = (counter + 1) % self.codec.counter_modulus(name)
        if count_drop and self.faults.drop_frame():
            self._n["can_tx_dropped_fault"] += 1
            return
        try:
            msg = self.codec.encode(name, values, counter=counter)
            assert self.bus is not None
            self.bus.send(msg)
        except (can.CanError, ValueError) as exc:
            self._n["can_tx_errors"] += 1
            if self._n["can_tx_errors"] == 1:
                log.warning("emulator: cannot send %s: %s", name, exc)
            return
        self._n["can_tx"] += 1

    # ------------------------------------------------------------------ reception (in the loop)
    def _wait_tick(self, deadline_ns: int) -> None:
        """Wait for the next tick's deadline (``time.perf_counter_ns``) on the CAN receive socket.

        A frame that arrives meanwhile is taken at once (:meth:`_drain_rx`) and a command it carries
        applied to the model before the next tick is computed; an echo request is answered from there.
        The tick schedule is the caller's: this returns at the deadline whatever arrived.  ``select``
        (microsecond timeout; ``poll`` and ``epoll`` round up to a millisecond) on the bus's
        :meth:`fileno`; a bus without one is slept past as before.
        """
        fd = self._rx_fd
        while True:
            left = deadline_ns - time.perf_counter_ns()
            if left <= 0:
                return
            if fd < 0:
                time.sleep(left / 1e9)
                return
            try:
                ready = select.select((fd,), (), (), left / 1e9)[0]
            except (OSError, ValueError):       # the bus was closed under us: sleep from now on
                self._rx_fd = fd = -1
                self._rx_compiled = False
                continue
            if ready:
                self._n["rx_wakeups"] += 1
                self._drain_rx()
                self._apply_commands()

    def _drain_rx(self, limit: int = 256) -> None:
        """Take every frame that has arrived, without waiting (at most ``limit``), in the loop's thread.

        Called at the start of every loop iteration, before the commands are applied and the watchdog
        judges the heartbeat: after the emulator itself was descheduled it first reads what arrived
        meanwhile, so its own stall is not taken for the controller's.  (A receive thread would be
        descheduled with the loop and would cost GIL hand-offs besides.)
        """
        bus = self.bus
        if self._rx_records:
            self._drain_records()
            return
        for _ in range(limit):
            try:
                msg = bus.recv(0.0)
            except can.CanError:
                self._count("can_rx_errors")
                return
            if msg is None:
                return
            try:
                self._on_frame(msg)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not end reception
                self._count("can_rx_handler_errors")
                log.warning("emulator: frame 0x%X: %r", msg.arbitration_id, exc)

    def _drain_records(self) -> None:
        """``rig_unix``: every queued datagram's records, decoded by the compiled codec (a frame that is
        not of a known id and length goes through the ``can.Message`` path, which names what is wrong)."""
        try:
            if self._rx_compiled:               # the reads in one compiled call, counted by the bus
                rep = self._rx_report
                size = recv_datagrams(self._rx_fd, self._rx_buf, 64, rep)
                self.bus.count_drained(int(rep[D_RECORDS]), int(rep[D_BAD]))
                if rep[D_ERRNO]:
                    raise can.CanError(f"rig_unix: receive failed: errno {int(rep[D_ERRNO])}")
            else:
                size, _ = self.bus.drain_records(self._rx_buf)
        except can.CanError:
            self._count("can_rx_errors")
            return
        buf, plan, out = self._rx_buf, self._tx_plan, self._rx_out
        for off in range(0, size, RECORD_SIZE):
            flags, dlc = int(buf[off + 1]), int(buf[off + 16])
            ident = int(buf[off + 4]) | int(buf[off + 5]) << 8 | int(buf[off + 6]) << 16 | int(buf[off + 7]) << 24
            known = self._rx_known.get((ident, bool(flags & 1)))
            if known is None or flags & 0x06 or dlc != known[2]:
                self._on_frame(can.Message(arbitration_id=ident, is_extended_id=bool(flags & 1),
                                           is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4),
                                           dlc=dlc, data=None if flags & 2 else buf[off + 20:off + 20 + dlc].tobytes()))
                continue
            k, name, _length, rows = known
            self._count("can_rx")
            counter = decode_frame(plan.frames, plan.sig_int, plan.sig_real, k, buf, off + 20, out)
            values = {sig: float(out[j]) for sig, j in rows}
            self._on_decoded(name, values, None if counter == NO_COUNTER else int(counter))

    def _rx_setup(self) -> None:
        """What the compiled receive path needs: every frame by (id, extended) and its signal rows."""
        plan = self._tx_plan
        self._rx_records = hasattr(self.bus, "drain_records")
        try:
            fd = self.bus.fileno()
        except (AttributeError, NotImplementedError, OSError, ValueError):
            fd = -1
        self._rx_fd = fd if isinstance(fd, int) and fd >= 0 else -1
        self._rx_compiled = POSIX_CALLS and self._rx_records and self._rx_fd >= 0 and hasattr(self.bus, "count_drained")
        self._rx_report = np.zeros(6, dtype=np.int64)
        self._rx_buf = np.zeros(RECORD_SIZE * MAX_BATCH * 16, dtype=np.uint8)
        self._rx_out = np.zeros(max(1, len(plan.signal_names)))
        self._rx_known = {}
        self._rx_modulus = {name: self.codec.counter_modulus(name) for name in plan.frame_names}
        for k, name in enumerate(plan.frame_names):
            f = plan.frames[k]
            rows = tuple((plan.signal_names[j], j) for j in plan.rows(k))
            self._rx_known[(int(f[F_ID]), bool(f[F_EXTENDED]))] = (k, name, int(f[F_LENGTH]), rows)
        decode_frame(plan.frames, plan.sig_int, plan.sig_real, 0, self._rx_buf, 0, self._rx_out)   # load it now
        if self._rx_compiled:
            recv_datagrams(-1, self._rx_buf, 0, self._rx_report)

    def _rx_ranges(self) -> dict[str, list[tuple[str, float, float]]]:
        """Per frame the emulator reads: (signal, lowest, highest acceptable SI value), half a bit of slack."""
        out: dict[str, list[tuple[str, float, float]]] = {}
        for name in self.codec.frame_names():
            rows = []
            for sig in self.codec.frame_signals(name):
                c = self.codec.signal(sig)
                tol = 0.5 * c.resolution_si + 1e-9 * max(1.0, abs(c.minimum_si), abs(c.maximum_si))
                rows.append((sig, c.minimum_si - tol, c.maximum_si + tol))
            out[name] = rows
        return out

    def _count(self, key: str) -> None:
        # reception runs in the loop's thread, the only writer of these keys (the Modbus thread counts
        # its own under the lock in _queue); a dict update is atomic under the GIL
        self._n[key] += 1

    def _warn(self, kind: str, key: str, text: str) -> None:
        warn = getattr(self, "_rx_warn", None)
        if warn is None:
            warn = self._rx_warn = WarnLimiter(log)
        warn.warn(kind, key, text)

    def _on_frame(self, msg: can.Message) -> None:
        self._count("can_rx")
        try:
            name, values, counter = self.codec.decode(msg)
        except DecodeError as exc:
            self._count("can_rx_decode_errors")
            try:
                length = self.codec.db.get_message_by_frame_id(msg.arbitration_id).length
            except KeyError:
                length = None
            if length is None:
                kind = "can_rx_unknown_id"
            elif not (msg.is_remote_frame or msg.is_error_frame) and len(msg.data or b"") != length:
                kind = "can_rx_wrong_length"
            else:
                kind = "can_rx_bad_frame"
            self._count(kind)
            self._warn(kind, f"{msg.arbitration_id:X}", f"{exc}: dropped")
            return
        self._on_decoded(name, values, counter)

    def _on_decoded(self, name: str, values: dict[str, float], counter: int | None) -> None:
        """A frame of the right length, decoded: counter, range and what it means (module docstring)."""
        repeated = False
        if counter is not None:
            last = self._rx_counter.get(name)
            if last is not None:
                if counter == last:
                    repeated = True
                    self._count("can_rx_counter_repeated")
                    self._warn("can_rx_counter_repeated", name,
                               f"{name}: rolling counter {counter} repeated (stale frame)")
                elif counter != (last + 1) % self._rx_modulus[name]:
                    self._count("can_rx_counter_skipped")
                    self._warn("can_rx_counter_skipped", name,
                               f"{name}: rolling counter {last} -> {counter} (frames lost): taken")
            self._rx_counter[name] = counter
        limits = getattr(self, "_rx_limits", None)
        if limits is None:
            limits = self._rx_limits = self._rx_ranges()
        for sig, lo, hi in limits.get(name, ()):
            v = values[sig]
            if not lo <= v <= hi:                  # also NaN
                self._count("can_rx_out_of_range")
                self._warn("can_rx_out_of_range", sig,
                           f"{name}: {sig} = {v:.6g} is outside the DBC range [{lo:.6g}, {hi:.6g}]: "
                           f"frame refused")
                return
        if name == "RIG_Command":
            if repeated:
                return                      # stale: a repeated frame is not a new command
            self._queue(values, "can")
        elif name == "RIG_Heartbeat":
            count = values.get("rig/heartbeat")
            if repeated or count == self._hb_count:
                self._count("heartbeats_stale")
                return
            self._hb_count = count
            self._hb_last_ns = time.perf_counter_ns()
            self._hb_seen = True
            self._count("heartbeats")
        elif name == ECHO_REQUEST:
            self._answer_echo(values)
        elif name == "TEST_FaultInjection":
            try:
                what = self.faults.apply_frame(values)
            except ValueError as exc:
                self._count("fault_frames_rejected")
                log.warning("emulator: fault frame rejected: %s", exc)
                return
            self._count("fault_frames")
            if int(values["test/fault_id"]) == 255:
                with self._lock:
                    self._reset_requested = True
            log.info("emulator: fault %s", what)
        else:
            self._count("can_rx_ignored")   # frames of another STAND node on the channel
