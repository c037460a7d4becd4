"""The controller's Modbus side: a poller thread with a latest-value table.

:class:`ModbusPoller` owns one pymodbus ``ModbusTcpClient`` in its own
thread.  It polls every register of the map at the register's poll period
(adjacent registers of one unit, table and period are read in one request),
keeps the newest SI value of every signal with the time it arrived, and
sends queued writes first in each cycle.  The real-time loop only ever calls
:meth:`~ModbusPoller.latest` and :meth:`~ModbusPoller.write`, which take a
lock for a few microseconds and never touch the network::

    poller = ModbusPoller(load_register_map("config/modbus/a7v_zm44_kes.yaml"))
    poller.start()
    value, age_s = poller.latest("oil/tank_temperature")   # (nan, inf) until first read
    poller.write("valve/px10_reverse", 1.0)            # newest value per signal wins
    poller.stats()                                     # round trips, timeouts, rtt p50/p99 ...
    poller.stop()

Failure handling: every request is bounded by ``transport.timeout_s`` (no
pymodbus retries, so one timeout is one request).  A timeout or a broken
connection closes the socket (a late answer can then never be taken for the
next request's) and the poller reconnects after a back-off that starts at
``reconnect_min_s`` and doubles up to ``reconnect_max_s`` until a request
succeeds again.  A write that was not answered is sent again after the
reconnect unless a newer value has been queued; a write answered with a
Modbus exception is dropped and counted.  Timeouts, exceptions and
reconnects are counted and logged (the first of a streak at WARNING, the
rest at DEBUG, the recovery at INFO).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.pdu import ModbusPDU

from drivers.modbus_map import MappedSignal, RegisterMap

__all__ = ["ModbusPoller"]

log = logging.getLogger(__name__)

_MAX_COUNT = {"coil": 2000, "discrete_input": 2000, "holding": 125, "input": 125}


@dataclass
class _ReadGroup:
    """Adjacent signals read with one request."""

    unit_id: int
    table: str
    address: int
    count: int
    period_s: float
    signals: list[MappedSignal] = field(default_factory=list)
    due: float = 0.0


def plan_reads(register_map: RegisterMap) -> list[_ReadGroup]:
    """Group the map's signals into as few read requests as the gaps allow.

    Signals are merged only if they are strictly adjacent (a read across a gap
    would be refused by a device that does not declare the gap), in the same
    unit and table and with the same poll period.
    """
    keyed = sorted(register_map.signals.values(),
                   key=lambda s: (s.unit_id, s.table, s.poll_period_s, s.address))
    groups: list[_ReadGroup] = []
    for s in keyed:
        g = groups[-1] if groups else None
        if (g is not None and (g.unit_id, g.table, g.period_s) == (s.unit_id, s.table, s.poll_period_s)
                and g.address + g.count == s.address and g.count + s.count <= _MAX_COUNT[s.table]):
            g.count += s.count
            g.signals.append(s)
        else:
            groups.append(_ReadGroup(s.unit_id, s.table, s.address, s.count, s.poll_period_s, [s]))
    return groups


class ModbusPoller:
    """Poll a register map over Modbus TCP in a background thread.

    Args:
        register_map: The map; its transport gives host, port, timeout and back-off.
        rtt_window: Number of recent round trips kept for the p50/p99 figures.
    """

    def __init__(self, register_map: RegisterMap, *, rtt_window: int = 2048) -> None:
        self.map = register_map
        self._names = frozenset(register_map.signals)
        self._t = register_map.transport
        self._groups = plan_reads(register_map)
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[float, float]] = {}
        #: the same newest values as arrays, for a compiled reader in another thread (:meth:`table`)
        self.table_names = tuple(register_map.signals)
        self._table_pos = {n: i for i, n in enumerate(self.table_names)}
        self.table_v = np.full(len(self.table_names), math.nan)
        self.table_t = np.full(len(self.table_names), -math.inf)
        self.table_seq = np.zeros(1, dtype=np.int64)
        self._pending: dict[str, tuple[MappedSignal, list, int]] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client: ModbusTcpClient | None = None
        self._connected = False
        self._ever_connected = False
        self._backoff = self._t.reconnect_min_s
        self._rtts: deque[float] = deque(maxlen=rtt_window)
        self._last_rtt = math.nan
        self._n: Counter[str] = Counter()
        self._exc_codes: Counter[int] = Counter()
        self._streak: Counter[str] = Counter()

    # ------------------------------------------------------------------ public API
    def start(self) -> None:
        """Start the poller thread (idempotent).  Connecting happens in the thread."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._client = ModbusTcpClient(self._t.host, port=self._t.port, timeout=self._t.timeout_s,
                                       retries=0, name="rig-poller")
        self._thread = threading.Thread(target=self._run, name="modbus-poller", daemon=True)
        self._thread.start()

    def stop(self, timeout: float | None = None) -> None:
        """Stop the thread and close the connection (idempotent).

        Args:
            timeout: Longest wait for the thread; default: one request timeout plus 2 s.
        """
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        self._wake.set()
        thread.join(self._t.timeout_s + 2.0 if timeout is None else timeout)
        if thread.is_alive():
            log.warning("Modbus poller thread did not stop in time")
            return
        self._thread = None
        if self._client is not None:
            self._client.close()
        self._connected = False

    def __enter__(self) -> "ModbusPoller":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def latest(self, name: str) -> tuple[float, float]:
        """Newest SI value of a signal and its age in seconds.

        Returns:
            ``(value, age_s)``; ``(nan, inf)`` if the signal was never read.

        Raises:
            KeyError: The name is not in the map.
        """
        if name not in self._names:      # the map's own lookup goes through pydantic: too slow per tick
            self.map.signal(name)        # raises KeyError naming the known signals
        with self._lock:
            entry = self._latest.get(name)
        if entry is None:
            return math.nan, math.inf
        return entry[0], time.monotonic() - entry[1]

    def latest_into(self, names: tuple[str, ...], values: "np.ndarray", ages: "np.ndarray") -> None:
        """Newest values and ages of several signals in one lock (for a tick); (nan, inf) if never read."""
        now = time.monotonic()
        with self._lock:
            for i, name in enumerate(names):
                entry = self._latest.get(name)
                if entry is None:
                    values[i], ages[i] = math.nan, math.inf
                else:
                    values[i], ages[i] = entry[0], now - entry[1]

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(seq, values, stamps)``: the newest SI value and arrival stamp [s, ``time.monotonic``] of
        every signal of the map (order :attr:`table_names`; NaN and -inf before the first read),
        written by the poller's thread with ``seq[0]`` odd while it writes.  A reader that holds the
        GIL throughout (a numba kernel) and sees ``seq[0]`` even reads one consistent table without
        the lock (:meth:`drivers.wire_io.RangeGuard.take_table`)."""
        return self.table_seq, self.table_v, self.table_t

    def write(self, name: str, si_value: float) -> None:
        """Queue a write; returns at once.  A newer value for the same signal replaces it.

        Raises:
            KeyError: The name is not in the map.
            ValueError: The signal is read only, or the value is outside its range.
        """
        s = self.map.signal(name)
        if not s.writable:
            raise ValueError(f"{name} is read only (access r in the register map)")
        values = s.encode(si_value)
        with self._lock:
            self._n["writes_queued"] += 1
            if name in self._pending:
                self._n["writes_superseded"] += 1
            self._pending[name] = (s, values, self._n["writes_queued"])
        self._wake.set()

    def pending_writes(self) -> int:
        """Number of signals with a write not yet acknowledged."""
        with self._lock:
            return len(self._pending)

    def stats(self) -> dict[str, Any]:
        """Counters and round-trip figures.

        Returns:
            ``round_trips`` (answered requests), ``timeouts``, ``exceptions``
            (Modbus exception responses, by code in ``exception_codes``),
            ``reconnects`` (connections re-established after a loss),
            ``connection_errors``, ``io_errors``, ``writes_sent``,
            ``writes_failed``, ``writes_queued``, ``writes_superseded``,
            ``connected``, ``last_rtt_s``, ``rtt_p50_s``, ``rtt_p99_s`` and
            ``rtt_samples`` (over the last ``rtt_window`` round trips).
        """
        with self._lock:
            rtts = sorted(self._rtts)
            out: dict[str, Any] = {k: self._n[k] for k in (
                "round_trips", "timeouts", "exceptions", "reconnects", "connection_errors",
                "io_errors", "writes_sent", "writes_failed", "writes_queued", "writes_superseded")}
            out["exception_codes"] = dict(self._exc_codes)
            out["last_rtt_s"] = self._last_rtt
        out["connected"] = self._connected
        out["rtt_samples"] = len(rtts)
        out["rtt_p50_s"] = _quantile(rtts, 0.50)
        out["rtt_p99_s"] = _quantile(rtts, 0.99)
        return out

    # ------------------------------------------------------------------ poller thread
    def _run(self) -> None:
        now = time.monotonic()
        for g in self._groups:
            g.due = now
        while not self._stop.is_set():
            if not self._connected and not self._connect():
                self._stop.wait(self._next_backoff())
                continue
            self._wake.clear()
            if self._flush_writes() and self._poll_due():
                nxt = min(g.due for g in self._groups) if self._groups else time.monotonic() + 1.0
                self._wake.wait(max(0.0, nxt - time.monotonic()))
            elif not self._connected:
                self._stop.wait(self._next_backoff())

    def _connect(self) -> bool:
        assert self._client is not None
        if self._client.connect():
            self._connected = True
            with self._lock:
                if self._ever_connected:
                    self._n["reconnects"] += 1
            if self._ever_connected:
                log.info("Modbus reconnected to %s:%d", self._t.host, self._t.port)
            self._ever_connected = True
            return True
        with self._lock:
            self._n["connection_errors"] += 1
        self._note("connect", f"cannot connect to {self._t.host}:{self._t.port}")
        return False

    def _next_backoff(self) -> float:
        delay = self._backoff
        self._backoff = min(self._backoff * 2.0, self._t.reconnect_max_s)
        return delay

    def _drop(self) -> None:
        assert self._client is not None
        self._client.close()
        self._connected = False

    def _flush_writes(self) -> bool:
        """Send queued writes; False if the connection was lost on the way."""
        with self._lock:
            pending, self._pending = self._pending, {}
        items = list(pending.items())
        for i, (name, (s, values, seq)) in enumerate(items):
            c = self._client
            assert c is not None
            if s.table == "coil":
                rsp = self._call(c.write_coil, s.address, bool(values[0]), device_id=s.unit_id)
            elif s.count == 1:
                rsp = self._call(c.write_register, s.address, int(values[0]), device_id=s.unit_id)
            else:
                rsp = self._call(c.write_registers, s.address, list(values), device_id=s.unit_id)
            if rsp is None and not self._connected:
                with self._lock:  # requeue what was not acknowledged, unless superseded
                    for n, item in items[i:]:
                        self._pending.setdefault(n, item)
                return False
            with self._lock:
                self._n["writes_sent" if rsp is not None else "writes_failed"] += 1
            if rsp is None:
                log.warning("Modbus write of %s refused by the device", name)
        return True

    def _poll_due(self) -> bool:
        """Read every group that is due; False if the connection was lost."""
        for g in self._groups:
            now = time.monotonic()
            if g.due > now:
                continue
            c = self._client
            assert c is not None
            fn = {"coil": c.read_coils, "discrete_input": c.read_discrete_inputs,
                  "holding": c.read_holding_registers, "input": c.read_input_registers}[g.table]
            rsp = self._call(fn, g.address, count=g.count, device_id=g.unit_id)
            g.due += g.period_s
            if g.due <= time.monotonic():  # fell behind (stall, timeouts): skip, do not burst
                g.due = time.monotonic() + g.period_s
            if rsp is None:
                if not self._connected:
                    return False
                continue
            stamp = time.monotonic()
            data = rsp.bits if g.table in ("coil", "discrete_input") else rsp.registers
            decoded = []
            for s in g.signals:
                off = s.address - g.address
                try:
                    decoded.append((s.name, s.decode(data[off:off + s.count])))
                except (ValueError, IndexError, ModbusException) as exc:
                    with self._lock:
                        self._n["io_errors"] += 1
                    log.warning("Modbus: cannot decode %s from %r: %s", s.name, data, exc)
            with self._lock:
                seq, pos, tv, tt = self.table_seq, self._table_pos, self.table_v, self.table_t
                seq[0] += 1                          # odd: the table is being written
                for name, value in decoded:
                    self._latest[name] = (value, stamp)
                    tv[pos[name]], tt[pos[name]] = value, stamp
                seq[0] += 1
        return True

    def _call(self, fn: Any, *args: Any, **kwargs: Any) -> ModbusPDU | None:
        """One request: the response, or None (exception response, timeout, lost connection)."""
        t0 = time.perf_counter()
        try:
            rsp = fn(*args, **kwargs)
        except ModbusIOException as exc:
            kind = "timeouts" if "No response" in str(exc) else "io_errors"
            self._fail(kind, f"{fn.__name__}{args}: {exc}")
            return None
        except (ConnectionException, ModbusException, OSError) as exc:
            self._fail("connection_errors", f"{fn.__name__}{args}: {exc}")
            return None
        rtt = time.perf_counter() - t0
        with self._lock:
            self._n["round_trips"] += 1
            self._rtts.append(rtt)
            self._last_rtt = rtt
        self._backoff = self._t.reconnect_min_s
        if rsp.isError():
            code = int(getattr(rsp, "exception_code", 0))
            with self._lock:
                self._n["exceptions"] += 1
                self._exc_codes[code] += 1
            self._note("exceptions", f"exception {code:#04x} for {fn.__name__}{args} {kwargs}")
            return None
        self._recovered()
        return rsp

    def _fail(self, kind: str, text: str) -> None:
        with self._lock:
            self._n[kind] += 1
        self._note(kind, text)
        self._drop()

    def _note(self, kind: str, text: str) -> None:
        self._streak[kind] += 1
        if self._streak[kind] == 1:
            log.warning("Modbus %s: %s", kind.rstrip("s"), text)
        else:
            log.debug("Modbus %s (%d in a row): %s", kind.rstrip("s"), self._streak[kind], text)

    def _recovered(self) -> None:
        if self._streak:
            log.info("Modbus recovered after %s", ", ".join(f"{n} {k}" for k, n in self._streak.items()))
            self._streak.clear()


def _quantile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank quantile of sorted values (nan if empty)."""
    if not sorted_values:
        return math.nan
    k = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return sorted_values[k]
