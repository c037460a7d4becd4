"""The A7V emulator's compiled iteration (sim_hw/a7v_tick.py) against its Python reference, bit for bit.

A compiled :class:`sim_hw.emulator.Emulator` and a
:class:`sim_hw.a7v_reference.EmulatorReference`, started offline
(:func:`sim_hw.emulator_offline.start_offline`: no bus, no Modbus server, no
wall clock), with fault switches of the same seed, get the same commands,
fault switches, heartbeats and iteration times (one tick per iteration, some
with none, some catching up several); after every iteration the datagrams
they sent (record by record, the wall-clock stamp left out), their counters,
flags, states, models (state, ramp, energy accumulators, the newest row) and
Modbus registers must be equal: over a normal run, and with every fault of
sim_hw/faults.py switched -- can_drop (a share and all), freeze (and
re-freeze), bias (also one that saturates a DBC range), latency (also one
long enough to grow the latency ring), modbus_silence, modbus_exception,
forced overpressure and overspeed, a real overpressure (a bias past the
limit) and overspeed (the model started above the limit), estop, the
heartbeat lost, and an operator reset.
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.can_codec import CanCodec
from drivers.can_records import RECORD_SIZE
from drivers.modbus_map import load_register_map
from rig.simulate import load_stand
from sim_hw.a7v_reference import EmulatorReference
from sim_hw.emulator import Emulator
from sim_hw.emulator_offline import start_offline
from sim_hw.faults import FaultSwitches

ROOT = Path(__file__).resolve().parents[3]
RPM = math.pi / 30.0
BAR = 1e5
DRIVE = {"em/enable": 1.0, "a7v/displacement_setpoint": 1.0, "valve/relief_active": 1.0,
         "valve/relief_setpoint": 30.0 * BAR}
MS = 1_000_000


@pytest.fixture(scope="module")
def stand():
    return (load_stand(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"),
            CanCodec(ROOT / "config" / "can" / "a7v_zm44_kes.dbc"),
            load_register_map(ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"))


def _pair(stand, seed=1, speeds=None):
    cfg, codec, rmap = stand
    pair = tuple(cls(cfg, codec, rmap, can_channel="unused", modbus_port=0, faults=FaultSwitches(seed=seed))
                 for cls in (Emulator, EmulatorReference))
    for e in pair:
        start_offline(e)
        if speeds:
            e.model.reset(speeds)
    return pair


def _records(datagrams) -> list[bytes]:
    out = []
    for d in datagrams:
        for off in range(0, len(d), RECORD_SIZE):
            rec = bytearray(d[off:off + RECORD_SIZE])
            rec[8:16] = bytes(8)                                         # the wall-clock stamp
            out.append(bytes(rec))
    return out


def _state(e) -> tuple:
    m = e.model
    registers = {name: e.server.value(name) for name, s in e.map.signals.items() if not s.writable}
    frames = {name: (e._tx_due[name], e._tx_counter[name]) for name, _p, _s in e._tx}
    return (_records(e.bus.datagrams), dict(e._n), dict(e._flags), e._state, m.tick_index, frames,
            m.y.tobytes(), m.ws.tobytes(), m.u.tobytes(), m.acc.tobytes(), e._row.tobytes(), registers)


def _ticks(i: int) -> int:
    """Ticks of iteration ``i``: mostly one, now and then none (idle) or a catch-up of seven."""
    return 0 if i % 97 == 13 else 7 if i % 89 == 41 else 1


def _run(pair, iterations, actions=None, commands=DRIVE, heartbeat_until=None):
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
            states.append(_state(e))
        assert states[0] == states[1], f"iteration {i} differs"
    return pair


def _switch(kind, target=None, value=1.0, on=True):
    return lambda e: e.faults.set(kind, on, target, value)


FAULTS = {
    "bias": {20: _switch("bias", "em/speed", 3.0)},
    "bias_saturates": {20: _switch("bias", "a7v/torque", 1000.0), 300: _switch("bias", "a7v/torque", on=False)},
    "bias_overpressure": {50: _switch("bias", "hst/pressure", 120.0 * BAR)},
    "freeze": {20: _switch("freeze", "hst/pressure"), 200: _switch("freeze", "hst/pressure", on=False),
               300: _switch("freeze", "hst/pressure"), 350: _switch("freeze", "hst/pressure")},
    "latency": {20: _switch("latency", "em/speed", 0.02)},
    "latency_long": {10: _switch("latency", "a7v/torque", 1.5),
                     1800: _switch("latency", "a7v/torque", on=False)},
    "can_drop": {20: _switch("can_drop", value=0.3)},
    "can_drop_all": {20: _switch("can_drop", value=1.0), 200: _switch("can_drop", on=False)},
    "modbus_silence": {20: _switch("modbus_silence")},
    "modbus_exception": {20: _switch("modbus_exception", value=4.0)},
    "overpressure": {20: _switch("overpressure")},
    "overspeed": {20: _switch("overspeed")},
    "estop": {20: _switch("estop")},
    "reset": {20: _switch("estop"), 150: _switch("clear_all"), 151: lambda e: setattr(e, "_reset_requested", True)},
}


def test_normal_run_equal_bit_for_bit(stand):
    a, b = _run(_pair(stand, seed=3), 2500)
    fastest = min(s.poll_period_s for s in stand[2].signals.values())      # the map's fastest poll [s]
    assert a._n["can_tx"] > 2000 * 3 and a._n["modbus_pushes"] >= 0.9 * 2.5 / fastest
    assert not a._tripped() and a.model.state()["em/speed"] > 100.0


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_every_fault_equal_bit_for_bit(stand, fault):
    iterations = 2000 if fault == "latency_long" else 400
    a, b = _run(_pair(stand, seed=5), iterations, actions=FAULTS[fault])
    if fault in ("overpressure", "overspeed", "estop", "bias_overpressure"):
        assert a._tripped() and a._state == 3
    if fault == "bias_overpressure":
        assert a._flags["overpressure"] and a._n["trip_overpressure"] == 1
    if fault == "bias_saturates":
        assert a._flags["sensor"] and a._n["sensor_saturated"] > 0
    if fault.startswith("can_drop"):
        assert a._n["can_tx_dropped_fault"] > 0
    if fault == "latency_long":
        assert a.faults.history.shape[2] > 1024                         # the ring grew
    if fault == "reset":
        assert not a._tripped() and a._n["operator_resets"] == 1


def test_heartbeat_lost_and_real_overspeed_alike(stand):
    a, _b = _run(_pair(stand, seed=7), 200, heartbeat_until=100)
    assert a._flags["heartbeat_lost"]
    a, _b = _run(_pair(stand, seed=8, speeds={"em/speed": 3100.0 * RPM, "kes1/speed": 3100.0 * RPM}), 300)
    assert a._flags["overspeed"] and a.model.command("em/enable") == 0.0
