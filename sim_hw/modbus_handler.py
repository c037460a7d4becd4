"""pymodbus' TCP server with a request handler that answers in the turn of the event loop that decoded the request.

pymodbus (3.16) hands a decoded request to ``call_soon``, which hands it to ``run_coroutine_threadsafe``
(a write to the loop's self-pipe), which starts a task: three turns of the event loop, and a system call,
per request.  :class:`TcpServer` is ``ModbusTcpServer`` with :class:`_Handler` for every connection; the
protocol, the framer, the datastore and the trace hooks are pymodbus' own.
"""
from __future__ import annotations

import asyncio

from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ModbusIOException
from pymodbus.pdu import ExceptionResponse, ModbusPDU
from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler

__all__ = ["TcpServer"]


async def _finish(coro, waited) -> None:
    """Run the rest of a coroutine whose first step (driven by hand) waited on ``waited`` (a future, or
    None for a bare yield), as a task would: resume it each time what it waits on is done."""
    while True:
        if waited is None:
            await asyncio.sleep(0)
        else:
            waited._asyncio_future_blocking = False     # taken, as a task takes what a coroutine yields
            try:
                await waited
            except BaseException:  # noqa: BLE001 - the coroutine sees the outcome when it is resumed
                pass
        try:
            waited = coro.send(None)
        except StopIteration:
            return


class _Handler(ServerRequestHandler):
    """pymodbus' request handler, answering in the step that decoded the request.

    pymodbus hands a decoded request to ``call_soon``, which hands it to ``run_coroutine_threadsafe``
    (the loop's self-pipe), which starts a task: three turns of the event loop per request.  Here the
    request's coroutine is driven at once; the register datastore never waits, so the answer is written
    before the loop turns again.  A coroutine that does wait continues as a task (:func:`_finish`).
    """

    def handle_later(self, pdu: ModbusPDU, addr: tuple | None) -> None:
        coro = self.handle_request(pdu, addr)
        try:
            waited = coro.send(None)
        except StopIteration:
            return
        self.loop.create_task(_finish(coro, waited))

    def callback_data(self, data: bytes, addr: tuple | None = None) -> int:
        """As pymodbus' own (3.16), with each decoded request answered at once instead of after ``call_soon``."""
        used_len, tot_len = 0, len(data)
        while used_len < tot_len:
            try:
                new_len = super(ServerRequestHandler, self).callback_data(data[used_len:], addr)
            except ModbusIOException as exc:
                self.server_send(ExceptionResponse(0x00 if exc.fcode is None else exc.fcode,
                                                   exception_code=ExcCodes.ILLEGAL_FUNCTION,
                                                   device_id=exc.dev_id, transaction=exc.transaction_id), addr)
                new_len = exc.used_len
            used_len += new_len
            if self.last_pdu:
                self.handle_later(self.last_pdu, self.last_addr)
            if not new_len:
                break
        return used_len


class TcpServer(ModbusTcpServer):
    """pymodbus' TCP server with :class:`_Handler` for every connection."""

    def callback_new_connection(self):
        return _Handler(self, self.trace_packet, self.trace_pdu, self.trace_connect)
