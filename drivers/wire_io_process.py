"""The stand's receive side in a helper process, behind a shared-memory latest-value table.

Why: a CAN receive thread and a Modbus poller thread in the real-time
loop's process hold the GIL just when the loop wakes; the loop then waits
for them and is late (measured: ≈ 16 late ticks per minute at SCHED_FIFO 80
against cyclictest's 1.8 on the same host).  Here both run in a process of
their own (``rig-wire-io``); the loop's process keeps a *send-only* bus for
``RIG_Command`` and the heartbeat, and reads the newest values from shared
memory without a lock, a system call or another thread.

The shared block (one ``multiprocessing.shared_memory`` segment, float64 and
int64 views)::

    header   int64[16]  sequence words (CAN table, Modbus table, statistics),
                        child state, stop request
    meta     float64[4] child's alive stamp [s, time.monotonic()]
    can      float64[2 × Nc]   values, arrival stamps
    modbus   float64[2 × Nm]   values, arrival stamps (every signal of the register map)
    counts   int64[...]        FrameIntake counters, then the bus's counters
    mailbox  float64[Nw], int64[Nw]   Modbus writes: value, then a sequence number
    error    512 bytes         why the child failed (UTF-8)
    stats    8192 bytes        the poller's statistics as JSON (updated every 0.2 s)

Consistency: each table has a sequence word (a seqlock): the child makes it
odd, writes, makes it even.  :meth:`ProcessIO.snapshot` retries while the word
is odd or changed, for at most ``SPIN_S`` (50 µs), and otherwise keeps the
previous consistent snapshot (counted in ``torn_reads``): the ages then grow,
which is the truth.  ``time.monotonic()`` is CLOCK_MONOTONIC, one clock for
every process of the machine, so the child's stamps are ages in the loop.

Liveness: the child stamps ``meta[ALIVE]`` every 5 ms; a stamp older
than ``DEAD_S`` with the process gone, or a child that reports a failure
(CAN receive error, bus that cannot be opened), is :meth:`ProcessIO.error`,
which WireStand treats as a trip.  The child exits when asked, when its
parent dies, and ignores SIGINT (the parent shuts it down).

Modbus writes go through the mailbox: the loop checks and encodes the value
(unknown, read-only and out-of-range signals raise at once, as with the
in-process poller), stores it and bumps the sequence number; the child's
service thread (every 5 ms) hands it to its poller.

Bad input (see :mod:`drivers.wire_io` for the reaction to each kind) is
judged in the child: frames by :class:`~drivers.wire_io.FrameIntake` (its
counters are in the shared block), Modbus values by a
:class:`~drivers.wire_io.RangeGuard` before they reach the shared table (its
count is ``out_of_range`` in the poller's statistics).  On ``rig_unix`` the
child's bus has no id filter (python-can would filter in software anyway),
so frames with unknown ids reach the intake and are counted; other
interfaces keep the kernel filter.  The child logs its warnings to its
stderr, prefixed ``rig-wire-io``.

Usage analytics: :meth:`ProcessIO.start` sets ``RERUN_DISABLE_ANALYTICS=1``
and ``CI=1`` in the environment (unless set) before the child is spawned;
the child inherits them, like every process started after it (the logger).
rerun-sdk 0.46 does not read ``RERUN_DISABLE_ANALYTICS`` (the project's
older name for the switch); it turns analytics off when ``CI`` is set.
"""
from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import Any, Iterable

import numpy as np

from drivers.modbus_map import RegisterMap
from drivers.wire_inline import copy_pair
from drivers.wire_io import INTAKE_COUNTERS

from foundation.analytics import ANALYTICS_OFF_ENV, disable_usage_analytics  # noqa: E402,F401  (re-exported)

#: interfaces whose receive filters python-can applies in software: the child reads them unfiltered
UNFILTERED_INTERFACES = ("rig_unix",)

__all__ = ["ProcessIO", "BUS_COUNTERS", "SPIN_S", "DEAD_S", "ANALYTICS_OFF_ENV", "disable_usage_analytics"]

log = logging.getLogger(__name__)

SPIN_S = 50e-6            # longest wait of a snapshot for a consistent table [s]
DEAD_S = 1.0              # alive stamp older than this: look whether the child still exists [s]
SERVICE_PERIOD_S = 0.005  # child: Modbus table copy, mailbox, alive stamp [s] (the poll period is 20 ms)
STATS_PERIOD_S = 0.2      # child: poller statistics as JSON [s]
#: counters of the receive bus (rig_unix names; -1 where the interface has none)
BUS_COUNTERS = ("sent", "delivered", "dropped_full", "dropped_peers_gone", "waits", "stale_removed",
                "peers", "received", "bad_frames")

_HDR = 16
_SEQ_CAN, _SEQ_MB, _SEQ_STATS, _STATE, _STOP = range(5)
_STARTING, _RUNNING, _FAILED, _STOPPED = range(4)
_META = 4
_ALIVE = 0
_ERR_BYTES = 512
_STATS_BYTES = 8192


@dataclass(frozen=True)
class _Spec:
    """What the child needs to rebuild its side (picklable)."""

    shm_name: str
    dbc_path: str
    map_path: str
    transport: dict[str, Any]
    can_interface: str
    can_channel: str | None
    can_kwargs: dict[str, Any]
    frames: dict[str, list[str]]
    can_signals: list[str]
    mb_signals: list[str]
    mb_commands: list[str]
    parent_pid: int
    cpus: tuple[int, ...] | None = None
    #: the signal table the DBC maps to (None: the A7V stand's, with its CAN and Modbus contract checks)
    signal_specs: tuple[Any, ...] | None = None


@dataclass
class _Views:
    """numpy views of the shared block."""

    hdr: np.ndarray
    meta: np.ndarray
    can_v: np.ndarray
    can_t: np.ndarray
    mb_v: np.ndarray
    mb_t: np.ndarray
    counts: np.ndarray
    bus: np.ndarray
    cmd_v: np.ndarray
    cmd_seq: np.ndarray
    err: memoryview
    stats: memoryview
    extra: dict[str, Any] = field(default_factory=dict)


def _layout(nc: int, nm: int, nw: int) -> tuple[int, list[tuple[str, str, int]]]:
    parts = [("hdr", "i8", _HDR), ("meta", "f8", _META), ("can_v", "f8", nc), ("can_t", "f8", nc),
             ("mb_v", "f8", nm), ("mb_t", "f8", nm), ("counts", "i8", len(INTAKE_COUNTERS)),
             ("bus", "i8", len(BUS_COUNTERS)), ("cmd_v", "f8", nw), ("cmd_seq", "i8", nw)]
    size = 8 * sum(n for _, _, n in parts) + _ERR_BYTES + _STATS_BYTES
    return size, parts


def _views(shm: shared_memory.SharedMemory, nc: int, nm: int, nw: int) -> _Views:
    _, parts = _layout(nc, nm, nw)
    out: dict[str, Any] = {}
    off = 0
    for name, dtype, n in parts:
        out[name] = np.ndarray((n,), dtype=dtype, buffer=shm.buf, offset=off)
        off += 8 * n
    out["err"] = shm.buf[off:off + _ERR_BYTES]
    out["stats"] = shm.buf[off + _ERR_BYTES:off + _ERR_BYTES + _STATS_BYTES]
    return _Views(**out)


def _put_text(buf: memoryview, text: str) -> None:
    data = text.encode("utf-8", "replace")[: len(buf) - 4]
    buf[4:4 + len(data)] = data
    buf[0:4] = len(data).to_bytes(4, "little")


def _get_text(buf: memoryview) -> str:
    n = int.from_bytes(bytes(buf[0:4]), "little")
    n = max(0, min(n, len(buf) - 4))
    return bytes(buf[4:4 + n]).decode("utf-8", "replace")


class ProcessIO:
    """The receive side in a helper process (see the module docstring).

    Args:
        codec_path: The DBC file.
        register_map: The Modbus map (its source file and transport are passed to the child).
        can_interface: python-can interface of the receive bus (must allow a second handle on the channel).
        can_channel: python-can channel.
        can_kwargs: Further python-can options.
        frames: STAND frame → its signals (the table's CAN part, in ``can_signals`` order).
        can_signals: Order of the CAN table.
        mb_commands: Modbus commands the loop may write (the mailbox).
        start_timeout_s: Longest wait for the child to import and open the bus [s].
        signal_specs: The signal table the DBC maps to (the stand profile's, e.g.
            ``KES_STAND_SIGNALS``); ``None``: the A7V stand's.  The parent checked the contract.
    """

    def __init__(self, codec_path: str, register_map: RegisterMap, *, can_interface: str,
                 can_channel: str | None, can_kwargs: dict[str, Any], frames: dict[str, list[str]],
                 can_signals: list[str], mb_commands: list[str], start_timeout_s: float = 20.0,
                 signal_specs: Iterable[Any] | None = None) -> None:
        source = getattr(register_map, "_source", None)
        if source is None:
            raise ValueError("ProcessIO needs a register map loaded from a file (load_register_map)")
        self.map = register_map
        self.mb_signals = list(register_map.signals)
        self._mb_index = {n: i for i, n in enumerate(self.mb_signals)}
        self._mb_commands = list(mb_commands)
        self._cmd_index = {n: i for i, n in enumerate(self._mb_commands)}
        nc, nm, nw = len(can_signals), len(self.mb_signals), len(self._mb_commands)
        self._dims = (nc, nm, nw)
        size, _ = _layout(nc, nm, nw)
        self._shm = shared_memory.SharedMemory(create=True, size=size)
        self._v = _views(self._shm, nc, nm, nw)
        np.ndarray((size // 8,), dtype=np.int64, buffer=self._shm.buf)[:] = 0
        self._v.can_v[:] = math.nan
        self._v.can_t[:] = -math.inf
        self._v.mb_v[:] = math.nan
        self._v.mb_t[:] = -math.inf
        self._v.bus[:] = -1
        self._spec = _Spec(self._shm.name, str(codec_path), str(source),
                           register_map.transport.model_dump(), can_interface, can_channel, dict(can_kwargs),
                           {k: list(v) for k, v in frames.items()}, list(can_signals), self.mb_signals,
                           self._mb_commands, os.getpid(),
                           signal_specs=None if signal_specs is None else tuple(signal_specs))
        self.start_timeout_s = float(start_timeout_s)
        self._proc: mp.process.BaseProcess | None = None
        self._last_v = np.full(nc, math.nan)
        self._last_t = np.full(nc, -math.inf)
        self._mb_last_v = np.full(nm, math.nan)
        self._mb_last_t = np.full(nm, -math.inf)
        self._mb_pos_cache: dict[tuple[str, ...], np.ndarray] = {}
        self.torn_reads = 0
        self._released = False

    # ------------------------------------------------------------------ lifecycle
    @property
    def pid(self) -> int | None:
        """The helper process's PID (``None`` before :meth:`start`)."""
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        """Start the child and wait until its bus is open and its poller started.

        Raises:
            RuntimeError: The child failed (its message) or did not come up in time.
        """
        disable_usage_analytics()                         # inherited by the spawned child
        ctx = mp.get_context("spawn")
        self._proc = ctx.Process(target=_child, args=(self._spec,), name="rig-wire-io", daemon=True)
        self._proc.start()
        end = time.monotonic() + self.start_timeout_s
        hdr = self._v.hdr
        while hdr[_STATE] == _STARTING:
            if not self._proc.is_alive():
                break
            if time.monotonic() > end:
                self.stop()
                raise RuntimeError(f"the wire I/O process did not start within {self.start_timeout_s:g} s")
            time.sleep(0.005)
        if hdr[_STATE] != _RUNNING:
            why = self.error() or f"the wire I/O process exited (code {self._proc.exitcode})"
            self.stop()
            raise RuntimeError(why)

    def stop(self) -> None:
        """Ask the child to stop, wait up to 3 s (then terminate it, by its PID), free the block."""
        if self._released:
            return
        proc = self._proc
        if proc is not None:
            self._v.hdr[_STOP] = 1
            proc.join(3.0)
            if proc.is_alive():
                log.warning("wire I/O process %s did not stop in 3 s: terminating it", proc.pid)
                proc.terminate()
                proc.join(2.0)
            self._proc = None
        self._released = True
        self._v = None   # type: ignore[assignment]
        self._shm.close()
        self._shm.unlink()

    # ------------------------------------------------------------------ the tick
    def _consistent(self, seq_index: int, copy) -> bool:
        hdr = self._v.hdr
        end = None
        while True:
            s1 = int(hdr[seq_index])
            if not s1 & 1:
                copy()
                if int(hdr[seq_index]) == s1:
                    return True
            if end is None:
                end = time.perf_counter() + SPIN_S
            elif time.perf_counter() > end:
                self.torn_reads += 1
                return False

    def snapshot(self, values: np.ndarray, stamps: np.ndarray) -> None:
        v = self._v
        hdr = v.hdr
        end = None
        while True:
            s1 = int(hdr[_SEQ_CAN])         # the sequence words are read here, not in the kernel:
            if not s1 & 1:                  # a compiler may not assume the table changes under it
                copy_pair(v.can_v, v.can_t, values, stamps)
                if int(hdr[_SEQ_CAN]) == s1:
                    copy_pair(values, stamps, self._last_v, self._last_t)
                    return
            if end is None:
                end = time.perf_counter() + SPIN_S
            elif time.perf_counter() > end:
                self.torn_reads += 1
                copy_pair(self._last_v, self._last_t, values, stamps)
                return

    def _mb_positions(self, names: tuple[str, ...]) -> np.ndarray:
        pos = self._mb_pos_cache.get(names)
        if pos is None:
            pos = np.array([self._mb_index[n] for n in names], dtype=np.int64)
            self._mb_pos_cache[names] = pos
        return pos

    def mb_latest_into(self, names: tuple[str, ...], values: np.ndarray, ages: np.ndarray) -> None:
        v = self._v
        lv, lt = self._mb_last_v, self._mb_last_t

        def copy() -> None:
            np.copyto(lv, v.mb_v)
            np.copyto(lt, v.mb_t)

        self._consistent(_SEQ_MB, copy)     # on failure lv/lt may be torn for one signal: keep them anyway
        pos = self._mb_positions(names)
        now = time.monotonic()
        values[:] = lv[pos]
        ages[:] = now - lt[pos]

    def mb_latest(self, name: str) -> tuple[float, float]:
        if name not in self._mb_index:
            self.map.signal(name)         # raises KeyError naming the known signals
        v = np.zeros(1)
        a = np.zeros(1)
        self.mb_latest_into((name,), v, a)
        return float(v[0]), float(a[0])

    def mb_write(self, name: str, value: float) -> None:
        s = self.map.signal(name)
        if not s.writable:
            raise ValueError(f"{name} is read only (access r in the register map)")
        s.encode(value)                   # range check: raises ValueError here, in the caller
        i = self._cmd_index.get(name)
        if i is None:
            raise KeyError(f"{name} is not one of the Modbus commands of this stand: {sorted(self._cmd_index)}")
        self._v.cmd_v[i] = float(value)
        self._v.cmd_seq[i] += 1

    # ------------------------------------------------------------------ inspection
    def counts(self) -> dict[str, int]:
        return {k: int(x) for k, x in zip(INTAKE_COUNTERS, self._v.counts)}

    def bus_stats(self) -> dict[str, int] | None:
        vals = [int(x) for x in self._v.bus]
        if all(x < 0 for x in vals):
            return None
        return {k: x for k, x in zip(BUS_COUNTERS, vals) if x >= 0}

    def mb_stats(self) -> dict[str, Any]:
        v = self._v
        for _ in range(100):
            s1 = int(v.hdr[_SEQ_STATS])
            text = _get_text(v.stats)
            if not s1 & 1 and int(v.hdr[_SEQ_STATS]) == s1:
                break
            time.sleep(0.0005)
        out = json.loads(text) if text else {}
        out.setdefault("round_trips", 0)
        for k in ("timeouts", "exceptions", "reconnects", "connection_errors", "io_errors", "writes_sent",
                  "writes_failed", "writes_queued", "writes_superseded", "out_of_range"):
            out.setdefault(k, 0)
        out.setdefault("connected", False)
        out["torn_reads"] = self.torn_reads
        return out

    def error(self) -> str | None:
        v = self._v
        if v is None:
            return "the wire I/O process was stopped"
        if v.hdr[_STATE] == _FAILED:
            return _get_text(v.err) or "the wire I/O process failed"
        if time.monotonic() - v.meta[_ALIVE] > DEAD_S and v.hdr[_STATE] == _RUNNING:
            if self._proc is not None and not self._proc.is_alive():
                return f"the wire I/O process died (exit code {self._proc.exitcode})"
        return None


# ---------------------------------------------------------------------- the child
def _child(spec: _Spec) -> None:
    """Entry of the ``rig-wire-io`` process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format="rig-wire-io: %(levelname)s %(name)s: %(message)s")
    shm = shared_memory.SharedMemory(name=spec.shm_name)
    v = _views(shm, len(spec.can_signals), len(spec.mb_signals), len(spec.mb_commands))
    poller = None
    bus = None
    try:
        import can

        from drivers.can_codec import CanCodec
        from drivers.modbus_map import load_register_map
        from drivers.modbus_poller import ModbusPoller
        from drivers.can_records import RecordIntake
        from drivers.wire_io import FrameIntake, RangeGuard, WarnLimiter

        if spec.cpus:
            os.sched_setaffinity(0, set(spec.cpus))
        if spec.signal_specs is None:
            codec = CanCodec(spec.dbc_path)
            rmap = load_register_map(spec.map_path).with_transport(**spec.transport)
        else:                              # another stand: its contract was checked by the parent
            codec = CanCodec(spec.dbc_path, spec.signal_specs, required={})
            rmap = load_register_map(spec.map_path, required=()).with_transport(**spec.transport)
        intake = FrameIntake(codec, spec.frames, spec.can_signals)
        filters = None if spec.can_interface in UNFILTERED_INTERFACES else intake.can_filters()
        bus = can.Bus(interface=spec.can_interface, channel=spec.can_channel,
                      can_filters=filters, **spec.can_kwargs)
        guard = RangeGuard.for_register_map(rmap, WarnLimiter(log))     # Modbus values: NaN, out of range
        if guard.names != tuple(spec.mb_signals):
            raise RuntimeError(f"the register map {spec.map_path} changed since the parent loaded it")
        records = (RecordIntake(codec, spec.frames, spec.can_signals, log) if hasattr(bus, "drain_records")
                   else None)                                     # compiled, its kernel loaded now
        poller = ModbusPoller(rmap)
        poller.start()
    except BaseException as exc:  # noqa: BLE001 - reported to the parent through the block
        _put_text(v.err, f"wire I/O process: {type(exc).__name__}: {exc}")
        v.hdr[_STATE] = _FAILED
        if poller is not None:
            poller.stop()
        if bus is not None:
            bus.shutdown()
        del v
        _detach(shm)
        return
    stop = threading.Event()
    service = threading.Thread(target=_service, args=(spec, v, poller, bus, stop, guard), name="wire-io-service",
                               daemon=True)
    v.meta[_ALIVE] = time.monotonic()
    v.hdr[_STATE] = _RUNNING
    service.start()
    hdr, counts = v.hdr, v.counts
    try:
        if records is not None:
            _receive_records(records, v, bus, stop)
        else:
            _receive_messages(v, intake, bus, stop)
    finally:
        stop.set()
        service.join(2.0)
        poller.stop()
        bus.shutdown()
        if hdr[_STATE] == _RUNNING:
            hdr[_STATE] = _STOPPED
        del hdr, counts, v, service
        _detach(shm)


def _receive_messages(v: _Views, intake: Any, bus: Any, stop: threading.Event) -> None:
    """Child's receive loop on any python-can interface: one ``can.Message`` at a time through FrameIntake."""
    import can

    hdr, counts = v.hdr, v.counts
    while not stop.is_set():
        try:
            msg = bus.recv(0.02)
        except (can.CanError, OSError, ValueError) as exc:
            if not stop.is_set():
                _put_text(v.err, f"CAN receive failed: {exc}")
                hdr[_STATE] = _FAILED
            return
        if msg is None:
            continue
        now = time.monotonic()
        hdr[_SEQ_CAN] += 1
        intake.take(msg, now, v.can_v, v.can_t, counts)
        hdr[_SEQ_CAN] += 1


def _receive_records(intake: Any, v: _Views, bus: Any, stop: threading.Event) -> None:
    """Child's receive loop on ``rig_unix``: wait for a datagram, drain them all, one compiled intake
    (:class:`drivers.can_records.RecordIntake`, held to FrameIntake by tests/unit/drivers/test_can_records.py)."""
    import select

    import can

    hdr, counts = v.hdr, v.counts
    waiter = select.poll()
    waiter.register(bus.fileno(), select.POLLIN)
    while not stop.is_set():
        try:
            if not waiter.poll(20):
                continue
            n, _ = bus.drain_records(intake.buf)
        except (can.CanError, OSError, ValueError) as exc:
            if not stop.is_set():
                _put_text(v.err, f"CAN receive failed: {exc}")
                hdr[_STATE] = _FAILED
            return
        if n == 0:
            continue
        now = time.monotonic()
        hdr[_SEQ_CAN] += 1
        intake.take(n, now, v.can_v, v.can_t, counts)
        hdr[_SEQ_CAN] += 1


def _service(spec: _Spec, v: _Views, poller: Any, bus: Any, stop: threading.Event, guard: Any) -> None:
    """Child thread: Modbus table, mailbox, bus counters, statistics, alive stamp; watches for the end."""
    names = tuple(spec.mb_signals)
    vals = np.zeros(len(names))
    ages = np.zeros(len(names))
    lo_t = np.zeros(len(names))
    hi_t = np.zeros(len(names))
    seen = np.zeros(len(spec.mb_commands), dtype=np.int64)
    bus_stats = getattr(bus, "stats", None)
    next_stats = 0.0
    hdr = v.hdr
    while not stop.is_set():
        now = time.monotonic()
        v.meta[_ALIVE] = now
        if hdr[_STOP] or os.getppid() != spec.parent_pid:
            stop.set()
            break
        poller.latest_into(names, vals, ages)      # ages at an instant within [now, after]
        after = time.monotonic()
        np.subtract(now, ages, out=lo_t)
        np.subtract(after, ages, out=hi_t)
        guard.apply(vals, lo_t, hi_t)               # NaN / out of range: not taken, the age grows
        hdr[_SEQ_MB] += 1
        v.mb_v[:] = vals
        v.mb_t[:] = lo_t
        hdr[_SEQ_MB] += 1
        for i, name in enumerate(spec.mb_commands):
            s = int(v.cmd_seq[i])
            if s != seen[i]:
                seen[i] = s
                try:
                    poller.write(name, float(v.cmd_v[i]))
                except (KeyError, ValueError) as exc:   # checked by the parent already
                    log.error("Modbus write %s: %s", name, exc)
        if now >= next_stats:
            next_stats = now + STATS_PERIOD_S
            if callable(bus_stats):
                bs = bus_stats()
                for j, k in enumerate(BUS_COUNTERS):
                    v.bus[j] = int(bs.get(k, -1))
            stats = poller.stats()
            stats["out_of_range"] = guard.count
            hdr[_SEQ_STATS] += 1
            _put_text(v.stats, json.dumps(stats, default=str))
            hdr[_SEQ_STATS] += 1
        stop.wait(SERVICE_PERIOD_S)


def _detach(shm: shared_memory.SharedMemory) -> None:
    """Close the block once no view of it is left (the caller dropped its views)."""
    import gc

    gc.collect()
    try:
        shm.close()
    except BufferError:          # a view is still alive somewhere: leave the mapping to the exit
        log.debug("wire I/O process: shared block still in use at exit")
        shm._mmap = None         # noqa: SLF001 - so that SharedMemory.__del__ does not raise at exit
        shm._buf = None          # noqa: SLF001
