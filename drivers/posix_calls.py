"""``recv``/``send`` on a socket's file descriptor from inside a numba kernel, without waiting.

The tick's wire path is compiled (:mod:`drivers.can_plan`, :mod:`drivers.can_records`); the system
calls around it were the last Python on the way: a ``recv_into`` with its ``BlockingIOError`` costs
4 µs on a quiet host and about 20 µs in the loop of a busy one, where the interpreter runs from a
cold cache after each sleep.  These intrinsics emit a direct call of the C library's ``recv``,
``send`` and ``__errno_location`` (glibc and musl; Linux), so a kernel can drain a socket and
decode what it read in one call.  Unlike a ctypes function pointer they keep the kernel cacheable
(the symbols are resolved when the cached code is loaded).

Each call passes ``MSG_DONTWAIT``: it never blocks, whatever the socket's own mode.  A negative
result means failure, and :func:`errno` gives the reason (``EAGAIN``: nothing queued / no room).
"""
from __future__ import annotations

import errno as _errno_codes
import sys

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["recv_nowait", "send_nowait", "errno", "EAGAIN", "MSG_DONTWAIT", "AVAILABLE"]

MSG_DONTWAIT = 0x40                 #: Linux's value (socket.MSG_DONTWAIT)
EAGAIN = _errno_codes.EAGAIN        #: also EWOULDBLOCK on Linux
#: the intrinsics call Linux's C library by name; elsewhere the callers keep their Python path
AVAILABLE = sys.platform.startswith("linux")

_I32, _I64 = ir.IntType(32), ir.IntType(64)
_PTR = ir.IntType(8).as_pointer()


def _libc_io(name: str):
    """An intrinsic ``name(fd, address, nbytes) -> ssize_t`` with ``MSG_DONTWAIT``."""

    def typer(typingctx, fd, address, nbytes):
        def codegen(context, builder, signature, args):
            fnty = ir.FunctionType(_I64, [_I32, _PTR, _I64, _I32])
            fn = cgutils.get_or_insert_function(builder.module, fnty, name)
            fd_, address_, nbytes_ = args
            return builder.call(fn, [builder.trunc(fd_, _I32), builder.inttoptr(address_, _PTR), nbytes_,
                                     ir.Constant(_I32, MSG_DONTWAIT)])
        return types.int64(types.int64, types.uintp, types.int64), codegen

    typer.__name__ = f"{name}_nowait"
    return intrinsic(typer)


#: ``recv_nowait(fd, address, nbytes)``: bytes read into ``address`` (a datagram's size), or -1
recv_nowait = _libc_io("recv")
#: ``send_nowait(fd, address, nbytes)``: bytes sent (one datagram), or -1
send_nowait = _libc_io("send")


@intrinsic
def errno(typingctx):
    """The calling thread's ``errno`` after a failed call."""
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(_I32.as_pointer(), []),
                                            "__errno_location")
        return builder.sext(builder.load(builder.call(fn, [])), _I64)
    return types.int64(), codegen
