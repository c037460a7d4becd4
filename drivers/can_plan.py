"""Compiled CAN frame codec: a DBC's frames as flat tables and numba kernels, bit for bit :class:`CanCodec`.

:class:`CanPlan` is built once at set-up from a loaded
:class:`~drivers.can_codec.CanCodec` (cantools' parse ``codec.db`` and the
codec's :class:`~drivers.can_codec.CanSignal` records; the DBC text is never
read again) and a *layout*: an ordered tuple of canonical signal names, so
that a float64 vector holds signal ``layout[i]`` at index ``i``.  The plan
flattens every frame of the DBC into three int64/float64 tables (columns
below) that the ``@njit`` kernels take as arguments:

* :func:`pack_frame` -- command vector [SI] + rolling counter -> the frame's
  data bytes in a preallocated uint8 buffer at an offset (several frames can
  share one buffer; :func:`pack_frames` packs a list of them);
* :func:`unpack_frame` -- data bytes -> each accepted signal's SI value at its
  vector index, a per-signal refusal flag (NaN or more than half a bit
  outside the DBC range: the rule of ``FrameIntake.take`` and the stand
  emulator; a refused signal is not written), and the counter;
  :func:`unpack_frames` does a batch, id lookup included;
* :func:`decode_frame` -- the unchecked decode of every signal (as
  ``CanCodec.decode``), :func:`find_frame` -- arbitration id -> frame index
  (binary search over a sorted key table).

The kernels allocate nothing (``_nrt=False``), raise nothing, and return codes
(``PACK_OK``, the offending signal's row, ``WRONG_LENGTH`` ...).
:meth:`CanPlan.encode`, :meth:`CanPlan.decode` and :meth:`CanPlan.unpack_into`
wrap them for tests and set-up (dicts, bytes, exceptions; not thread-safe,
they share scratch buffers).

Exactness.  Results are bit for bit those of ``CanCodec.encode`` /
``CanCodec.decode`` (tests/unit/drivers/test_can_plan.py): the same range
check in DBC units (``lo - tol <= x <= hi + tol``, clamped to ``[lo, hi]``),
the same float operations in the same order, cantools' rounding (Python
``round``: half to even = ``np.rint``), IEEE float32 by the C cast bitstruct
uses.  That is why SI <-> raw is kept as two affine stages, the DBC's
``raw * scale + offset`` (DBC unit) and then the unit's ``* si_scale +
si_offset``: one fused map would round differently in the last bit.

Units.  Vectors are in the SI units of the signal table
(``CanSignal.si_unit``: rad/s, Pa, m, N·m, K, ``-``); columns ending in
``_SI`` are SI, ``_DBC`` the DBC's unit (rpm, bar, mm, ...), ``RAW`` the
integer (or IEEE) value in the bits.

Not supported: multiplexed messages (no DBC of the rig uses them, and
CanCodec refuses them), container frames, value tables as text (choices are
numbers here), end-to-end protection.  Any data length works (CAN FD too);
integer signals up to 64 bits, little (Intel) and big endian (Motorola, with
cantools' "sawtooth" start bit of the MSB), IEEE float32/float64 signals.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
from cantools.database.conversion import IdentityConversion, LinearIntegerConversion
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from drivers.can_codec import CanCodec, DecodeError

__all__ = ["CanPlan", "find_frame", "pack_frame", "pack_frames", "unpack_frame", "unpack_frames",
           "decode_frame", "PACK_OK", "PACK_SHORT_BUFFER", "NO_COUNTER", "WRONG_LENGTH", "UNKNOWN_FRAME"]

#: frame table ``frames[k, F_*]`` (int64): id, 29-bit flag, data bytes, first signal row and count,
#: counter start bit / length (0 = no counter) / big endian, counter modulus (1 without counter)
(F_ID, F_EXTENDED, F_LENGTH, F_FIRST, F_COUNT, F_CNT_START, F_CNT_LENGTH, F_CNT_BIG_ENDIAN,
 F_MODULUS) = range(9)
N_F = 9
#: signal table ``sig_int[j, S_*]`` (int64): cantools start bit, length, big endian, signed, IEEE bits
#: (0 = integer, 32, 64), conversion kind (CONV_*), integer scale/offset (CONV_LINEAR_INT), vector
#: index (-1: not in the layout), frame index
(S_START, S_LENGTH, S_BIG_ENDIAN, S_SIGNED, S_FLOAT_BITS, S_CONV, S_ISCALE, S_IOFFSET, S_INDEX,
 S_FRAME) = range(10)
N_S = 10
#: signal table ``sig_real[j, R_*]`` (float64): raw -> DBC scale/offset, DBC -> SI scale/offset, DBC range,
#: encode limits with half a bit (DBC units), raw range of the bits, SI range, receive limits with half
#: a bit (SI, as FrameIntake), one bit [SI] (0 for IEEE signals)
(R_SCALE, R_OFFSET, R_SI_SCALE, R_SI_OFFSET, R_MIN_DBC, R_MAX_DBC, R_ENC_LO_DBC, R_ENC_HI_DBC,
 R_RAW_LO, R_RAW_HI, R_MIN_SI, R_MAX_SI, R_ACC_LO_SI, R_ACC_HI_SI, R_RESOLUTION_SI) = range(15)
N_R = 15
#: cantools' conversion classes: Identity (raw = value), Linear (float scale/offset), LinearInteger
CONV_IDENTITY, CONV_LINEAR, CONV_LINEAR_INT = range(3)

PACK_OK = -1              #: pack_frame: frame packed (>= 0: the signal row that stopped it)
PACK_SHORT_BUFFER = -2    #: pack_frame: the buffer has no room at that offset
NO_COUNTER = -1           #: unpack_frame: decoded, the frame has no rolling counter (>= 0: the counter)
WRONG_LENGTH = -2         #: unpack_frame: data length is not the DBC's (nothing written)
UNKNOWN_FRAME = -3        #: unpack_frames: id not in the DBC (nothing written)
EXTENDED_KEY = 1 << 32    #: lookup key = frame id + EXTENDED_KEY for 29-bit ids

_TWO63 = 9.223372036854775808e18
_MIN_INT64 = -(2**63)


# ------------------------------------------------------------------ bit casts (no memory involved)
@intrinsic
def _f32_bits(typingctx, x):  # pragma: no cover - compiled
    """float64 -> nearest float32 (the C cast bitstruct does) -> its 32 bits, zero-extended to int64."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        single = builder.fptrunc(args[0], ir.FloatType())
        return builder.zext(builder.bitcast(single, ir.IntType(32)), ir.IntType(64))

    return sig, codegen


@intrinsic
def _bits_f32(typingctx, bits):  # pragma: no cover - compiled
    """The low 32 bits of an int64 as an IEEE float32, widened (exactly) to float64."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        single = builder.bitcast(builder.trunc(args[0], ir.IntType(32)), ir.FloatType())
        return builder.fpext(single, ir.DoubleType())

    return sig, codegen


@intrinsic
def _f64_bits(typingctx, x):  # pragma: no cover - compiled
    """The 64 bits of a float64 as an int64."""
    sig = types.int64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return sig, codegen


@intrinsic
def _bits_f64(typingctx, bits):  # pragma: no cover - compiled
    """An int64's 64 bits as a float64."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return sig, codegen


# ------------------------------------------------------------------ bit fields
@njit(cache=True, inline="always", error_model="numpy")
def _put(buf, off, start, length, big_endian, bits):
    """OR the low ``length`` bits of ``bits`` into ``buf[off:]`` at cantools' ``start`` (bytes pre-zeroed)."""
    rem = length
    if big_endian:                 # MSB first, at bit start % 8 of byte start // 8, then down the bytes
        byte = start >> 3
        top = start & 7
        while rem > 0:
            n = min(top + 1, rem)
            chunk = (bits >> (rem - n)) & ((1 << n) - 1)
            buf[off + byte] = buf[off + byte] | (chunk << (top + 1 - n))
            rem -= n
            byte += 1
            top = 7
    else:                          # LSB at bit start of the little-endian bit string
        b = start
        while rem > 0:
            sh = b & 7
            n = min(8 - sh, rem)
            buf[off + (b >> 3)] = buf[off + (b >> 3)] | ((bits & ((1 << n) - 1)) << sh)
            bits >>= n
            b += n
            rem -= n


@njit(cache=True, inline="always", error_model="numpy")
def _get(buf, off, start, length, big_endian):
    """The ``length`` bits at cantools' ``start`` of ``buf[off:]``, zero-extended (64 bits: as stored)."""
    v = np.int64(0)
    if big_endian:
        byte = start >> 3
        top = start & 7
        rem = length
        while rem > 0:
            n = min(top + 1, rem)
            v = (v << n) | ((np.int64(buf[off + byte]) >> (top + 1 - n)) & ((1 << n) - 1))
            rem -= n
            byte += 1
            top = 7
    else:
        b = start
        got = 0
        while got < length:
            sh = b & 7
            n = min(8 - sh, length - got)
            v |= ((np.int64(buf[off + (b >> 3)]) >> sh) & ((1 << n) - 1)) << got
            got += n
            b += n
    return v


# ------------------------------------------------------------------ one signal
@njit(cache=True, inline="always", error_model="numpy")
def _dbc_value(sig_real, j, value_si):
    """SI -> DBC unit, as CanCodec.encode: ``(v - offset_si) / scale_si``."""
    return (value_si - sig_real[j, R_SI_OFFSET]) / sig_real[j, R_SI_SCALE]


@njit(cache=True, inline="always", error_model="numpy")
def _clamped_raw(sig_real, j, x_dbc):
    """Clamp to the DBC range, then cantools' scaled -> raw (``(x - offset) / scale``; float, unrounded)."""
    lo = sig_real[j, R_MIN_DBC]
    hi = sig_real[j, R_MAX_DBC]
    x = lo if x_dbc < lo else hi if x_dbc > hi else x_dbc
    return (x - sig_real[j, R_OFFSET]) / sig_real[j, R_SCALE]


@njit(cache=True, inline="always", error_model="numpy")
def _encodable(sig_int, sig_real, j, value_si):
    """CanCodec.encode's range rule (half a bit of slack, NaN refused) and the raw value fits the bits."""
    x = _dbc_value(sig_real, j, value_si)
    if not sig_real[j, R_ENC_LO_DBC] <= x <= sig_real[j, R_ENC_HI_DBC]:
        return False
    if sig_int[j, S_FLOAT_BITS] != 0:
        return True
    r = np.rint(_clamped_raw(sig_real, j, x))
    return sig_real[j, R_RAW_LO] <= r <= sig_real[j, R_RAW_HI]


@njit(cache=True, inline="always", error_model="numpy")
def _raw_bits(sig_int, sig_real, j, value_si):
    """The bit pattern of an encodable SI value (two's complement / IEEE) as an int64."""
    raw = _clamped_raw(sig_real, j, _dbc_value(sig_real, j, value_si))
    fb = sig_int[j, S_FLOAT_BITS]
    if fb == 32:
        return _f32_bits(raw)
    if fb == 64:
        return _f64_bits(raw)
    r = np.rint(raw)                       # Python round(): nearest, ties to even
    if r >= _TWO63:                        # unsigned 64-bit beyond int64
        return np.int64(r - _TWO63) + np.int64(_MIN_INT64)
    return np.int64(r)


@njit(cache=True, inline="always", error_model="numpy")
def _signal_si(sig_int, sig_real, j, data, off):
    """Signal row ``j`` of the frame at ``data[off:]`` in SI: cantools' raw -> DBC unit, then the unit."""
    length = sig_int[j, S_LENGTH]
    bits = _get(data, off, sig_int[j, S_START], length, sig_int[j, S_BIG_ENDIAN])
    fb = sig_int[j, S_FLOAT_BITS]
    conv = sig_int[j, S_CONV]
    if fb == 32:
        raw = _bits_f32(bits)
    elif fb == 64:
        raw = _bits_f64(bits)
    else:
        if sig_int[j, S_SIGNED]:
            if length < 64 and (bits >> (length - 1)) & 1:
                bits -= np.int64(1) << length
            raw = np.float64(bits)
        else:
            raw = np.float64(np.uint64(bits))
        if conv == CONV_LINEAR_INT:        # exact integer arithmetic, as Python ints (range checked at set-up)
            raw = np.float64(bits * sig_int[j, S_ISCALE] + sig_int[j, S_IOFFSET])
    if conv == CONV_LINEAR:
        dbc = raw * sig_real[j, R_SCALE] + sig_real[j, R_OFFSET]
    else:
        dbc = raw
    return dbc * sig_real[j, R_SI_SCALE] + sig_real[j, R_SI_OFFSET]


@njit(cache=True, inline="always", error_model="numpy")
def _counter(frames, k, data, off):
    """The frame's rolling counter, or NO_COUNTER."""
    if frames[k, F_CNT_LENGTH] == 0:
        return NO_COUNTER
    return _get(data, off, frames[k, F_CNT_START], frames[k, F_CNT_LENGTH], frames[k, F_CNT_BIG_ENDIAN])


# ------------------------------------------------------------------ kernels
@njit(cache=True, error_model="numpy", _nrt=False)
def find_frame(lookup, frame_id, is_extended):
    """Frame index of an arbitration id (``is_extended``: 29-bit), or -1; ``lookup`` = CanPlan.lookup."""
    key = frame_id + (EXTENDED_KEY if is_extended else 0)
    lo = 0
    hi = lookup.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if lookup[mid, 0] < key:
            lo = mid + 1
        else:
            hi = mid
    if lo < lookup.shape[0] and lookup[lo, 0] == key:
        return lookup[lo, 1]
    return -1


@njit(cache=True, error_model="numpy", _nrt=False)
def pack_frame(frames, sig_int, sig_real, k, cmd_si, counter, buf, off):
    """Pack frame ``k`` from the command vector ``cmd_si`` [SI] into ``buf[off:off + length]`` (uint8).

    ``counter`` is taken modulo the frame's modulus.  Returns PACK_OK; or the row
    ``j`` of the first signal that is NaN, more than half a bit outside its DBC
    range, or not in the layout (``sig_int[j, S_INDEX] == -1``); or
    PACK_SHORT_BUFFER.  Nothing is written unless PACK_OK.
    """
    first = frames[k, F_FIRST]
    stop = first + frames[k, F_COUNT]
    n = frames[k, F_LENGTH]
    if off < 0 or off + n > buf.shape[0]:
        return PACK_SHORT_BUFFER
    for j in range(first, stop):
        i = sig_int[j, S_INDEX]
        if i < 0 or not _encodable(sig_int, sig_real, j, cmd_si[i]):
            return j
    for b in range(n):
        buf[off + b] = 0
    for j in range(first, stop):
        bits = _raw_bits(sig_int, sig_real, j, cmd_si[sig_int[j, S_INDEX]])
        _put(buf, off, sig_int[j, S_START], sig_int[j, S_LENGTH], sig_int[j, S_BIG_ENDIAN], bits)
    if frames[k, F_CNT_LENGTH] > 0:
        _put(buf, off, frames[k, F_CNT_START], frames[k, F_CNT_LENGTH], frames[k, F_CNT_BIG_ENDIAN],
             counter % frames[k, F_MODULUS])
    return PACK_OK


@njit(cache=True, error_model="numpy", _nrt=False)
def unpack_frame(frames, sig_int, sig_real, k, data, off, dlc, meas_si, refused):
    """Read frame ``k`` from ``data[off:off + dlc]`` into the measurement vector ``meas_si`` [SI].

    Per signal row ``j`` of the frame, ``refused[j]`` (uint8) is 1 when the value
    is NaN or more than half a bit outside the DBC range (FrameIntake's rule;
    then ``meas_si`` keeps its old value), else 0 and the value is written at
    its vector index (if it has one).  Returns the counter, NO_COUNTER, or
    WRONG_LENGTH (``dlc`` is not the DBC's length; nothing written).
    """
    n = frames[k, F_LENGTH]
    if dlc != n or off < 0 or off + n > data.shape[0]:
        return WRONG_LENGTH
    first = frames[k, F_FIRST]
    for j in range(first, first + frames[k, F_COUNT]):
        v = _signal_si(sig_int, sig_real, j, data, off)
        if sig_real[j, R_ACC_LO_SI] <= v <= sig_real[j, R_ACC_HI_SI]:      # False for NaN
            refused[j] = 0
            i = sig_int[j, S_INDEX]
            if i >= 0:
                meas_si[i] = v
        else:
            refused[j] = 1
    return _counter(frames, k, data, off)


@njit(cache=True, error_model="numpy", _nrt=False)
def decode_frame(frames, sig_int, sig_real, k, data, off, out_si):
    """Every signal of frame ``k`` at ``data[off:]`` in SI into ``out_si[j]`` (by signal row, unchecked,
    as CanCodec.decode); returns the counter or NO_COUNTER.  The caller checks the length."""
    first = frames[k, F_FIRST]
    for j in range(first, first + frames[k, F_COUNT]):
        out_si[j] = _signal_si(sig_int, sig_real, j, data, off)
    return _counter(frames, k, data, off)


@njit(cache=True, error_model="numpy", _nrt=False)
def pack_frames(frames, sig_int, sig_real, ks, cmd_si, counters, buf, offsets, codes):
    """Pack frames ``ks[m]`` with ``counters[m]`` at ``buf[offsets[m]:]``; ``codes[m]`` = pack_frame's
    result.  Returns how many were not packed."""
    bad = 0
    for m in range(ks.shape[0]):
        codes[m] = pack_frame(frames, sig_int, sig_real, ks[m], cmd_si, counters[m], buf, offsets[m])
        if codes[m] != PACK_OK:
            bad += 1
    return bad


@njit(cache=True, error_model="numpy", _nrt=False)
def unpack_frames(frames, sig_int, sig_real, lookup, ids, extended, dlcs, data, offsets, meas_si, refused,
                  results):
    """Receive a batch: frame ``m`` has id ``ids[m]`` (``extended[m]``), ``dlcs[m]`` bytes at
    ``data[offsets[m]:]``; ``results[m]`` = unpack_frame's result or UNKNOWN_FRAME."""
    for m in range(ids.shape[0]):
        k = find_frame(lookup, ids[m], extended[m])
        if k < 0:
            results[m] = UNKNOWN_FRAME
        else:
            results[m] = unpack_frame(frames, sig_int, sig_real, k, data, offsets[m], dlcs[m], meas_si,
                                      refused)


# ------------------------------------------------------------------ set-up
def _largest_float_at_most(n: int) -> float:
    """The largest float64 <= the integer ``n`` (Python compares int and float exactly)."""
    f = float(n)
    return math.nextafter(f, -math.inf) if f > n else f


def _conversion(sig: Any) -> int:
    """cantools' conversion class of a signal (a value table wraps one) as CONV_*."""
    conv = getattr(sig.conversion, "_conversion", sig.conversion)
    if isinstance(conv, IdentityConversion):
        return CONV_IDENTITY
    if isinstance(conv, LinearIntegerConversion):
        return CONV_LINEAR_INT
    return CONV_LINEAR


class CanPlan:
    """A DBC's frames against a vector layout, as tables for the kernels of this module.

    Args:
        codec: The loaded DBC (its cantools database and CanSignal records).
        layout: Canonical names; vector index ``i`` holds ``layout[i]`` [SI].  Names
            the DBC does not carry are allowed (they never map to a signal).

    Attributes:
        frames: int64 ``(n_frames, N_F)``, columns ``F_*``; frame ``k`` in DBC order.
        sig_int: int64 ``(n_signals, N_S)``, columns ``S_*``; a frame's signals are rows
            ``F_FIRST .. F_FIRST + F_COUNT - 1``, in DBC order, counter excluded.
        sig_real: float64 ``(n_signals, N_R)``, columns ``R_*``.
        lookup: int64 ``(n_frames, 2)``: sorted key (id + EXTENDED_KEY if 29-bit), frame index.
        frame_names, signal_names, counter_names: per frame / per row / per frame (None: no counter).

    Raises:
        ValueError: A name twice in the layout; a frame whose signals the DBC
            scales so that integer arithmetic would overflow int64.
    """

    def __init__(self, codec: CanCodec, layout: Sequence[str]) -> None:
        self.codec = codec
        self.layout = tuple(layout)
        self.index = {name: i for i, name in enumerate(self.layout)}
        if len(self.index) != len(self.layout):
            twice = sorted({n for n in self.layout if self.layout.count(n) > 1})
            raise ValueError(f"layout names {', '.join(twice)} more than once")
        self.frame_names = tuple(codec.frame_names())
        self._frame_k = {name: k for k, name in enumerate(self.frame_names)}
        frame_rows, int_rows, real_rows, names, counters = [], [], [], [], []
        for k, name in enumerate(self.frame_names):
            message = codec.db.get_message_by_name(name)
            canonical = codec.frame_signals(name)
            frame_rows.append(self._frame_row(codec, message, len(int_rows), len(canonical), counters))
            for c in canonical:
                int_rows.append(self._int_row(codec, message, c, k))
                real_rows.append(self._real_row(codec, message, c))
                names.append(c)
        self.frames = np.array(frame_rows, dtype=np.int64).reshape(-1, N_F)
        self.sig_int = np.array(int_rows, dtype=np.int64).reshape(-1, N_S)
        self.sig_real = np.array(real_rows, dtype=np.float64).reshape(-1, N_R)
        self.signal_names = tuple(names)
        self.counter_names = tuple(counters)
        keys = [(int(f[F_ID]) + (EXTENDED_KEY if f[F_EXTENDED] else 0), k) for k, f in enumerate(self.frames)]
        self.lookup = np.array(sorted(keys), dtype=np.int64).reshape(-1, 2)
        self._cmd = np.zeros(len(self.layout))
        self._buf = np.zeros(max(int(self.frames[:, F_LENGTH].max()), 1), dtype=np.uint8)
        self._out = np.zeros(len(names))
        self._refused = np.zeros(len(names), dtype=np.uint8)

    @staticmethod
    def _frame_row(codec: CanCodec, message: Any, first: int, count: int, counters: list) -> list[int]:
        mapped = {codec.signal(c).dbc_name for c in codec.frame_signals(message.name)}
        rest = [s for s in message.signals if s.name not in mapped]   # CanCodec: the counter, or nothing
        if len(rest) > 1:
            raise ValueError(f"{message.name}: more than one unmapped signal ({', '.join(s.name for s in rest)})")
        modulus = codec.counter_modulus(message.name)
        cnt = rest[0] if rest else None
        if cnt is not None and modulus != 2**cnt.length:
            raise ValueError(f"{message.name}: counter {cnt.name} has {cnt.length} bits, modulus {modulus}")
        counters.append(cnt.name if cnt else None)
        return [message.frame_id, int(bool(message.is_extended_frame)), message.length, first, count,
                cnt.start if cnt else 0, cnt.length if cnt else 0,
                int(cnt.byte_order == "big_endian") if cnt else 0, modulus]

    def _int_row(self, codec: CanCodec, message: Any, canonical: str, k: int) -> list[int]:
        sig = message.get_signal_by_name(codec.signal(canonical).dbc_name)
        conv = _conversion(sig)
        iscale = ioffset = 0
        if conv == CONV_LINEAR_INT:
            iscale, ioffset = int(sig.conversion.scale), int(sig.conversion.offset)
            lo, hi = self._raw_ints(sig)
            if max(abs(lo * iscale + ioffset), abs(hi * iscale + ioffset)) >= 2**63:
                raise ValueError(f"{message.name}.{sig.name}: raw * {iscale} + {ioffset} overflows int64")
        return [sig.start, sig.length, int(sig.byte_order == "big_endian"), int(bool(sig.is_signed)),
                sig.length if sig.is_float else 0, conv, iscale, ioffset,
                self.index.get(canonical, -1), k]

    @staticmethod
    def _raw_ints(sig: Any) -> tuple[int, int]:
        """Integer range of the signal's raw bits."""
        if sig.is_signed:
            return -(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1
        return 0, 2**sig.length - 1

    def _real_row(self, codec: CanCodec, message: Any, canonical: str) -> list[float]:
        s = codec.signal(canonical)
        sig = message.get_signal_by_name(s.dbc_name)
        # CanCodec.encode checks lo - tol <= x <= hi + tol in DBC units (its own fields, the same doubles)
        lo, hi, tol = s._min_dbc, s._max_dbc, s._tol_dbc
        # FrameIntake.take / the emulator accept [min_si - tol, max_si + tol] in SI
        acc = 0.5 * s.resolution_si if s.resolution_si else 0.0
        acc += 1e-9 * max(1.0, abs(s.minimum_si), abs(s.maximum_si))
        raw_lo, raw_hi = self._raw_ints(sig)
        return [float(sig.scale), float(sig.offset), s.scale_si, s.offset_si, lo, hi, lo - tol, hi + tol,
                float(raw_lo), _largest_float_at_most(raw_hi), s.minimum_si, s.maximum_si,
                s.minimum_si - acc, s.maximum_si + acc, s.resolution_si]

    # -------------------------------------------------------------- lookup
    def frame(self, frame_name: str) -> int:
        """Frame index of a DBC message name (ValueError if unknown)."""
        try:
            return self._frame_k[frame_name]
        except KeyError:
            raise ValueError(f"no frame {frame_name!r}; frames: {', '.join(self.frame_names)}") from None

    def rows(self, k: int) -> range:
        """Signal rows of frame ``k``."""
        first = int(self.frames[k, F_FIRST])
        return range(first, first + int(self.frames[k, F_COUNT]))

    def new_vector(self) -> np.ndarray:
        """A float64 vector of the layout, all NaN."""
        return np.full(len(self.layout), np.nan)

    # -------------------------------------------------------------- convenience (tests, set-up)
    def encode(self, frame_name: str, values_si: Mapping[str, float], counter: int = 0) -> bytes:
        """The frame's data bytes, as ``CanCodec.encode(...).data``.

        Raises:
            ValueError: A missing or unexpected signal, one not in the layout,
                or a value that is not a number, NaN or outside the DBC range.
        """
        k = self.frame(frame_name)
        rows = self.rows(k)
        expected = {self.signal_names[j] for j in rows}
        if set(values_si) != expected:
            raise ValueError(f"{frame_name}: missing {sorted(expected - set(values_si))}, "
                             f"not in this frame {sorted(set(values_si) - expected)}")
        for j in rows:
            i = int(self.sig_int[j, S_INDEX])
            if i >= 0:
                self._cmd[i] = float(values_si[self.signal_names[j]])
        code = pack_frame(self.frames, self.sig_int, self.sig_real, k, self._cmd, int(counter), self._buf, 0)
        if code != PACK_OK:
            name = self.signal_names[code]
            if self.sig_int[code, S_INDEX] < 0:
                raise ValueError(f"{frame_name}: {name} is not in the plan's layout")
            s = self.codec.signal(name)
            raise ValueError(f"{frame_name}.{s.dbc_name} ({name}): {values_si[name]!r} {s.si_unit} is NaN or "
                             f"outside [{s.minimum_si:.6g}, {s.maximum_si:.6g}] {s.si_unit} by over half a bit")
        return bytes(self._buf[: self.frames[k, F_LENGTH]])

    def _frame_of(self, frame_id: int, data: bytes, is_extended: bool) -> tuple[int, np.ndarray]:
        k = int(find_frame(self.lookup, int(frame_id), bool(is_extended)))
        if k < 0:
            raise DecodeError(f"unknown id 0x{frame_id:X}", frame_id, len(data))
        if len(data) != self.frames[k, F_LENGTH]:
            raise DecodeError(f"{self.frame_names[k]}: {len(data)} data bytes, the DBC says "
                              f"{self.frames[k, F_LENGTH]}", frame_id, len(data))
        return k, np.frombuffer(bytes(data), dtype=np.uint8)

    def decode(self, frame_id: int, data: bytes, is_extended: bool = False) -> tuple[dict[str, float], int | None]:
        """``({canonical: SI value}, counter or None)`` for every signal of the frame, unchecked, as
        ``CanCodec.decode``.  Raises DecodeError for an unknown id or a wrong length."""
        k, buf = self._frame_of(frame_id, data, is_extended)
        counter = decode_frame(self.frames, self.sig_int, self.sig_real, k, buf, 0, self._out)
        values = {self.signal_names[j]: float(self._out[j]) for j in self.rows(k)}
        return values, (None if counter == NO_COUNTER else int(counter))

    def unpack_into(self, frame_id: int, data: bytes, meas_si: np.ndarray,
                    is_extended: bool = False) -> tuple[int | None, tuple[str, ...]]:
        """Checked receive into ``meas_si`` (layout vector [SI]): ``(counter or None, refused names)``."""
        k, buf = self._frame_of(frame_id, data, is_extended)
        counter = unpack_frame(self.frames, self.sig_int, self.sig_real, k, buf, 0, len(buf), meas_si,
                               self._refused)
        refused = tuple(self.signal_names[j] for j in self.rows(k) if self._refused[j])
        return (None if counter == NO_COUNTER else int(counter)), refused
