"""The emulator takes frames when they arrive, between its ticks: the echo and commands.

* ``TEST_Echo`` is answered with ``STAND_Echo`` carrying the same token, by both stands' emulators
  (``rig emulate`` as a child process);
* a ``RIG_Command`` and a ``TEST_Echo`` that arrive while the loop waits for its next tick are taken
  by the wait itself: the command is in force and the echo answered before that tick runs (checked
  on the model's time, which only a tick advances -- nothing here asserts a wall-clock duration;
  this VM stalls for up to 200 ms).
"""
from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import can
import pytest

from drivers.can_codec import CanCodec
from stands.kes.profile import kes_codec
from drivers.modbus_map import load_register_map
from rig.simulate import load_stand
from sim_hw.emulator import Emulator
from sim_hw.launcher import EmulatorProcess

ROOT = Path(__file__).resolve().parents[2]
A7V = (ROOT / "config" / "stands" / "a7v_zm44_kes.yaml", ROOT / "config" / "can" / "a7v_zm44_kes.dbc")
KES = (ROOT / "config" / "stands" / "kes.yaml", ROOT / "config" / "can" / "kes.dbc")
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"


def _answers(bus: can.Bus, codec: CanCodec, timeout_s: float) -> list[tuple[float, int]]:
    """Every STAND_Echo (token, counter) that arrives within ``timeout_s`` of the last one, the first
    within ``timeout_s``."""
    out = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is None or msg.arbitration_id != codec.frame_id("STAND_Echo"):
            continue
        _name, values, counter = codec.decode(msg)
        out.append((values["stand/echo_token"], counter))
        end = time.monotonic() + 0.5
    return out


@pytest.fixture
def channel():
    d = tempfile.mkdtemp(prefix="rig-can-echo-")
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.mark.parametrize("stand", [A7V, KES], ids=["a7v", "kes"])
def test_the_emulator_answers_each_echo_with_its_token(stand, channel):
    cfg, dbc = stand
    codec = CanCodec(dbc) if stand is A7V else kes_codec(dbc)
    emu = EmulatorProcess(cfg, channel)
    try:
        emu.wait_ready(120.0)
        bus = can.Bus(interface="rig_unix", channel=channel)
        try:
            tokens = [0.0, 1.0, 4242.0, 65535.0]
            for i, token in enumerate(tokens):
                bus.send(codec.encode("TEST_Echo", {"test/echo_token": token}, counter=i))
            got = _answers(bus, codec, 20.0)
        finally:
            bus.shutdown()
        assert [t for t, _c in got] == tokens
        assert [c for _t, c in got] == [0, 1, 2, 3]          # STAND_Echo's own rolling counter
        stopped = emu.stop()
    finally:
        if emu.proc.poll() is None:
            emu.stop()
    assert stopped is not None and stopped["counters"]["echoes"] == len(tokens)
    assert stopped["counters"].get("can_rx_decode_errors", 0) == 0


def test_a_frame_between_ticks_is_taken_before_the_next_tick(channel):
    cfg, dbc = A7V
    codec = CanCodec(dbc)
    emu = Emulator(load_stand(cfg), codec, load_register_map(RMAP), can_channel=channel, modbus_port=0,
                   out=lambda line: None)
    emu.start()
    bus = can.Bus(interface="rig_unix", channel=channel)
    try:
        assert emu.model.command("a7v/displacement_setpoint") != pytest.approx(0.5)
        t_model = emu.model.t
        bus.send(codec.encode("RIG_Command", {"a7v/displacement_setpoint": 0.5, "valve/relief_setpoint": 20e5,
                                              "valve/relief_active": 1.0}, counter=0))
        bus.send(codec.encode("TEST_Echo", {"test/echo_token": 77.0}, counter=0))
        emu._wait_tick(time.perf_counter_ns() + 300_000_000)     # the loop waiting for a tick 0.3 s away
        assert emu.model.t == t_model                             # no tick ran ...
        assert emu.model.command("a7v/displacement_setpoint") == pytest.approx(0.5)   # ... the command is in force
        assert emu.model.command("valve/relief_active") == 1.0
        assert [t for t, _c in _answers(bus, codec, 5.0)] == [77.0]  # ... and the echo answered
        counters = emu.counters()
        assert counters["rx_wakeups"] >= 1 and counters["echoes"] == 1 and counters["commands_can"] == 1
    finally:
        bus.shutdown()
        emu.close()
