"""The stand emulator's Modbus side: the real pymodbus TCP server serving the register map.

The protocol stack is pymodbus' own ``ModbusTcpServer`` (the one a real
device would be tested against) with its current datastore, one
``SimDevice`` per unit id of the map and one ``SimData`` per signal; its
request handler (sim_hw/modbus_handler.py) answers a decoded request in the same turn of the event loop
(pymodbus' own takes three, through ``call_soon`` and the loop's self-pipe:
a request cost ≈ 200 µs of server time here, ≈ 120 µs so).  The
server runs in a background thread with its own asyncio loop and binds the
address of the map's transport section (127.0.0.1 in the shipped map; a
wildcard address is refused).

The simulation talks to it through a thread-safe API in SI units::

    srv = ModbusServer(load_register_map("config/modbus/a7v_zm44_kes.yaml"))
    srv.start()
    srv.set_measurement("oil/tank_temperature", 313.15)
    enable = srv.get_command("em/enable")          # last value a client wrote
    seq, changed = srv.written_since(0)            # {name: value} written after seq 0
    srv.stop()

Every request passes one gatekeeper (the server's ``trace_pdu`` hook) before
it reaches the datastore; it enforces the map like a real device would:

* reads of addresses the map does not declare → exception 02 ILLEGAL DATA ADDRESS;
* writes to anything not declared ``rw`` (read-only holding registers, input
  registers and discrete inputs — which no write function code reaches —,
  unmapped addresses, coils the map does not declare writable), or covering
  only part of a value (half a float32) → 02, and a write that covers a
  writable value and anything else is refused as a whole; values outside
  the range, NaN, and a single-coil write (05) whose value is neither
  0x0000 nor 0xFF00 → 03 ILLEGAL DATA VALUE (pymodbus itself would take any
  non-zero value as ON: the raw request is checked through the server's
  ``trace_packet`` hook);
* a refused request changes nothing (no register, no callback, no
  ``write_seq``); refusals are counted (``writes_refused``, ``exception_XX``);
* 23 (read/write multiple registers, holding registers) is checked as a read
  and a write of 16, the read first: either part refused refuses the request,
  and nothing is written;
* function codes other than 01-06, 15, 16, 23 and 43 → 01 ILLEGAL FUNCTION;
* unit ids not in the map → 0B GATEWAY TARGET DEVICE FAILED TO RESPOND.

Fault switches (thread-safe, take effect on the next request):
:meth:`ModbusServer.silence` drops every request unanswered (the client
times out, the TCP connection stays up like a gateway whose RS-485 side is
dead); :meth:`ModbusServer.exception` answers every request with an exception
code and executes nothing.

Not modelled: RS-485 timing and character gaps, per-unit silence (all units
fall silent together), broadcast writes, function codes 07/08/11/12/17/20-22/24,
device-side ramps or write-to-read-back delays.
"""
from __future__ import annotations

import asyncio
import ipaddress
import logging
import struct
import threading
from collections import Counter
from typing import Callable, Mapping, Sequence

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusException
from pymodbus.pdu import ExceptionResponse, ModbusPDU
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.modbus_map import TABLES, MappedSignal, RegisterMap
from foundation.errors import ConfigError, DriverError
from foundation.units import to_si
from sim_hw.modbus_handler import TcpServer

__all__ = ["ModbusServer", "ExcCodes"]

log = logging.getLogger(__name__)

#: read function code -> table; also used for the emulator's own datastore updates
_READ_FC = {1: "coil", 2: "discrete_input", 3: "holding", 4: "input"}
_WRITE_FC = {5: "coil", 15: "coil", 6: "holding", 16: "holding"}
_PASS_FC = {43}  # read device identification: no data tables involved
_FC_READ_WRITE = 23                       # read/write multiple registers: holding, the write first
_MBAP_FC5 = struct.Struct(">HHHBBHH")   # MBAP header + write single coil: tid, proto, len, unit, fc, addr, value
_COIL_VALUES = (0x0000, 0xFF00)          # the only values a write single coil may carry

WriteCallback = Callable[[str, float], None]


class _Refusal(ModbusPDU):
    """Stands in for a refused request: the handler's datastore step returns the exception."""

    def __init__(self, request: ModbusPDU, code: int) -> None:
        super().__init__(dev_id=request.dev_id, transaction_id=request.transaction_id)
        self.function_code = request.function_code
        self.code = code

    async def datastore_update(self, context: object, device_id: int) -> ModbusPDU:
        return ExceptionResponse(self.function_code, self.code, device_id=device_id,
                                 transaction=self.transaction_id)


class ModbusServer:
    """Serve a register map over Modbus TCP with fault switches.

    Args:
        register_map: The map (its transport gives host and port).
        port: Override the map's port; ``0`` picks a free port (see :attr:`address`).

    Raises:
        ConfigError: The transport host is a wildcard address (0.0.0.0, ::).
    """

    def __init__(self, register_map: RegisterMap, *, port: int | None = None) -> None:
        self.map = register_map
        host = register_map.transport.host
        if ipaddress.ip_address(host).is_unspecified:
            raise ConfigError(register_map.source or "<register map>", None, "transport.host",
                              f"the emulator binds one interface, not the wildcard {host}")
        self._bind = (host, register_map.transport.port if port is None else port)
        self._signals = register_map.signals
        self._index: dict[tuple[int, str], dict[int, MappedSignal]] = {}
        for s in self._signals.values():
            table = self._index.setdefault((s.unit_id, s.table), {})
            for a in range(s.address, s.end):
                table[a] = s
        self._units = set(register_map.unit_ids())
        self._lock = threading.Lock()
        self._regs: dict[str, list[int] | list[bool]] = {}
        self._si: dict[str, float] = {}
        for s in self._signals.values():
            regs = (s.encode(to_si(s.initial, s.unit, s.si_unit)) if s.initial is not None
                    else ([False] if s.is_bit else [0] * s.count))
            self._regs[s.name], self._si[s.name] = regs, s.decode(regs)
        self._callbacks: list[WriteCallback] = []
        self._seq = 0
        self._written: dict[str, tuple[int, float]] = {}
        self._silent = False
        self._exc_code = 0
        self._stats: Counter[str] = Counter()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: TcpServer | None = None
        self._thread: threading.Thread | None = None
        self._address: tuple[str, int] | None = None
        self._raw = b""     # the request bytes the next trace_pdu call decodes (see _packet)

    # ------------------------------------------------------------------ lifecycle
    @property
    def address(self) -> tuple[str, int]:
        """``(host, port)`` actually bound (after :meth:`start`)."""
        if self._address is None:
            raise RuntimeError("the server is not running")
        return self._address

    @property
    def running(self) -> bool:
        """Whether the server thread is serving."""
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout: float = 10.0) -> None:
        """Start the server thread and wait until it listens (idempotent).

        Raises:
            DriverError: The address cannot be bound (in use, not local).
        """
        if self.running:
            return
        ready = threading.Event()
        failure: list[BaseException] = []
        self._thread = threading.Thread(target=self._run, args=(ready, failure),
                                        name=f"modbus-server-{self._bind[1]}", daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise DriverError(f"Modbus server on {self._bind[0]}:{self._bind[1]} did not start "
                              f"within {timeout:g} s")
        if failure:
            self._thread.join(timeout)
            self._thread = None
            raise DriverError(f"Modbus server cannot listen on {self._bind[0]}:{self._bind[1]}: "
                              f"{failure[0]}") from failure[0]
        log.info("Modbus server listening on %s:%d (units %s)", *self._address,  # type: ignore[misc]
                 sorted(self._units))

    def stop(self, timeout: float = 5.0) -> None:
        """Close the listener and all connections, end the thread (idempotent)."""
        thread, loop = self._thread, self._loop
        if thread is None or loop is None:
            return
        if thread.is_alive() and loop.is_running():
            try:
                asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(timeout)
            except Exception as exc:  # noqa: BLE001 - a failed shutdown still ends the loop
                log.warning("Modbus server shutdown: %r", exc)
                loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout)
        self._thread = self._loop = self._server = None
        self._address = None

    def __enter__(self) -> "ModbusServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self, ready: threading.Event, failure: list[BaseException]) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._listen())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            failure.append(exc)
            ready.set()
            loop.close()
            self._loop = None
            return
        ready.set()
        try:
            loop.run_forever()
        finally:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for task in pending:
                task.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.close()

    async def _listen(self) -> None:
        with self._lock:
            devices = [self._device(unit) for unit in sorted(self._units)]
        self._server = TcpServer(devices, address=self._bind, trace_pdu=self._gate,
                                       trace_packet=self._packet, trace_connect=self._on_connect)
        await self._server.serve_forever(background=True)
        sock = self._server.transport.sockets[0]  # type: ignore[union-attr]
        self._address = tuple(sock.getsockname()[:2])  # type: ignore[assignment]

    async def _shutdown(self) -> None:
        if self._server is not None:
            await self._server.shutdown()
        asyncio.get_running_loop().call_soon(asyncio.get_running_loop().stop)

    def _device(self, unit: int) -> SimDevice:
        """One SimDevice with four separate tables (coils and inputs addressed by bit)."""
        blocks: dict[str, list[SimData]] = {t: [] for t in TABLES}
        for s in self._signals.values():
            if s.unit_id == unit:
                kind = DataType.BITS if s.is_bit else DataType.REGISTERS
                blocks[s.table].append(SimData(s.address, values=list(self._regs[s.name]), datatype=kind))
        for t in TABLES:  # pymodbus needs a non-empty block; the gate refuses these addresses
            if not blocks[t]:
                blocks[t].append(SimData(0, values=[False], datatype=DataType.BITS)
                                 if t in ("coil", "discrete_input") else SimData(0))
        return SimDevice(unit, simdata=tuple(blocks[t] for t in TABLES))  # type: ignore[arg-type]

    # ------------------------------------------------------------------ simulation API
    def set_measurement(self, name: str, si_value: float) -> None:
        """Publish a value (saturated to the register's range, like a sensor).

        Never blocks on the network; the value is served from the next
        request the server loop handles (see :meth:`flush`).

        Raises:
            KeyError: The name is not in the map.
            ValueError: The value is not a finite number.
        """
        self.set_measurements({name: si_value})

    def set_measurements(self, values: Mapping[str, float]) -> None:
        """Publish several values at once (one hop to the server loop)."""
        updates: list[tuple[MappedSignal, list[int] | list[bool]]] = []
        for name, value in values.items():
            s = self._signals.get(name) or self.map.signal(name)     # (the map's KeyError lists them)
            v = float(value)
            if v != v or v in (float("inf"), float("-inf")):
                raise ValueError(f"{name}: {value!r} is not a finite number")
            clamped = s.clamp(v)
            if clamped != v:
                self._count("saturated")
            updates.append((s, s.encode(clamped)))
        with self._lock:
            for s, regs in updates:
                self._regs[s.name], self._si[s.name] = regs, s.decode(regs)
            loop = self._loop
            if loop is not None and loop.is_running():
                coro = self._store(updates)
                try:
                    asyncio.run_coroutine_threadsafe(coro, loop)
                except RuntimeError:  # the loop closed meanwhile: served again from _regs on start
                    coro.close()

    async def _store(self, updates: Sequence[tuple[MappedSignal, list[int] | list[bool]]]) -> None:
        server = self._server
        if server is None:
            return
        for s, regs in updates:
            fc = next(fc for fc, t in _READ_FC.items() if t == s.table)
            await server.async_setValues(s.unit_id, fc, s.address, list(regs))  # type: ignore[arg-type]

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until every value set so far is in the served datastore."""
        loop = self._loop
        if loop is not None and loop.is_running():
            asyncio.run_coroutine_threadsafe(asyncio.sleep(0), loop).result(timeout)

    def value(self, name: str) -> float:
        """Current SI value of any signal as served (after quantisation)."""
        self.map.signal(name)
        with self._lock:
            return self._si[name]

    def get_command(self, name: str) -> float:
        """Current SI value of a writable (rw) signal: the last value a client wrote.

        Raises:
            KeyError: Not in the map.
            ValueError: The signal is read only.
        """
        if not self.map.signal(name).writable:
            raise ValueError(f"{name} is read only, not a command")
        return self.value(name)

    def on_write(self, callback: WriteCallback) -> None:
        """Call ``callback(name, si_value)`` for every value a client writes.

        The callback runs on the server thread when the write is accepted
        (just before it is stored); it must be quick and must not block.
        """
        self._callbacks.append(callback)

    @property
    def write_seq(self) -> int:
        """Number of values written by clients so far."""
        return self._seq

    def written_since(self, seq: int) -> tuple[int, dict[str, float]]:
        """Signals clients wrote after sequence number ``seq``.

        Returns:
            ``(current_seq, {name: newest SI value})``; pass ``current_seq``
            next time to get only newer writes.
        """
        with self._lock:
            return self._seq, {n: v for n, (q, v) in self._written.items() if q > seq}

    # ------------------------------------------------------------------ fault switches
    def silence(self, on: bool = True) -> None:
        """Stop (on) or resume (off) answering: requests are dropped, clients time out."""
        self._silent = bool(on)
        log.info("Modbus server silence %s", "on" if on else "off")

    def exception(self, on: bool = True, code: int = ExcCodes.DEVICE_FAILURE) -> None:
        """Answer every request with exception ``code`` (on) or serve normally (off)."""
        if on:
            self._exc_code = int(ExcCodes(code))
        else:
            self._exc_code = 0
        log.info("Modbus server exception mode %s", f"on (code {code})" if on else "off")

    def stats(self) -> dict[str, int]:
        """Counters: ``requests``, ``dropped`` (silence), ``exception_XX`` (answers by
        exception code), ``writes``, ``writes_refused``, ``saturated``, ``connections``."""
        with self._lock:
            return dict(self._stats)

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._stats[key] += n

    # ------------------------------------------------------------------ server thread
    def _on_connect(self, connected: bool) -> None:
        self._count("connections" if connected else "disconnections")

    def _packet(self, sending: bool, data: bytes) -> bytes:
        """pymodbus trace_packet hook: keep the head of the received bytes for :meth:`_coil_value_ok`.

        pymodbus calls it with the buffered request bytes, decodes the first
        frame and calls :meth:`_gate` with it in the same synchronous step
        (no other connection runs in between on the server's loop).
        """
        if not sending:
            self._raw = bytes(data[:_MBAP_FC5.size])
        return data

    def _coil_value_ok(self, pdu: ModbusPDU) -> bool:
        """Whether a write single coil request carried 0x0000 or 0xFF00 on the wire (False if unsure)."""
        raw = self._raw
        if len(raw) < _MBAP_FC5.size:
            return False
        tid, _proto, _n, unit, fc, address, value = _MBAP_FC5.unpack(raw)
        return ((tid, unit, fc, address) == (pdu.transaction_id, pdu.dev_id, 5, pdu.address)
                and value in _COIL_VALUES)

    def _gate(self, sending: bool, pdu: ModbusPDU) -> ModbusPDU | None:
        """pymodbus trace_pdu hook: fault switches and the map's access rules."""
        if sending:
            return pdu
        self._count("requests")
        if self._silent:
            self._count("dropped")
            return None  # no request to handle: no response is sent
        code = self._exc_code or self._check(pdu)
        if code:
            self._count(f"exception_{code:02x}")
            return _Refusal(pdu, code)
        return pdu

    def _check(self, pdu: ModbusPDU) -> int:
        """0 if the request is allowed, else the exception code to answer with (an allowed write is
        committed here: registers, ``write_seq``, callbacks)."""
        fc = pdu.function_code
        if fc in _PASS_FC:
            return 0
        if pdu.dev_id not in self._units:
            return ExcCodes.GATEWAY_NO_RESPONSE
        if fc in _READ_FC:
            return self._check_read(pdu.dev_id, _READ_FC[fc], pdu.address, pdu.count)
        if fc == _FC_READ_WRITE:                # the read is checked first: a refusal writes nothing
            regs = list(pdu.write_registers)
            if not regs or pdu.write_byte_count != 2 * len(regs) or pdu.write_count != len(regs) or (
                    getattr(pdu, "_payload_byte_count", None) not in (None, 2 * len(regs))):
                return ExcCodes.ILLEGAL_VALUE
            return (self._check_read(pdu.dev_id, "holding", pdu.read_address, pdu.read_count)
                    or self._check_write(pdu, "holding", pdu.write_address, regs))
        if fc not in _WRITE_FC:
            return ExcCodes.ILLEGAL_FUNCTION
        values: list = list(pdu.bits if fc in (5, 15) else pdu.registers)
        n = 1 if fc in (5, 6) else pdu.count
        if len(values) < n:
            return ExcCodes.ILLEGAL_VALUE
        return self._check_write(pdu, _WRITE_FC[fc], pdu.address, values[:n])

    def _check_read(self, unit: int, table_name: str, start: int, count: int) -> int:
        table = self._index.get((unit, table_name), {})
        ok = all(a in table for a in range(start, start + count))
        return 0 if ok and count > 0 else ExcCodes.ILLEGAL_ADDRESS

    def _check_write(self, pdu: ModbusPDU, table_name: str, start: int, values: list) -> int:
        """A write of ``values`` from ``start``: every address of a writable value, whole values, in range;
        committed if so."""
        n = len(values)
        table = self._index.get((pdu.dev_id, table_name), {})
        targets: dict[str, MappedSignal] = {}
        for a in range(start, start + n):
            s = table.get(a)
            if s is None or not s.writable or s.address < start or s.end > start + n:
                self._count("writes_refused")
                return ExcCodes.ILLEGAL_ADDRESS
            targets[s.name] = s
        if pdu.function_code == 5 and not self._coil_value_ok(pdu):
            self._count("writes_refused")
            return ExcCodes.ILLEGAL_VALUE
        decoded = []
        for s in targets.values():
            regs = values[s.address - start:s.end - start]
            try:
                si = s.decode(regs)
            except (ValueError, ModbusException):
                si = float("nan")
            if not s.in_range(si):
                self._count("writes_refused")
                return ExcCodes.ILLEGAL_VALUE
            decoded.append((s, regs, si))
        self._commit(decoded)
        return 0

    def _commit(self, decoded: list[tuple[MappedSignal, list, float]]) -> None:
        with self._lock:
            for s, regs, si in decoded:
                self._seq += 1
                self._regs[s.name], self._si[s.name] = regs, si
                self._written[s.name] = (self._seq, si)
                self._stats["writes"] += 1
        for s, _, si in decoded:
            for cb in self._callbacks:
                try:
                    cb(s.name, si)
                except Exception:  # noqa: BLE001 - a broken callback must not kill the server
                    log.exception("Modbus write callback failed for %s", s.name)
