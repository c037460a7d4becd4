"""drivers/can_plan.py: the compiled frame codec is bit for bit CanCodec (and so cantools).

Over every frame of every DBC in config/can/ (each with its stand's signal
table), and over a synthetic DBC with what those do not use (big endian,
float64, 64-bit integers, integer scaling, a 3-byte frame, a 29-bit id):

* pack == ``CanCodec.encode(...).data`` for random values, the exact limits,
  values within and just beyond half a bit outside the range, half-bit
  rounding boundaries (and their neighbouring doubles), float32 rounding ties,
  every counter value; both refuse the same values, naming the same signal;
* unpack of random bytes == ``CanCodec.decode`` (the same float64 bits), and
  the counter;
* the receive check refuses exactly what ``FrameIntake.take`` refuses, and its
  limits are the emulator's.

Timing is printed, never asserted.
"""
from __future__ import annotations

import logging
import math
import re
import struct
import tempfile
import time
import types
from pathlib import Path

import can
import numpy as np
import pytest

from drivers import can_plan as cp
from drivers.can_codec import CanCodec, DecodeError
from stands.kes.profile import KES_CAN_SIGNALS
from stands.a7v_zm44_kes.profile import A7V_PROFILE
from stands.kes.profile import KES_PROFILE
from drivers.wire_io import INTAKE_COUNTERS, FrameIntake
from sim_hw.emulator_can import CanSide

ROOT = Path(__file__).resolve().parents[3]
DBCS = sorted((ROOT / "config" / "can").glob("*.dbc"))
#: DBC file stem -> (signal table, contract) it is loaded with; a new DBC must be added here
STANDS = {A7V_PROFILE.name: (A7V_PROFILE.signals, None), KES_PROFILE.name: (KES_PROFILE.signals, KES_CAN_SIGNALS)}
N_RANDOM = 3000
SENTINEL = -1234.5
_CANONICAL = re.compile(r"\(([a-z][a-z0-9_]*/[a-z][a-z0-9_]*)\)")
_QUIET = logging.getLogger("test_can_plan.quiet")
_QUIET.setLevel(logging.CRITICAL)
_QUIET.propagate = False

# ------------------------------------------------------------------ a DBC with the rest of cantools' layouts
SYNTHETIC_ID = 0x1ABCDE
SYNTHETIC = f'''VERSION ""

NS_ :
	CM_
	SIG_VALTYPE_

BS_:

BU_: N

BO_ 291 SYN_BigEndian: 8 N
 SG_ be_u12 : 7|12@0+ (0.5,-100) [-100|1947.5] "-" Vector__XXX
 SG_ be_s7 : 11|7@0- (1,0) [-64|63] "-" Vector__XXX
 SG_ be_counter : 20|4@0+ (1,0) [0|15] "" Vector__XXX
 SG_ le_s8 : 24|8@1- (0.1,0) [-12|12.7] "-" Vector__XXX
 SG_ be_f32 : 39|32@0- (1,0) [-1000000|1000000] "-" Vector__XXX

BO_ {0x80000000 | SYNTHETIC_ID} SYN_Float64: 8 N
 SG_ le_f64 : 0|64@1- (1,0) [-1E+300|1E+300] "-" Vector__XXX

BO_ 512 SYN_Short: 3 N
 SG_ le_s13 : 3|13@1- (2,3) [-8189|8193] "-" Vector__XXX
 SG_ le_u7 : 16|7@1+ (1,0) [0|100] "-" Vector__XXX

BO_ 768 SYN_Wide: 8 N
 SG_ le_u64 : 0|64@1+ (1,0) [0|18000000000000000000] "-" Vector__XXX

BO_ 769 SYN_WideSigned: 8 N
 SG_ be_s64 : 7|64@0- (1,0) [-9000000000000000000|9000000000000000000] "-" Vector__XXX

BO_ 770 SYN_BigFloat: 8 N
 SG_ be_f64 : 7|64@0- (0.5,10) [-1E+100|1E+100] "-" Vector__XXX

CM_ SG_ 291 be_u12 "signal: syn/be_u12;";
CM_ SG_ 291 be_s7 "signal: syn/be_s7;";
CM_ SG_ 291 be_counter "counter: 4 bits, big endian";
CM_ SG_ 291 le_s8 "signal: syn/le_s8;";
CM_ SG_ 291 be_f32 "signal: syn/be_f32;";
CM_ SG_ {0x80000000 | SYNTHETIC_ID} le_f64 "signal: syn/le_f64;";
CM_ SG_ 512 le_s13 "signal: syn/le_s13;";
CM_ SG_ 512 le_u7 "signal: syn/le_u7;";
CM_ SG_ 768 le_u64 "signal: syn/le_u64;";
CM_ SG_ 769 be_s64 "signal: syn/be_s64;";
CM_ SG_ 770 be_f64 "signal: syn/be_f64;";

SIG_VALTYPE_ 291 be_f32 : 1;
SIG_VALTYPE_ {0x80000000 | SYNTHETIC_ID} le_f64 : 2;
SIG_VALTYPE_ 770 be_f64 : 2;
'''


def _load(name: str) -> CanCodec:
    if name == "synthetic":              # dimensionless names outside any signal table, no contract
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "synthetic.dbc"
            path.write_text(SYNTHETIC)
            return CanCodec(path, specs=())
    assert name in STANDS, f"config/can/{name}.dbc: add its signal table to STANDS"
    path = ROOT / "config" / "can" / f"{name}.dbc"
    specs, required = STANDS[name]
    return CanCodec(path, specs=specs, required=required)


DBC_NAMES = [p.stem for p in DBCS] + ["synthetic"]
CODECS = {name: _load(name) for name in DBC_NAMES}
FRAMES = [(d, f) for d in DBC_NAMES for f in CODECS[d].frame_names()]


def _layout(codec: CanCodec) -> tuple[str, ...]:
    """Every mapped signal, shuffled, with two names the DBC does not carry."""
    names = [n for n, _f in codec.signals()] + ["extra/one", "extra/two"]
    order = np.random.default_rng(7).permutation(len(names))
    return tuple(names[i] for i in order)


PLANS = {name: cp.CanPlan(codec, _layout(codec)) for name, codec in CODECS.items()}


def _rng(*key: str) -> np.random.Generator:
    return np.random.default_rng([ord(c) for c in "/".join(key)])


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


# ------------------------------------------------------------------ encode comparison
def _encode_both(codec: CanCodec, plan: cp.CanPlan, frame: str, values: dict[str, float], counter: int):
    try:
        want = bytes(codec.encode(frame, values, counter=counter).data)
    except ValueError as exc:
        want = exc
    try:
        got = plan.encode(frame, values, counter)
    except ValueError as exc:
        got = exc
    return want, got


def _assert_same_encode(codec, plan, frame, values, counter=0) -> bool:
    """Same bytes, or both refuse naming the same signal; True if encoded."""
    want, got = _encode_both(codec, plan, frame, values, counter)
    if isinstance(want, ValueError):
        assert isinstance(got, ValueError), (frame, values, counter, want, got)
        assert _CANONICAL.search(str(want)).group(1) == _CANONICAL.search(str(got)).group(1), (want, got)
        return False
    assert not isinstance(got, ValueError), (frame, values, counter, want, got)
    assert got == want, (frame, values, counter, want.hex(), got.hex())
    return True


def _half_bit_si(sig) -> float:
    return 0.5 * sig.resolution_si if sig.resolution_si else sig._tol_dbc * abs(sig.scale_si)


def _random_values(codec: CanCodec, frame: str, rng: np.random.Generator) -> dict[str, float]:
    """Random SI values within the range plus just under half a bit either side."""
    out = {}
    for name in codec.frame_signals(frame):
        s = codec.signal(name)
        half = 0.9 * _half_bit_si(s)
        out[name] = float(rng.uniform(s.minimum_si - half, s.maximum_si + half))
    return out


@pytest.mark.parametrize("dbc, frame", FRAMES)
def test_pack_random_values_is_codec_encode(dbc, frame):
    codec, plan = CODECS[dbc], PLANS[dbc]
    rng = _rng(dbc, frame, "pack")
    names = codec.frame_signals(frame)
    encoded = refused = 0
    for m in range(N_RANDOM):
        values = _random_values(codec, frame, rng)
        if m % 10 == 0:                      # one signal well outside: 0.5 .. 3 bits, or not finite
            name = names[int(rng.integers(len(names)))]
            s = codec.signal(name)
            step = max(_half_bit_si(s), 1e-300) * float(rng.uniform(1.0, 6.0))
            values[name] = float(rng.choice([s.minimum_si - step, s.maximum_si + step, math.nan, math.inf,
                                              -math.inf]))
        ok = _assert_same_encode(codec, plan, frame, values, int(rng.integers(0, 1 << 20)))
        encoded += ok
        refused += not ok
    assert encoded > N_RANDOM // 2 and refused >= N_RANDOM // 20


def _boundary_candidates(codec: CanCodec, name: str, rng: np.random.Generator) -> list[float]:
    """Limits, half a bit around them, the codec's own slack edges, half-bit rounding points (SI)."""
    s = codec.signal(name)
    half = _half_bit_si(s)
    out = [s.minimum_si, s.maximum_si]
    for edge, sign in ((s.minimum_si, -1.0), (s.maximum_si, 1.0)):
        out += [edge + sign * f * half for f in (0.25, 0.49, 0.499999, 0.999, 1.0, 1.000001, 1.01, 1.5, 3.0)]
    for dbc_edge in (s._min_dbc - s._tol_dbc, s._max_dbc + s._tol_dbc, s._min_dbc, s._max_dbc):
        out.append(dbc_edge * s.scale_si + s.offset_si)
    if s.is_float:
        out += _float32_ties(s, rng)
    else:
        out += _half_bit_points(codec, s, rng)
    with_neighbours = []
    for x in out:
        with_neighbours += [x, math.nextafter(x, math.inf), math.nextafter(x, -math.inf),
                            math.nextafter(math.nextafter(x, math.inf), math.inf)]
    return with_neighbours + [math.nan, math.inf, -math.inf]


def _half_bit_points(codec: CanCodec, s, rng: np.random.Generator) -> list[float]:
    """SI values whose raw value is r + 1/2 (before the double rounding of the two stages)."""
    sig = codec.db.get_message_by_name(s.frame).get_signal_by_name(s.dbc_name)
    r_lo = math.ceil((s._min_dbc - sig.offset) / sig.scale) - 1
    r_hi = math.floor((s._max_dbc - sig.offset) / sig.scale) + 1
    if r_hi - r_lo <= 1200:
        raws = range(r_lo, r_hi + 1)
    else:
        raws = [r_lo, r_lo + 1, r_hi - 1, r_hi, 0, -1, 1] + [r_lo + int(u * (r_hi - r_lo)) for u in rng.random(1200)]
    return [((r + 0.5) * sig.scale + sig.offset) * s.scale_si + s.offset_si for r in raws]


def _float32_ties(s, rng: np.random.Generator) -> list[float]:
    """Doubles exactly between two neighbouring float32 (round to even), as SI values."""
    lo, hi = max(s._min_dbc, -3.4e38), min(s._max_dbc, 3.4e38)
    f = np.concatenate([rng.uniform(lo, hi, 300), rng.uniform(-1e3, 1e3, 300), rng.uniform(-1, 1, 100)])
    f = f.astype(np.float32)
    g = np.nextafter(f, np.float32(np.inf))
    mids = (f.astype(np.float64) + g.astype(np.float64)) / 2.0
    dbc = list(mids) + [float(np.float32(1e6)), 0.0, -0.0, 1e-45, 7e-46]
    return [float(x) * s.scale_si + s.offset_si for x in dbc]


@pytest.mark.parametrize("dbc, frame", FRAMES)
def test_pack_limits_and_rounding_boundaries_are_codec_encode(dbc, frame):
    codec, plan = CODECS[dbc], PLANS[dbc]
    rng = _rng(dbc, frame, "boundaries")
    n = 0
    for name in codec.frame_signals(frame):
        for x in _boundary_candidates(codec, name, rng):
            values = _random_values(codec, frame, rng)
            values[name] = x
            _assert_same_encode(codec, plan, frame, values, int(rng.integers(0, 16)))
            n += 1
    assert n > 0


@pytest.mark.parametrize("dbc, frame", FRAMES)
def test_every_counter_value_is_codec_encode(dbc, frame):
    codec, plan = CODECS[dbc], PLANS[dbc]
    rng = _rng(dbc, frame, "counter")
    modulus = codec.counter_modulus(frame)
    for counter in [*range(modulus), -1, -modulus - 1, modulus, modulus + 3, 10**6, 2**40 + 5]:
        assert _assert_same_encode(codec, plan, frame, _random_values(codec, frame, rng), counter)
        data = plan.encode(frame, _random_values(codec, frame, rng), counter)
        k = plan.frame(frame)
        _values, got = plan.decode(int(plan.frames[k, cp.F_ID]), data, bool(plan.frames[k, cp.F_EXTENDED]))
        assert got == (counter % modulus if plan.counter_names[k] else None)


@pytest.mark.parametrize("dbc", DBC_NAMES)
def test_pack_writes_only_its_bytes_at_an_offset_and_nothing_when_refused(dbc):
    codec, plan = CODECS[dbc], PLANS[dbc]
    rng = _rng(dbc, "offset")
    cmd = plan.new_vector()
    buf = np.full(8 * len(plan.frame_names) + 80, 0xA5, dtype=np.uint8)
    off = 3
    for k, frame in enumerate(plan.frame_names):
        values = _random_values(codec, frame, rng)
        for name, v in values.items():
            cmd[plan.index[name]] = v
        n = int(plan.frames[k, cp.F_LENGTH])
        before = buf.copy()
        assert cp.pack_frame(plan.frames, plan.sig_int, plan.sig_real, k, cmd, 5, buf, off) == cp.PACK_OK
        assert bytes(buf[off:off + n]) == bytes(codec.encode(frame, values, counter=5).data)
        assert np.array_equal(np.delete(buf, np.s_[off:off + n]), np.delete(before, np.s_[off:off + n]))
        assert cp.pack_frame(plan.frames, plan.sig_int, plan.sig_real, k, cmd, 5, buf,
                             buf.size - n + 1) == cp.PACK_SHORT_BUFFER
        j = plan.rows(k)[-1]
        keep = cmd[plan.sig_int[j, cp.S_INDEX]]
        cmd[plan.sig_int[j, cp.S_INDEX]] = math.nan
        before = buf.copy()
        assert cp.pack_frame(plan.frames, plan.sig_int, plan.sig_real, k, cmd, 5, buf, off) == j
        assert np.array_equal(buf, before)
        cmd[plan.sig_int[j, cp.S_INDEX]] = keep
        off += n + 1


def test_pack_refuses_a_signal_outside_the_layout():
    codec = CODECS[DBC_NAMES[0]]
    partial = cp.CanPlan(codec, ["em/speed", "kes1/speed"])
    k = partial.frame("STAND_Speeds")
    cmd = np.array([1.0, 2.0])
    buf = np.zeros(8, dtype=np.uint8)
    code = cp.pack_frame(partial.frames, partial.sig_int, partial.sig_real, k, cmd, 0, buf, 0)
    assert partial.signal_names[code] == "kes2/speed" and partial.sig_int[code, cp.S_INDEX] == -1
    with pytest.raises(ValueError, match="kes2/speed is not in the plan's layout"):
        partial.encode("STAND_Speeds", {"em/speed": 1.0, "kes1/speed": 2.0, "kes2/speed": 3.0})
    with pytest.raises(ValueError, match="missing"):
        partial.encode("STAND_Speeds", {"em/speed": 1.0})
    with pytest.raises(ValueError, match="more than once"):
        cp.CanPlan(codec, ["em/speed", "em/speed"])


# ------------------------------------------------------------------ decode comparison
def _random_frames(plan: cp.CanPlan, k: int, rng: np.random.Generator) -> list[bytes]:
    n = int(plan.frames[k, cp.F_LENGTH])
    out = [bytes(rng.integers(0, 256, n, dtype=np.uint8)) for _ in range(N_RANDOM)]
    out += [bytes(n), b"\xff" * n, b"\x80" * n, b"\x7f" * n]
    for j in plan.rows(k):                  # IEEE specials where the float signals are
        if plan.sig_int[j, cp.S_FLOAT_BITS]:
            out += _with_float(plan, k, j, rng)
    return out


def _with_float(plan: cp.CanPlan, k: int, j: int, rng: np.random.Generator) -> list[bytes]:
    """Random frames whose float signal j holds NaNs (quiet, signalling, negative), +-inf, +-0, subnormals, max."""
    bits = int(plan.sig_int[j, cp.S_FLOAT_BITS])
    fmt, to_int = (">f", ">I") if bits == 32 else (">d", ">Q")
    specials = [struct.unpack(to_int, struct.pack(fmt, x))[0] for x in (math.inf, -math.inf, -0.0, 0.0)]
    if bits == 32:
        specials += [0x7FC00000, 0x7F800001, 0xFFC00001, 0x7FBFFFFF, 0x00000001, 0x807FFFFF, 0x7F7FFFFF]
    else:
        specials += [0x7FF8000000000000, 0x7FF0000000000001, 0xFFF8000000000123, 0x1, 0x7FEFFFFFFFFFFFFF]
    n = int(plan.frames[k, cp.F_LENGTH])
    start, big = int(plan.sig_int[j, cp.S_START]), bool(plan.sig_int[j, cp.S_BIG_ENDIAN])
    out = []
    for value in specials:
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        out.append(_place(data, start, bits, big, value))
    return out


def _place(data: bytes, start: int, length: int, big_endian: bool, value: int) -> bytes:
    """``data`` with the raw ``value`` at cantools' ``start`` (test input only; plain Python ints)."""
    n = len(data)
    mask = (1 << length) - 1
    if big_endian:                            # network bit number of the MSB; bit 0 = MSB of byte 0
        shift = 8 * n - (8 * (start // 8) + (7 - start % 8) + length)
        word = int.from_bytes(data, "big") & ~(mask << shift) | (value << shift)
        return word.to_bytes(n, "big")
    word = int.from_bytes(data, "little") & ~(mask << start) | (value << start)
    return word.to_bytes(n, "little")


def _message(plan: cp.CanPlan, k: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=int(plan.frames[k, cp.F_ID]), is_extended_id=bool(plan.frames[k, cp.F_EXTENDED]),
                       data=data, dlc=len(data))


@pytest.mark.parametrize("dbc, frame", FRAMES)
def test_decode_random_bytes_is_codec_decode(dbc, frame):
    codec, plan = CODECS[dbc], PLANS[dbc]
    k = plan.frame(frame)
    nans = 0
    for data in _random_frames(plan, k, _rng(dbc, frame, "decode")):
        name, want, want_counter = codec.decode(_message(plan, k, data))
        got, got_counter = plan.decode(int(plan.frames[k, cp.F_ID]), data, bool(plan.frames[k, cp.F_EXTENDED]))
        assert name == frame and got_counter == want_counter
        assert got.keys() == want.keys()
        for sig, v in want.items():
            assert _bits(got[sig]) == _bits(float(v)), (frame, sig, data.hex(), v, got[sig])
            nans += math.isnan(v)
    if any(plan.sig_int[j, cp.S_FLOAT_BITS] for j in plan.rows(k)):
        assert nans > 0


@pytest.mark.parametrize("dbc", DBC_NAMES)
def test_decode_refuses_unknown_ids_and_wrong_lengths(dbc):
    plan = PLANS[dbc]
    with pytest.raises(DecodeError, match="unknown id"):
        plan.decode(0x7FE, bytes(8))
    k = 0
    n = int(plan.frames[k, cp.F_LENGTH])
    with pytest.raises(DecodeError, match="data bytes"):
        plan.decode(int(plan.frames[k, cp.F_ID]), bytes(n + 1), bool(plan.frames[k, cp.F_EXTENDED]))
    meas = plan.new_vector()
    refused = np.zeros(len(plan.signal_names), dtype=np.uint8)
    data = np.zeros(n + 1, dtype=np.uint8)
    assert cp.unpack_frame(plan.frames, plan.sig_int, plan.sig_real, k, data, 0, n + 1, meas,
                           refused) == cp.WRONG_LENGTH
    assert cp.unpack_frame(plan.frames, plan.sig_int, plan.sig_real, k, data, 2, n, meas,
                           refused) == cp.WRONG_LENGTH
    assert np.isnan(meas).all()


@pytest.mark.parametrize("dbc", DBC_NAMES)
def test_lookup_finds_every_frame_by_id(dbc):
    codec, plan = CODECS[dbc], PLANS[dbc]
    for k, name in enumerate(plan.frame_names):
        m = codec.db.get_message_by_name(name)
        assert cp.find_frame(plan.lookup, m.frame_id, bool(m.is_extended_frame)) == k
        assert cp.find_frame(plan.lookup, m.frame_id, not m.is_extended_frame) == -1
        assert plan.frames[k, cp.F_LENGTH] == m.length
        counter = [s.name for s in m.signals if (s.comment or "").startswith("counter")]
        assert plan.counter_names[k] == (counter[0] if counter else None)
        assert plan.frames[k, cp.F_MODULUS] == codec.counter_modulus(name)
    for frame_id in (0, 1, 0x7FF, 0x1FFFFFFF, 15, 17, 1775, 1777):
        known = any(m.frame_id == frame_id and not m.is_extended_frame for m in codec.db.messages)
        assert (cp.find_frame(plan.lookup, frame_id, False) >= 0) == known


# ------------------------------------------------------------------ the receive check
@pytest.mark.parametrize("dbc, frame", FRAMES)
def test_unpack_refuses_what_frame_intake_refuses(dbc, frame):
    codec, plan = CODECS[dbc], PLANS[dbc]
    k = plan.frame(frame)
    intake = FrameIntake(codec, {f: codec.frame_signals(f) for f in codec.frame_names()}, list(plan.layout),
                         logger=_QUIET)
    n = len(plan.layout)
    refused = np.full(len(plan.signal_names), 7, dtype=np.uint8)
    out_of_range = INTAKE_COUNTERS.index("out_of_range")
    seen_refused = 0
    for data in _random_frames(plan, k, _rng(dbc, frame, "intake")):
        want, stamps, counts = np.full(n, SENTINEL), np.full(n, -math.inf), np.zeros(len(INTAKE_COUNTERS), np.int64)
        intake.reset()
        intake.take(_message(plan, k, data), 1.0, want, stamps, counts)
        got = np.full(n, SENTINEL)
        buf = np.frombuffer(data, dtype=np.uint8)
        counter = cp.unpack_frame(plan.frames, plan.sig_int, plan.sig_real, k, buf, 0, len(buf), got, refused)
        assert np.array_equal(got.view(np.int64), want.view(np.int64)), (frame, data.hex())
        rows = plan.rows(k)
        for j in rows:
            assert refused[j] == (stamps[plan.sig_int[j, cp.S_INDEX]] != 1.0), (frame, plan.signal_names[j])
        assert counts[out_of_range] == refused[rows.start:rows.stop].sum()
        seen_refused += int(refused[rows.start:rows.stop].sum())
        want_counter = codec.decode(_message(plan, k, data))[2]
        assert counter == (cp.NO_COUNTER if want_counter is None else want_counter)
        assert plan.unpack_into(int(plan.frames[k, cp.F_ID]), data, np.full(n, SENTINEL),
                                bool(plan.frames[k, cp.F_EXTENDED]))[1] == tuple(
            plan.signal_names[j] for j in rows if refused[j])
    narrower = any(_raw_span_si(codec, plan, j) > 1.0001 for j in plan.rows(k))
    assert seen_refused > 0 or not narrower


def _raw_span_si(codec, plan, j) -> float:
    """How much wider the raw bits are than the DBC range."""
    s = codec.signal(plan.signal_names[j])
    if s.is_float:
        return 2.0
    bits = int(plan.sig_int[j, cp.S_LENGTH])
    return (2**bits - 1) * s.resolution_si / max(s.maximum_si - s.minimum_si, 1e-300)


@pytest.mark.parametrize("dbc", DBC_NAMES)
def test_receive_limits_are_the_emulators(dbc):
    codec, plan = CODECS[dbc], PLANS[dbc]
    ranges = CanSide._rx_ranges(types.SimpleNamespace(codec=codec))
    for k, frame in enumerate(plan.frame_names):
        rows = [(plan.signal_names[j], plan.sig_real[j, cp.R_ACC_LO_SI], plan.sig_real[j, cp.R_ACC_HI_SI])
                for j in plan.rows(k)]
        assert [(s, _bits(lo), _bits(hi)) for s, lo, hi in rows] == \
            [(s, _bits(lo), _bits(hi)) for s, lo, hi in ranges[frame]]


def test_unpack_frames_batch_with_unknown_ids():
    dbc = DBC_NAMES[0]
    codec, plan = CODECS[dbc], PLANS[dbc]
    rng = _rng("batch")
    frames = plan.frame_names
    datas = [plan.encode(f, _random_values(codec, f, rng), i) for i, f in enumerate(frames)]
    data = np.frombuffer(b"".join(datas) + bytes(8), dtype=np.uint8)
    ids = np.array([plan.frames[k, cp.F_ID] for k in range(len(frames))] + [0x7FE], dtype=np.int64)
    ext = np.zeros(len(ids), dtype=np.uint8)
    dlcs = np.full(len(ids), 8, dtype=np.int64)
    offsets = np.arange(len(ids), dtype=np.int64) * 8
    meas = plan.new_vector()
    refused = np.zeros(len(plan.signal_names), dtype=np.uint8)
    results = np.zeros(len(ids), dtype=np.int64)
    cp.unpack_frames(plan.frames, plan.sig_int, plan.sig_real, plan.lookup, ids, ext, dlcs, data, offsets, meas,
                     refused, results)
    assert list(results) == [i % 16 for i in range(len(frames))] + [cp.UNKNOWN_FRAME]
    for k, f in enumerate(frames):
        values, _c = codec.decode(_message(plan, k, datas[k]))[1:]
        for name, v in values.items():
            assert _bits(meas[plan.index[name]]) == _bits(v)


# ------------------------------------------------------------------ timing (printed, never asserted)
def _ns_per(fn, n: int) -> float:
    fn()
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, (time.perf_counter_ns() - t0) / n)
    return best


def _time_frame(codec: CanCodec, plan: cp.CanPlan, frame: str) -> str:
    """One line: ns per pack / unpack called from Python, and per frame of a 1000-frame kernel loop."""
    f, s, r, lk = plan.frames, plan.sig_int, plan.sig_real, plan.lookup
    k = plan.frame(frame)
    values = _random_values(codec, frame, _rng("timing"))
    cmd = plan.new_vector()
    for name, v in values.items():
        cmd[plan.index[name]] = v
    buf, meas = np.zeros(8 * 1000, dtype=np.uint8), plan.new_vector()
    refused = np.zeros(len(plan.signal_names), dtype=np.uint8)
    n, reps, loops = 1000, 20000, 200
    ks, counters, offsets = np.full(n, k), np.arange(n), np.arange(n) * 8
    ids, ext, dlcs = np.full(n, f[k, cp.F_ID]), np.zeros(n, dtype=np.uint8), np.full(n, 8)
    codes, results = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    msg = codec.encode(frame, values, counter=3)
    ns = {
        "pack": _ns_per(lambda: [cp.pack_frame(f, s, r, k, cmd, 3, buf, 0) for _ in range(reps)], reps),
        "pack_loop": _ns_per(lambda: [cp.pack_frames(f, s, r, ks, cmd, counters, buf, offsets, codes)
                                      for _ in range(loops)], n * loops),
        "unpack": _ns_per(lambda: [cp.unpack_frame(f, s, r, k, buf, 0, 8, meas, refused) for _ in range(reps)],
                          reps),
        "unpack_loop": _ns_per(lambda: [cp.unpack_frames(f, s, r, lk, ids, ext, dlcs, buf, offsets, meas, refused,
                                                         results) for _ in range(loops)], n * loops),
        "encode": _ns_per(lambda: [codec.encode(frame, values, counter=3) for _ in range(2000)], 2000),
        "decode": _ns_per(lambda: [codec.decode(msg) for _ in range(2000)], 2000),
    }
    assert (codes == cp.PACK_OK).all() and (results >= 0).all()
    return (f"{frame} ({len(values)} signals): pack {ns['pack']:.0f} ns from Python, {ns['pack_loop']:.1f} ns "
            f"in a 1000-frame kernel loop; unpack {ns['unpack']:.0f} ns / {ns['unpack_loop']:.1f} ns (id lookup "
            f"included); CanCodec encode {ns['encode']:.0f} ns, decode {ns['decode']:.0f} ns")


def test_print_ns_per_frame(capsys):
    dbc = DBC_NAMES[0]
    lines = [_time_frame(CODECS[dbc], PLANS[dbc], frame) for frame in ("STAND_Speeds", "RIG_Command", "STAND_Status")]
    with capsys.disabled():
        print("\n" + "\n".join(lines))
