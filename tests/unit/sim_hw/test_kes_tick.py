"""The compiled KES tick (stands/kes/tick.py) against its Python reference (stands/kes/reference.py), bit for bit.

The stepped stand: a compiled and a reference :class:`KesSteppedStand` with
the same seed get the same commands and the same fault switches at the same
reads; after every read their signal tables (values and ages), flags, model
states and rows must be equal to the bit (``tobytes``), over a normal run
(long enough to refill the noise buffer) and with every fault switched:
sensor faults (bias, freeze and re-freeze, latency long enough to grow the
latency ring), saturation, wire faults (can_drop, modbus_silence,
modbus_exception), trips (overspeed forced and real, estop,
containment_open, heartbeat lost), the physics faults, killed, and an
operator reset.

The emulator: a compiled and a reference :class:`KesEmulator`, started
offline (:func:`stands.kes.reference.start_offline`: no bus, no Modbus
server, no wall clock), get the same commands, fault switches, heartbeats
and iteration times (one tick per iteration, some with none, some
catching up several); after every iteration the datagrams they sent (record
by record, the wall-clock stamp left out), their counters, flags, states,
models and Modbus registers must be equal.
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.can_records import RECORD_SIZE
from stands.kes.profile import kes_codec, load_kes_register_map
from stands.kes.params import load_kes_stand_config
from stands.kes.emulator import KesEmulator
from stands.kes.faults import KesFaultSwitches
from stands.kes.reference import KesEmulatorReference, KesSteppedStandReference, start_offline
from stands.kes.stepped_stand import KesSteppedStand

ROOT = Path(__file__).resolve().parents[3]
RPM = math.pi / 30.0
DRIVE = {"drive/enable": 1.0, "drive/torque_setpoint": 80.0, "brake/torque_setpoint": 0.0}


@pytest.fixture(scope="module")
def cfg():
    return load_kes_stand_config(ROOT / "config" / "stands" / "kes.yaml")


def _stepped_pair(cfg, seed=1, speed=0.0):
    pair = (KesSteppedStand(cfg, seed=seed), KesSteppedStandReference(cfg, seed=seed))
    for s in pair:
        s.configure()
        if speed:
            s.model.reset(speed_rad_s=speed)
        s.activate()
    return pair


def _stepped_state(s, m) -> tuple:
    return (m.table.values.tobytes(), m.age_s.tobytes(), s._bits, s.model.y.tobytes(), s.model.u.tobytes(),
            s.last_row.tobytes(), s._true_max.tobytes())


def _run_stepped(pair, reads, period=1e-3, actions=None, commands=DRIVE):
    """``reads`` reads of ``period``; ``actions[i](stand)`` before read ``i``; compare after every read."""
    t = 0.0
    actions = actions or {}
    for i in range(reads):
        t = (i + 1) * period
        for s in pair:
            if i in actions:
                actions[i](s)
        states = []
        for s in pair:
            m = s.read(t, period)
            states.append(_stepped_state(s, m))
            if s.state.value == "active":
                s.write(t, period, commands)
        assert states[0] == states[1], f"read {i} (t = {t:.3f} s) differs"
    return pair


def test_normal_run_equal_bit_for_bit(cfg):
    a, b = _run_stepped(_stepped_pair(cfg, seed=3), 2500)          # the noise buffer refills at 1024
    assert a.model.state()["kes/speed"] > 15.0
    assert a.flags == b.flags and not a.tripped


def test_longer_read_period_equal(cfg):
    _run_stepped(_stepped_pair(cfg, seed=4), 300, period=0.01)


def _inject(kind, target=None, value=1.0, t=0.05):
    return {0: lambda s: s.inject(t, kind, target, value)}


FAULTS = {
    "bias": _inject("bias", "kes/speed", 3.0),
    "bias_saturates": _inject("bias", "kes/housing_pressure", 2e5),
    "freeze": {0: lambda s: s.inject(0.02, "freeze", "kes/shaft_torque"),
               200: lambda s: s.faults.set("freeze", False, "kes/shaft_torque"),
               300: lambda s: s.faults.set("freeze", True, "kes/shaft_torque"),
               350: lambda s: s.faults.set("freeze", True, "kes/shaft_torque")},          # stays frozen
    "latency": _inject("latency", "kes/speed", 0.02),
    "latency_long": {0: lambda s: s.inject(0.01, "latency", "drive/power", 1.5),       # > the first ring
                     1800: lambda s: s.faults.set("latency", False, "drive/power")},
    "latency_longer": {0: lambda s: s.inject(0.01, "latency", "drive/power", 0.6),       # the ring wraps,
                       2600: lambda s: s.faults.set("latency", True, "drive/power", 1.5)},  # then grows
    "can_drop": _inject("can_drop", value=0.3),
    "can_drop_all": _inject("can_drop", value=1.0),
    "modbus_silence": _inject("modbus_silence"),
    "modbus_exception": _inject("modbus_exception", value=4.0),
    "overspeed": _inject("overspeed"),
    "estop": _inject("estop"),
    "containment_open": _inject("containment_open"),
    "vacuum_loss": _inject("vacuum_loss"),
    "bearing_overheat": _inject("bearing_overheat", value=3000.0),
    "vibration_rise": _inject("vibration_rise", value=0.005),
    "brake_failure": _inject("brake_failure", value=0.5),
    "heartbeat_loss": _inject("heartbeat_loss"),
    "killed": _inject("killed"),
    "reset": {0: lambda s: s.inject(0.02, "estop"), 100: lambda s: s.operator_reset()},
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_fault_equal_bit_for_bit(cfg, fault):
    reads = {"latency_long": 2000, "latency_longer": 3400}.get(fault, 400)
    a, b = _run_stepped(_stepped_pair(cfg, seed=5), reads, actions=FAULTS[fault])
    assert a.t_fault is not None
    if fault in ("overspeed", "estop", "containment_open", "heartbeat_loss"):
        assert a.tripped
    if fault == "bias_saturates":
        assert a.flags["sensor"]
    if fault == "reset":
        assert not a.tripped and a.model.state()["kes/speed"] > 0.0
    if fault == "latency_long":
        assert a.faults.history.shape[2] > 1024                         # the ring grew
    if fault == "latency_longer":
        assert a.faults.history.shape[2] == 4096                         # grown twice, once wrapped


def test_real_overspeed_trips_alike(cfg):
    pair = _stepped_pair(cfg, seed=6, speed=8399.0 * RPM)
    a, _b = _run_stepped(pair, 300, commands={"drive/enable": 1.0, "drive/torque_setpoint": 200.0})
    assert a.flags["overspeed"] and a.model.input("drive/enable") == 0.0


# ---- the emulator -------------------------------------------------------------------------------
MS = 1_000_000


def _emulator_pair(cfg, seed=1, speed=0.0):
    codec, rmap = kes_codec(), load_kes_register_map()
    pair = tuple(cls(cfg, codec, rmap, can_channel="unused", modbus_port=0, faults=KesFaultSwitches(seed=seed),
                     seed=seed) for cls in (KesEmulator, KesEmulatorReference))
    for e in pair:
        start_offline(e)
        if speed:
            e.model.reset(speed_rad_s=speed)
    return pair


def _records(datagrams) -> list[bytes]:
    out = []
    for d in datagrams:
        for off in range(0, len(d), RECORD_SIZE):
            rec = bytearray(d[off:off + RECORD_SIZE])
            rec[8:16] = bytes(8)                                         # the wall-clock stamp
            out.append(bytes(rec))
    return out


def _emulator_state(e) -> tuple:
    registers = {name: e.server.value(name) for name, s in e.map.signals.items() if not s.writable}
    return (_records(e.bus.datagrams), dict(e._n), dict(e._flags), e._state, e.model.tick_index,
            e.model.y.tobytes(), e.model.u.tobytes(), e._row.tobytes(), registers)


def _ticks(i: int) -> int:
    """Ticks of iteration ``i``: mostly one, now and then none or a catch-up of seven."""
    return 0 if i % 97 == 13 else 7 if i % 89 == 41 else 1


def _run_emulator(pair, iterations, actions=None, commands=DRIVE, heartbeat_until=None):
    """``iterations`` loop iterations; ``actions[i](emulator)`` before iteration ``i``; compare after each."""
    actions = actions or {}
    done = 0
    for i in range(iterations):
        n = _ticks(i)
        done += n
        now = done * MS + (i % 3) * 1000                                 # a little jitter of the loop
        states = []
        for e in pair:
            if i in actions:
                actions[i](e)
            if heartbeat_until is not None and i <= heartbeat_until:
                e._hb_seen, e._hb_last_ns = True, now
            e.bus.datagrams.clear()
            e._queue(dict(commands), "can")
            e._apply_commands()
            e._supervise(now)
            e._step(n, now)
            states.append(_emulator_state(e))
        assert states[0] == states[1], f"iteration {i} differs"
    return pair


def _switch(kind, target=None, value=1.0, on=True):
    return lambda e: e.faults.set(kind, on, target, value)


EMULATOR_FAULTS = {
    "bias": {20: _switch("bias", "kes/speed", 3.0)},
    "bias_saturates": {20: _switch("bias", "kes/housing_pressure", 2e5)},
    "freeze": {20: _switch("freeze", "brake/torque"), 200: _switch("freeze", "brake/torque", on=False),
               300: _switch("freeze", "brake/torque"), 350: _switch("freeze", "brake/torque")},
    "latency": {20: _switch("latency", "kes/speed", 0.02)},
    "latency_long": {10: _switch("latency", "drive/power", 1.5),
                     1800: _switch("latency", "drive/power", on=False)},
    "can_drop": {20: _switch("can_drop", value=0.3)},
    "can_drop_all": {20: _switch("can_drop", value=1.0)},
    "modbus_silence": {20: _switch("modbus_silence")},
    "modbus_exception": {20: _switch("modbus_exception", value=4.0)},
    "overspeed": {20: _switch("overspeed")},
    "estop": {20: _switch("estop")},
    "containment_open": {20: _switch("containment_open")},
    "vacuum_loss": {20: _switch("vacuum_loss")},
    "bearing_overheat": {20: _switch("bearing_overheat", value=3000.0)},
    "vibration_rise": {20: _switch("vibration_rise", value=0.005)},
    "brake_failure": {20: _switch("brake_failure", value=0.5)},
    "reset": {20: _switch("estop"), 150: _switch("clear_all"), 151: lambda e: setattr(e, "_reset_requested", True)},
}


def test_emulator_normal_run_equal_bit_for_bit(cfg):
    a, b = _run_emulator(_emulator_pair(cfg, seed=3), 2500)             # the noise buffer refills at 1024
    assert a._n["can_tx"] > 2000 * 3 and a._n["modbus_pushes"] > 100
    assert not a._tripped() and a.model.state()["kes/speed"] > 15.0


@pytest.mark.parametrize("fault", sorted(EMULATOR_FAULTS))
def test_emulator_every_fault_equal_bit_for_bit(cfg, fault):
    iterations = 2000 if fault == "latency_long" else 400
    a, b = _run_emulator(_emulator_pair(cfg, seed=5), iterations, actions=EMULATOR_FAULTS[fault])
    if fault in ("overspeed", "estop", "containment_open"):
        assert a._tripped() and a._state == 3
    if fault == "bias_saturates":
        assert a._flags["sensor"] and a._n["sensor_saturated"] > 0
    if fault.startswith("can_drop"):
        assert a._n["can_tx_dropped_fault"] > 0
    if fault == "latency_long":
        assert a.faults.history.shape[2] > 1024                         # the ring grew
    if fault == "reset":
        assert not a._tripped() and a._n["operator_resets"] == 1


def test_emulator_heartbeat_lost_and_real_overspeed_alike(cfg):
    a, _b = _run_emulator(_emulator_pair(cfg, seed=7), 200, heartbeat_until=100)
    assert a._flags["heartbeat_lost"]
    a, _b = _run_emulator(_emulator_pair(cfg, seed=8, speed=8399.0 * RPM), 300,
                          commands={"drive/enable": 1.0, "drive/torque_setpoint": 200.0})
    assert a._flags["overspeed"] and a.model.input("drive/enable") == 0.0
