"""Where :class:`~drivers.wire_stand.WireStand` gets its measurements: the CAN receive loop and the Modbus poller.

Two ways to run them, behind one small interface (:class:`WireIO`):

* :class:`ThreadIO` — a CAN receive thread and the
  :class:`~drivers.modbus_poller.ModbusPoller` thread in the controller's
  own process.  Works with every python-can interface (one bus handle for
  sending and receiving).  Its cost: those threads take the GIL while the
  real-time loop wants to wake, which makes late ticks (measured: ≈ 16 late
  ticks per minute at SCHED_FIFO 80, against 1.8 for cyclictest).
* :class:`~drivers.wire_io_process.ProcessIO` — the same two loops in a
  helper process that writes a shared-memory latest-value table; the loop's
  process keeps only a send-only bus.  Needs an interface that can be opened
  twice on one channel (``rig_unix``, ``socketcan``).

Both decode frames with :class:`FrameIntake`, so the counter checks, the
stamps and the statistics are the same code, and both pass the Modbus table
through a :class:`RangeGuard`.

What is done with a bad input on the receive side (every kind is counted,
and logged at WARNING — the first of each kind and signal/frame, then at most
one summary line per kind every ``WARN_INTERVAL_S``, the rest at DEBUG —;
none of them is a trip: the signal's age grows, and what a stale signal
means is the safety supervisor's decision):

* an id that is not in the DBC: dropped; ``unknown_id`` (and ``decode_errors``);
* a STAND id with a length other than the DBC's: dropped; ``wrong_length``
  (and ``decode_errors``);
* a remote or error frame, data cantools cannot decode: dropped; ``decode_errors``;
* a frame of another node (RIG, TEST): not ours to read, dropped without a
  warning; ``frames_ignored``;
* a rolling counter equal to the previous one: stale (a frozen sender), the
  frame is not taken; ``counter_repeated``;
* a rolling counter other than previous + 1: frames were lost, the frame is
  taken; ``counter_skipped``;
* a decoded value that is NaN or more than half a bit outside the DBC's
  ``[min|max]``: that signal is not taken (it keeps its value and stamp, so
  its age grows), the frame's other signals are; ``out_of_range``;
* a Modbus value that is NaN or more than half a count outside the map's
  range: that signal is not taken (value and stamp kept); ``out_of_range`` in
  ``mb_stats()``.

A rolling counter that steps back cannot be told from 15 lost frames with a
4-bit counter; it is counted as skipped.  Unknown ids reach the intake only
where the receive bus is not filtered by id: ``rig_unix`` filters in
software, so the helper process opens it unfiltered and counts them; on
``socketcan`` the kernel filter passes only the STAND frames (a lab bus
carries other nodes' traffic, which is not an error), so unknown ids are
neither seen nor counted there.  Modbus exception responses, timeouts and
lost connections are the poller's (:mod:`drivers.modbus_poller`: counted,
bounded by the map's ``timeout_s``, reconnect with back-off); the values it
last read keep their stamps, so their ages grow.

The interface (what WireStand calls):

``start()`` / ``stop()``; ``snapshot(values, stamps)`` copies the CAN table
(values, arrival stamps on ``time.monotonic()``); ``mb_latest_into(names,
values, ages)``; ``mb_latest(name)``; ``mb_write(name, value)`` (queues, raises
``KeyError``/``ValueError`` for an unknown, read-only or out-of-range
signal); ``counts()`` (the intake counters); ``mb_stats()``; ``bus_stats()``;
``error()`` (why the I/O failed, or ``None``).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Protocol, Sequence

import can
import numpy as np
from numba import njit

from drivers.can_codec import CanCodec, DecodeError
from drivers.modbus_map import RegisterMap
from drivers.modbus_poller import ModbusPoller
from foundation.units import to_si

__all__ = ["FrameIntake", "ThreadIO", "WireIO", "INTAKE_COUNTERS", "RangeGuard", "WarnLimiter",
           "WARN_INTERVAL_S"]

log = logging.getLogger(__name__)

#: counters of :class:`FrameIntake`, in the order of its count array
INTAKE_COUNTERS = ("frames_received", "frames_ignored", "decode_errors", "counter_repeated", "counter_skipped",
                   "unknown_id", "wrong_length", "out_of_range")
(_RECEIVED, _IGNORED, _DECODE, _REPEATED, _SKIPPED, _UNKNOWN, _LENGTH,
 _RANGE) = range(len(INTAKE_COUNTERS))
#: after the first warning of a kind, at most one summary line per kind this often [s]
WARN_INTERVAL_S = 10.0


class WarnLimiter:
    """Rate-limited warnings for bad wire input.

    The first occurrence of each ``(kind, key)`` is logged at WARNING; later
    ones of the same kind are summed and reported at WARNING at most once
    every ``interval_s`` ("... 37 more since the last report"), the rest go
    to DEBUG.  Cheap enough for a receive loop.

    Args:
        logger: Where to log.
        interval_s: Shortest time between two summary lines of one kind [s].
    """

    def __init__(self, logger: logging.Logger, interval_s: float = WARN_INTERVAL_S) -> None:
        self.log = logger
        self.interval_s = float(interval_s)
        self._seen: set[tuple[str, str]] = set()
        self._pending: dict[str, int] = {}
        self._next: dict[str, float] = {}

    def warn(self, kind: str, key: str, text: str, now: float | None = None) -> None:
        """Report one bad input of ``kind`` about ``key`` (a frame, a signal)."""
        now = time.monotonic() if now is None else now
        if (kind, key) not in self._seen:
            self._seen.add((kind, key))
            self._next.setdefault(kind, now + self.interval_s)
            self.log.warning("%s: %s", kind, text)
            return
        n = self._pending.get(kind, 0) + 1
        if now >= self._next.get(kind, 0.0):
            self._pending[kind] = 0
            self._next[kind] = now + self.interval_s
            self.log.warning("%s: %s (%d more since the last report)", kind, text, n)
        else:
            self._pending[kind] = n
            self.log.debug("%s: %s", kind, text)

    def reset(self) -> None:
        """Forget what was reported (a new session)."""
        self._seen.clear()
        self._pending.clear()
        self._next.clear()


class RangeGuard:
    """Keep NaN and out-of-range samples out of a latest-value table.

    A table is given as ``(values, stamps)`` arrays in one fixed signal order.
    :meth:`apply` replaces every sample outside ``[lo, hi]`` (or NaN) by the
    last good value and its stamp, so the signal's age keeps growing; each
    *new* bad sample (a stamp later than the last one seen) is counted once
    and reported through the :class:`WarnLimiter`.

    Args:
        names: Signal names, in table order.
        lo: Lowest acceptable value per signal (SI, tolerance included).
        hi: Highest acceptable value per signal.
        warn: Where the reports go.
        what: Name of the source in the reports (``"Modbus"``).
    """

    def __init__(self, names: Sequence[str], lo: Sequence[float], hi: Sequence[float], warn: WarnLimiter,
                 what: str) -> None:
        self.names = tuple(names)
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        self.warn = warn
        self.what = what
        n = len(self.names)
        self._good_v = np.full(n, math.nan)
        self._good_t = np.full(n, -math.inf)
        self._seen_t = np.full(n, -math.inf)
        self._fresh_bad: np.ndarray | None = None
        self.count = 0

    @classmethod
    def for_register_map(cls, register_map: RegisterMap, warn: WarnLimiter) -> "RangeGuard":
        """A guard over every signal of a register map, with half a count of tolerance."""
        names, lo, hi = [], [], []
        for s in register_map.signals.values():
            a, b = sorted(s.range_si)
            if s.dtype == "float32" or s.dtype == "bool":
                slack = 1e-6 * max(1.0, b - a)
            else:   # half a count, in SI
                slack = 0.5 * abs(to_si(s.scale, s.unit, s.si_unit) - to_si(0.0, s.unit, s.si_unit))
                slack += 1e-9 * max(1.0, abs(a), abs(b))
            names.append(s.name)
            lo.append(a - slack)
            hi.append(b + slack)
        return cls(names, lo, hi, warn, "Modbus")

    def apply(self, values: np.ndarray, stamps: np.ndarray, stamps_hi: np.ndarray | None = None) -> None:
        """Filter ``values``/``stamps`` (table order) in place; count and report new bad samples.

        ``stamps`` may be lower bounds of the true arrival stamps and
        ``stamps_hi`` upper bounds (stamps rebuilt from ages measured at a
        slightly different instant): a sample counts as new only when its
        lower bound lies after the upper bound of the last one seen, so an
        old sample is never counted twice.
        """
        hi_t = stamps if stamps_hi is None else stamps_hi
        bad = ~((values >= self.lo) & (values <= self.hi))        # also True for NaN
        new = stamps > self._seen_t
        if new.any():
            self._seen_t[new] = hi_t[new]
            fresh_bad = new & bad
            fresh_good = new & ~bad
            self._good_v[fresh_good] = values[fresh_good]
            self._good_t[fresh_good] = stamps[fresh_good]
            if fresh_bad.any():
                for i in np.flatnonzero(fresh_bad):
                    self.count += 1
                    name = self.names[i]
                    self.warn.warn("out_of_range", name,
                                   f"{self.what} {name} = {values[i]:.6g} is outside "
                                   f"[{self.lo[i]:.6g}, {self.hi[i]:.6g}]: not taken, its age grows")
        if bad.any():
            values[bad] = self._good_v[bad]
            stamps[bad] = self._good_t[bad]


    def take_table(self, seq: np.ndarray, src_v: np.ndarray, src_t: np.ndarray, src_idx: np.ndarray,
                   values: np.ndarray, stamps: np.ndarray) -> bool:
        """:meth:`apply` to the rows ``src_idx`` of a table another thread writes (:meth:`ModbusPoller.table`),
        read in one compiled call into ``values``/``stamps`` (guard order); the stamps are exact, so no
        bounds.  Returns False (nothing taken) while the writer is in the middle of an update."""
        if self._fresh_bad is None:
            self._fresh_bad = np.zeros(len(self.names), dtype=np.uint8)
        n = _take_guarded(seq, src_v, src_t, src_idx, self.lo, self.hi, self._good_v, self._good_t, self._seen_t,
                          values, stamps, self._fresh_bad)
        if n > 0:
            self.report_fresh_bad(self._fresh_bad, src_v, src_idx)
        return n >= 0

    def report_fresh_bad(self, fresh_bad: np.ndarray, src_v: np.ndarray, src_idx: np.ndarray) -> None:
        """Count and report the new bad samples a kernel marked in ``fresh_bad`` (guard order) of the
        table ``src_v`` (rows ``src_idx``)."""
        for i in np.flatnonzero(fresh_bad):
            self.count += 1
            name = self.names[i]
            self.warn.warn("out_of_range", name,
                           f"{self.what} {name} = {src_v[src_idx[i]]:.6g} is outside "
                           f"[{self.lo[i]:.6g}, {self.hi[i]:.6g}]: not taken, its age grows")


@njit(cache=True, _nrt=False)
def _take_guarded(seq, src_v, src_t, src_idx, lo, hi, good_v, good_t, seen_t, values, stamps, fresh_bad):
    """:meth:`RangeGuard.take_table`'s kernel: -1 if ``seq[0]`` is odd, else the new bad samples
    (marked in ``fresh_bad``)."""
    if seq[0] & 1:
        return -1
    n = 0
    for i in range(src_idx.shape[0]):
        v, t = src_v[src_idx[i]], src_t[src_idx[i]]
        bad = not (v >= lo[i] and v <= hi[i])            # also for NaN
        fresh_bad[i] = 0
        if t > seen_t[i]:
            seen_t[i] = t
            if bad:
                fresh_bad[i] = 1
                n += 1
            else:
                good_v[i], good_t[i] = v, t
        if bad:
            values[i], stamps[i] = good_v[i], good_t[i]
        else:
            values[i], stamps[i] = v, t
    return n


class WireIO(Protocol):
    """What :class:`~drivers.wire_stand.WireStand` needs from its receive side (see the module docstring)."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def snapshot(self, values: np.ndarray, stamps: np.ndarray) -> None: ...
    def mb_latest_into(self, names: tuple[str, ...], values: np.ndarray, ages: np.ndarray) -> None: ...
    def mb_latest(self, name: str) -> tuple[float, float]: ...
    def mb_write(self, name: str, value: float) -> None: ...
    def counts(self) -> dict[str, int]: ...
    def mb_stats(self) -> dict[str, Any]: ...
    def bus_stats(self) -> dict[str, int] | None: ...
    def error(self) -> str | None: ...


class FrameIntake:
    """Decode the stand's cyclic frames into a latest-value table, checking ids, lengths, counters and ranges.

    What happens to each kind of bad frame is in the module docstring; in
    short: frames with an unknown id, a wrong length or undecodable data are
    dropped (``unknown_id``, ``wrong_length``, ``decode_errors``); a frame
    whose rolling counter repeats the previous one is stale and not taken
    (``counter_repeated``); a skipped counter is counted (``counter_skipped``)
    and the frame taken; a value that is NaN or outside the DBC range is not
    taken (``out_of_range``), so that signal's age grows.  Frames of other
    senders (our own kind, the test harness) are counted in
    ``frames_ignored``.  Each bad kind is logged through a
    :class:`WarnLimiter`.

    Args:
        codec: The DBC codec.
        frames: Frame name → the signals it carries (the STAND frames with a cycle time).
        signals: The table's signal order (every signal of ``frames``).
        logger: Where the warnings go (default this module's logger).
    """

    def __init__(self, codec: CanCodec, frames: dict[str, list[str]], signals: list[str],
                 logger: logging.Logger | None = None) -> None:
        self.codec = codec
        self.frames = frames
        self.index = {n: i for i, n in enumerate(signals)}
        self.modulus = {f: codec.counter_modulus(f) for f in frames}
        self.frame_ids = [codec.db.get_message_by_name(f).frame_id for f in frames]
        #: every frame of the DBC by (id, extended): its name and data length
        self._known = {(m.frame_id, bool(m.is_extended_frame)): (m.name, m.length) for m in codec.db.messages}
        #: per STAND frame: (signal, table index, lowest, highest acceptable SI value)
        self._limits: dict[str, list[tuple[str, int, float, float]]] = {}
        for f, sigs in frames.items():
            rows = []
            for sig in sigs:
                c = codec.signal(sig)
                tol = 0.5 * c.resolution_si if c.resolution_si else 0.0
                tol += 1e-9 * max(1.0, abs(c.minimum_si), abs(c.maximum_si))
                rows.append((sig, self.index[sig], c.minimum_si - tol, c.maximum_si + tol))
            self._limits[f] = rows
        self.warn = WarnLimiter(logger or log)
        self._last: dict[str, int] = {}

    def can_filters(self) -> list[dict[str, Any]]:
        """python-can filters passing only the stand's cyclic frames."""
        return [{"can_id": i, "can_mask": 0x7FF if i <= 0x7FF else 0x1FFFFFFF, "extended": i > 0x7FF}
                for i in self.frame_ids]

    def reset(self) -> None:
        """Forget the counters seen and the warnings given (a new session)."""
        self._last.clear()
        self.warn.reset()

    def take(self, msg: can.Message, now: float, values: np.ndarray, stamps: np.ndarray,
             counts: np.ndarray) -> None:
        """Decode ``msg`` into ``values``/``stamps`` (stamped ``now`` [s]); update ``counts`` (see INTAKE_COUNTERS)."""
        known = self._known.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if known is None:
            counts[_DECODE] += 1
            counts[_UNKNOWN] += 1
            width = "29-bit" if msg.is_extended_id else "11-bit"
            self.warn.warn("unknown_id", f"{msg.arbitration_id:X}",
                           f"{width} id 0x{msg.arbitration_id:X} is not in {self.codec.path.name}: dropped", now)
            return
        if known[0] not in self.frames:
            counts[_IGNORED] += 1
            return
        try:
            name, decoded, counter = self.codec.decode(msg)
        except DecodeError as exc:
            counts[_DECODE] += 1
            data_len = len(msg.data or b"")
            if not (msg.is_remote_frame or msg.is_error_frame) and data_len != known[1]:
                counts[_LENGTH] += 1
                self.warn.warn("wrong_length", known[0], f"{exc}: dropped", now)
            else:
                self.warn.warn("decode_error", known[0], f"{exc}: dropped", now)
            return
        counts[_RECEIVED] += 1
        if counter is not None:
            last = self._last.get(name)
            self._last[name] = counter
            if last is not None and counter == last:
                counts[_REPEATED] += 1
                self.warn.warn("counter_repeated", name,
                               f"{name}: rolling counter {counter} repeated (stale frame): not taken", now)
                return
            if last is not None and counter != (last + 1) % self.modulus[name]:
                counts[_SKIPPED] += 1
                self.warn.warn("counter_skipped", name,
                               f"{name}: rolling counter {last} -> {counter} (frames lost): taken", now)
        for sig, i, lo, hi in self._limits[name]:
            v = decoded[sig]
            if lo <= v <= hi:          # False for NaN
                values[i] = v
                stamps[i] = now
            else:
                counts[_RANGE] += 1
                self.warn.warn("out_of_range", sig,
                               f"{name}: {sig} = {v:.6g} is outside the DBC range [{lo:.6g}, {hi:.6g}]: "
                               f"not taken, its age grows", now)


class ThreadIO:
    """The receive side in the controller's process: a CAN receive thread and a Modbus poller thread.

    Args:
        intake: The frame decoder.
        bus: The open bus (shared with the sender).
        register_map: The Modbus map (transport included).
    """

    def __init__(self, intake: FrameIntake, bus: can.BusABC, register_map: RegisterMap) -> None:
        self.intake = intake
        self.bus = bus
        n = len(intake.index)
        self._values = np.full(n, math.nan)
        self._stamps = np.full(n, -math.inf)
        self._counts = np.zeros(len(INTAKE_COUNTERS), dtype=np.int64)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: str | None = None
        self.poller = ModbusPoller(register_map)
        self.guard = RangeGuard.for_register_map(register_map, WarnLimiter(log))
        self._mb_names = self.guard.names
        self._mb_pos = {n: i for i, n in enumerate(self._mb_names)}
        self._mb_pos_cache: dict[tuple[str, ...], np.ndarray] = {}
        self._mb_v = np.full(len(self._mb_names), math.nan)
        self._mb_t = np.full(len(self._mb_names), -math.inf)
        self._mb_hi = np.full(len(self._mb_names), -math.inf)
        self._mb_lock = threading.Lock()

    def start(self) -> None:
        self.intake.reset()
        self._stop.clear()
        self._thread = threading.Thread(target=self._rx_loop, name="stand-can-rx", daemon=True)
        self._thread.start()
        self.poller.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None
        self.poller.stop()

    def _rx_loop(self) -> None:
        bus = self.bus
        while not self._stop.is_set():
            try:
                msg = bus.recv(0.05)
            except (can.CanError, OSError, ValueError) as exc:
                if not self._stop.is_set():
                    self._error = f"CAN receive failed: {exc}"
                    log.error("CAN receive failed: %s", exc)
                return
            if msg is None:
                continue
            now = time.monotonic()
            with self._lock:
                self.intake.take(msg, now, self._values, self._stamps, self._counts)

    def snapshot(self, values: np.ndarray, stamps: np.ndarray) -> None:
        with self._lock:
            np.copyto(values, self._values)
            np.copyto(stamps, self._stamps)

    def mb_latest_into(self, names: tuple[str, ...], values: np.ndarray, ages: np.ndarray) -> None:
        pos = self._mb_pos_cache.get(names)
        if pos is None:
            pos = np.array([self._mb_pos[n] for n in names], dtype=np.int64)
            self._mb_pos_cache[names] = pos
        with self._mb_lock:
            mv, mt, hi = self._mb_v, self._mb_t, self._mb_hi
            before = time.monotonic()
            self.poller.latest_into(self._mb_names, mv, mt)      # mt: ages at the poller's instant ...
            now = time.monotonic()
            np.subtract(now, mt, out=hi)                          # ... which lies in [before, now]:
            np.subtract(before, mt, out=mt)                       # bounds of the arrival stamps
            self.guard.apply(mv, mt, hi)                          # NaN / out of range: not taken
            values[:] = mv[pos]
            ages[:] = now - mt[pos]

    def mb_latest(self, name: str) -> tuple[float, float]:
        if name not in self._mb_pos:
            return self.poller.latest(name)      # raises KeyError naming the known signals
        v, a = np.zeros(1), np.zeros(1)
        self.mb_latest_into((name,), v, a)
        return float(v[0]), float(a[0])

    def mb_write(self, name: str, value: float) -> None:
        self.poller.write(name, value)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return {k: int(v) for k, v in zip(INTAKE_COUNTERS, self._counts)}

    def mb_stats(self) -> dict[str, Any]:
        out = self.poller.stats()
        out["out_of_range"] = self.guard.count
        return out

    def bus_stats(self) -> dict[str, int] | None:
        fn = getattr(self.bus, "stats", None)
        return dict(fn()) if callable(fn) else None

    def error(self) -> str | None:
        return self._error
