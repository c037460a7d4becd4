"""Bad input on the wire, on both sides: each kind is counted, logged and met by its defined reaction.

Controller side (:class:`drivers.wire_stand.WireStand`, receive side in the
``rig-wire-io`` helper process and in threads): the test plays the STAND
node itself on a private ``rig_unix`` channel with python-can, so every
count is exact, and serves the register map with the real
:class:`sim_hw.modbus_server.ModbusServer` on loopback.  Kinds and reactions
(drivers/wire_io.py):

* unknown id: dropped, ``can_unknown_id``;
* STAND id with the wrong length: dropped, ``can_wrong_length``;
* remote frame on a STAND id: dropped, ``can_decode_errors``;
* repeated rolling counter (a stale frame): not taken, the value is kept and
  its age grows, ``can_counter_repeated``;
* skipped rolling counter: taken, ``can_counter_skipped``;
* CAN value outside the DBC range: that signal is not taken and its age
  grows, ``can_out_of_range``;
* Modbus value out of range or NaN: not taken, its age grows,
  ``modbus_out_of_range``;
* Modbus exception responses: the values are kept and their ages grow, no
  trip, ``modbus_exceptions``;
* Modbus timeouts (a silent server): bounded requests, a reconnect, no trip,
  ``modbus_timeouts``.

Emulator side (``rig emulate``, counters in its stop report): unknown id,
wrong length, remote frame, repeated and skipped counters, out-of-range and
NaN values (the frame is refused: the previous command stays in force).

Every kind is also logged: a WARNING from the receive side (the test's own
log with ``io="thread"`` and ``io="inline"``, the helper's stderr with ``io="process"``, the
emulator's stderr).  No test asserts timing; every wait is a generous bound
on a condition.
"""
from __future__ import annotations

import asyncio
import logging
import math
import os
import shutil
import struct
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest

from drivers.can_codec import CanCodec
from drivers.modbus_map import load_register_map
from drivers.stand import Lifecycle
from drivers.wire_stand import WireStand
from rig.simulate import load_stand
from sim_hw.launcher import EmulatorProcess
from sim_hw.modbus_server import ModbusServer

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
BAR = 1e5
READY_TIMEOUT_S = 120.0      # the first start may compile the numba kernels
WAIT_S = 15.0                # generous bound for anything that should take milliseconds


def wait_for(cond, timeout: float, what: str, poll: float = 0.01):
    """Wait until ``cond()`` is truthy; return its value or fail naming ``what``."""
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


@pytest.fixture(scope="module")
def cfg():
    return load_stand(STAND)


@pytest.fixture(scope="module")
def codec():
    return CanCodec(DBC)


@pytest.fixture(scope="module")
def rmap():
    return load_register_map(RMAP)


@pytest.fixture
def channel():
    d = tempfile.mkdtemp(prefix="rigwf", dir="/tmp")     # UNIX socket paths are limited to 107 bytes
    yield os.path.join(d, "can")
    shutil.rmtree(d, ignore_errors=True)


class FakeStand:
    """The STAND node played by the test: frames with chosen counters, values and raw bytes."""

    def __init__(self, channel: str, codec: CanCodec) -> None:
        self.codec = codec
        self.bus = can.Bus(interface="rig_unix", channel=channel)
        self.counter: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def frame(self, name: str, values: dict[str, float], counter: int | None = None,
              raw: dict[int, int] | None = None) -> can.Message:
        """Encode ``name`` (next counter unless given); then overwrite data bytes ``raw`` {index: byte}."""
        if counter is None:
            counter = self.counter[name]
            self.counter[name] += 1
        msg = self.codec.encode(name, values, counter=counter)
        if raw:
            data = bytearray(msg.data)
            for i, b in raw.items():
                data[i] = b
            msg.data = data
        return msg

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg, timeout=0.5)

    def keep_sending(self, name: str, values: dict[str, float]) -> None:
        """Send ``name`` every 5 ms until :meth:`quiet` (to bring a receive side up)."""
        def run():
            while not self._stop.is_set():
                self.send(self.frame(name, values))
                time.sleep(0.005)
        self._stop.clear()
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def quiet(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def close(self) -> None:
        self.quiet()
        self.bus.shutdown()


@pytest.fixture
def modbus(rmap):
    srv = ModbusServer(rmap, port=0)
    srv.start()
    yield srv
    srv.stop()


def poke_raw(server: ModbusServer, name: str, registers: list[int]) -> None:
    """Put raw registers into the served datastore, past the server's saturation (a broken sensor)."""
    s = server.map.signal(name)
    asyncio.run_coroutine_threadsafe(server._store([(s, list(registers))]), server._loop).result(10.0)


PRESSURES = {"hst/pressure": 10 * BAR, "a7v/control_pressure": 2 * BAR}


class HelperStderr:
    """Point fd 2 at a file while the ``rig-wire-io`` helper is spawned, so the test can read what it logs."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> "HelperStderr":
        self._file = open(self.path, "w")
        self._saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)       # the spawned child inherits this fd 2
        return self

    def __exit__(self, *exc: object) -> None:
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._file.close()

    def text(self) -> str:
        return self.path.read_text(errors="replace")


@pytest.fixture(params=["inline", "process", "thread"])
def controller(request, channel, codec, rmap, cfg, modbus, tmp_path):
    """A configured WireStand (receive side per the parameter) fed by a FakeStand and a ModbusServer."""
    fake = FakeStand(channel, codec)
    stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=modbus.address[1],
                      io=request.param, configure_timeout_s=10.0)
    fake.keep_sending("STAND_Pressures", PRESSURES)       # until the receive side has seen one
    helper = HelperStderr(tmp_path / "rig-wire-io.stderr")
    try:
        with helper:
            stand.configure()
    finally:
        fake.quiet()
    stand.fake, stand.server, stand.io_kind, stand.helper_stderr = fake, modbus, request.param, helper
    yield stand
    stand.shutdown()
    fake.close()


def _delta(stand: WireStand, before: dict, key: str) -> int:
    return stand.stats()[key] - before[key]


def _aged(stand: WireStand, name: str, than: float) -> bool:
    return stand.read(0.0, 1e-3).age(name) > than


def _warned(stand, caplog, *needles: str) -> None:
    """Each needle appears in a WARNING of the receive side (log records, or the helper's stderr)."""
    def text() -> str:
        if stand.io_kind == "inline":
            stand.read(0.0, 1e-3)               # the loop's read is what takes (and judges) the frames
        if stand.io_kind in ("thread", "inline"):
            return "\n".join(r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)
        return stand.helper_stderr.text()

    for needle in needles:
        wait_for(lambda: needle in text(), WAIT_S, f"a warning containing {needle!r}")
    if stand.io_kind == "process":
        assert "rig-wire-io: WARNING" in text()


def test_bad_can_frames_are_counted_logged_and_not_taken(caplog, controller, codec):
    caplog.set_level(logging.WARNING)
    stand, fake = controller, controller.fake
    def settled() -> bool:                              # the start-up frames are all in
        before = stand.stats()["can_frames_received"]
        time.sleep(0.3)
        return stand.stats()["can_frames_received"] == before
    wait_for(settled, WAIT_S, "the start-up frames received")
    c = fake.counter["STAND_Pressures"]                 # the next counter of the good sequence
    n = stand.stats()["can_frames_received"]
    fake.send(fake.frame("STAND_Pressures", PRESSURES, counter=c))
    fake.counter["STAND_Pressures"] = c + 1
    wait_for(lambda: stand.stats()["can_frames_received"] > n, WAIT_S, "the good frame received")
    s0 = stand.stats()
    assert s0["can_decode_errors"] == s0["can_out_of_range"] == s0["can_counter_repeated"] == 0

    # unknown id, wrong length, a remote frame on a STAND id: dropped
    fake.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
    fake.send(can.Message(arbitration_id=0x1ABCDE, data=bytes(8), is_extended_id=True))
    fake.send(can.Message(arbitration_id=codec.frame_id("STAND_Pressures"), data=bytes(5), is_extended_id=False))
    fake.send(can.Message(arbitration_id=codec.frame_id("STAND_Speeds"), is_remote_frame=True, dlc=8,
                          is_extended_id=False))
    wait_for(lambda: _delta(stand, s0, "can_decode_errors") == 4, WAIT_S, "four undecodable frames counted")
    s = stand.stats()
    assert _delta(stand, s0, "can_unknown_id") == 2 and _delta(stand, s0, "can_wrong_length") == 1
    assert s["can_frames_received"] == s0["can_frames_received"]
    _warned(stand, caplog, "0x7AB is not in", "0x1ABCDE is not in", "5 data bytes",
            "a remote frame")

    # a repeated counter: the frame is stale, its (different) value is not taken; the age grows
    fake.send(fake.frame("STAND_Pressures", {"hst/pressure": 20 * BAR, "a7v/control_pressure": 2 * BAR},
                         counter=c))
    wait_for(lambda: _delta(stand, s0, "can_counter_repeated") == 1, WAIT_S, "the repeated counter counted")
    m = stand.read(0.0, 1e-3)
    assert m["hst/pressure"] == pytest.approx(10 * BAR, abs=0.01 * BAR)
    wait_for(lambda: _aged(stand, "hst/pressure", 0.3), WAIT_S, "the pressure's age growing past 0.3 s")
    assert stand.read(0.0, 1e-3)["hst/pressure"] == pytest.approx(10 * BAR, abs=0.01 * BAR)
    _warned(stand, caplog, "repeated (stale frame)")

    # a value outside the DBC range (raw 0xFFFF = 654 bar > 400 bar): that signal is not taken,
    # the frame's other signal is
    age_before = stand.read(0.0, 1e-3).age("hst/pressure")
    fake.send(fake.frame("STAND_Pressures", {"hst/pressure": 10 * BAR, "a7v/control_pressure": 3 * BAR},
                         raw={0: 0xFF, 1: 0xFF}))
    wait_for(lambda: _delta(stand, s0, "can_out_of_range") == 1, WAIT_S, "the out-of-range value counted")
    m = stand.read(0.0, 1e-3)
    assert m["hst/pressure"] == pytest.approx(10 * BAR, abs=0.01 * BAR) and m.age("hst/pressure") > age_before
    assert m["a7v/control_pressure"] == pytest.approx(3 * BAR, abs=0.01 * BAR)
    assert m.age("a7v/control_pressure") < m.age("hst/pressure")
    _warned(stand, caplog, "hst/pressure = 6.5", "outside the DBC range")

    # out of range in other frames: displacement raw 0xFFFF (6.55 > 1), state 15 (> 4)
    fake.send(fake.frame("STAND_A7V", {"a7v/displacement": 0.5, "a7v/spool_position": 0.0},
                         raw={0: 0xFF, 1: 0xFF}))
    status = {"stand/state": 1, "stand/fault_overpressure": 0, "stand/fault_overspeed": 0,
              "stand/fault_estop": 0, "stand/fault_heartbeat_lost": 0, "stand/fault_sensor": 0}
    msg = fake.frame("STAND_Status", status)
    msg.data[0] = (msg.data[0] & 0xF0) | 0x0F
    fake.send(msg)
    wait_for(lambda: _delta(stand, s0, "can_out_of_range") == 3, WAIT_S, "two more out-of-range values")
    m = stand.read(0.0, 1e-3)
    assert math.isnan(m["a7v/displacement"]) and m.age("a7v/displacement") == math.inf   # never taken
    assert m["a7v/spool_position"] == pytest.approx(0.0, abs=1e-6)                      # taken
    assert math.isnan(m["stand/state"])

    # a skipped counter: frames were lost; counted, and the frame is taken
    fake.send(fake.frame("STAND_Pressures", {"hst/pressure": 12 * BAR, "a7v/control_pressure": 2 * BAR},
                         counter=(fake.counter["STAND_Pressures"] + 4) % 16))
    wait_for(lambda: _delta(stand, s0, "can_counter_skipped") == 1, WAIT_S, "the skipped counter counted")
    wait_for(lambda: stand.read(0.0, 1e-3)["hst/pressure"] == pytest.approx(12 * BAR, abs=0.01 * BAR),
             WAIT_S, "the frame after the gap taken")

    # frames of other nodes (RIG, TEST) are not ours: ignored, no error
    ignored = stand.stats()["can_frames_ignored"]
    fake.send(codec.encode("TEST_FaultInjection", {"test/fault_id": 9, "test/fault_target": 0,
                                                   "test/fault_on": 0, "test/fault_value": 0.0}))
    wait_for(lambda: stand.stats()["can_frames_ignored"] > ignored, WAIT_S, "the TEST frame ignored")

    # none of it is a trip: the stand is still configured, readable and can be activated
    s = stand.stats()
    assert s["trips"] == 0 and stand.last_trip is None and stand.state is Lifecycle.INACTIVE
    assert s["can_decode_errors"] - s0["can_decode_errors"] == 4
    assert s["can_counter_repeated"] - s0["can_counter_repeated"] == 1
    assert s["can_out_of_range"] - s0["can_out_of_range"] == 3


def test_bad_modbus_values_are_not_taken_and_their_age_grows(caplog, controller):
    caplog.set_level(logging.WARNING)
    stand, srv = controller, controller.server
    srv.set_measurements({"em/current": 5.0, "em/drive_speed": 100.0})
    wait_for(lambda: stand.read(0.0, 1e-3)["em/current"] == pytest.approx(5.0)
             and stand.read(0.0, 1e-3)["em/drive_speed"] == pytest.approx(100.0, rel=1e-6),
             WAIT_S, "the first Modbus values")
    assert stand.stats()["modbus_out_of_range"] == 0

    poke_raw(srv, "em/current", [20000])                         # 200 A: the range is 0..100 A
    poke_raw(srv, "em/drive_speed", [0x7FC0, 0x0000])            # float32 NaN
    wait_for(lambda: stand.stats()["modbus_out_of_range"] >= 2, WAIT_S, "bad Modbus values counted")
    wait_for(lambda: _aged(stand, "em/current", 1.0) and _aged(stand, "em/drive_speed", 1.0),
             WAIT_S, "the ages of the bad registers growing past 1 s")
    m = stand.read(0.0, 1e-3)
    assert m["em/current"] == pytest.approx(5.0) and m["em/drive_speed"] == pytest.approx(100.0, rel=1e-6)
    assert m.age("em/fault_code") < m.age("em/current")          # the rest is polled as before
    n = stand.stats()["modbus_out_of_range"]
    wait_for(lambda: stand.stats()["modbus_out_of_range"] > n, WAIT_S,
             "every bad sample polled counted (each poll brings one)")
    assert stand.stats()["trips"] == 0 and stand.last_trip is None
    _warned(stand, caplog, "Modbus em/current = 200", "Modbus em/drive_speed = nan")

    srv.set_measurements({"em/current": 6.0, "em/drive_speed": 50.0})  # good values are taken again
    wait_for(lambda: stand.read(0.0, 1e-3)["em/current"] == pytest.approx(6.0)
             and stand.read(0.0, 1e-3)["em/drive_speed"] == pytest.approx(50.0, rel=1e-6),
             WAIT_S, "good values after the bad ones")
    assert stand.read(0.0, 1e-3).age("em/current") < 1.0
    last: list[int] = []

    def counting_stopped() -> bool:               # statistics of rig-wire-io refresh every 0.2 s
        last.append(stand.stats()["modbus_out_of_range"])
        time.sleep(0.5)
        return len(last) >= 3 and last[-1] == last[-2] == last[-3]
    wait_for(counting_stopped, 30.0, "no more bad samples counted once the values are good")


# ---------------------------------------------------------------- Modbus exceptions and silence (emulator)
def _fault_frame(codec: CanCodec, fault_id: int, on: bool, value: float = 0.0, counter: int = 0) -> can.Message:
    return codec.encode("TEST_FaultInjection", {"test/fault_id": fault_id, "test/fault_target": 0,
                                                "test/fault_on": float(on), "test/fault_value": value},
                        counter=counter)


@pytest.fixture
def emulated(channel, codec, rmap, cfg, tmp_path):
    """A WireStand (helper process) against ``rig emulate``, with a test bus for fault frames."""
    emu = EmulatorProcess(STAND, channel)
    test_bus = None
    stand = None
    try:
        port = int(emu.wait_ready(READY_TIMEOUT_S)["modbus_port"])
        test_bus = can.Bus(interface="rig_unix", channel=channel)
        stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, io="process")
        helper = HelperStderr(tmp_path / "rig-wire-io.stderr")
        with helper:
            stand.configure()
        stand.emu, stand.test_bus, stand.helper_stderr = emu, test_bus, helper
        yield stand
    finally:
        if stand is not None:
            stand.shutdown()
        if test_bus is not None:
            test_bus.shutdown()
        emu.stop()


def _slow_fresh(stand: WireStand, limit: float = 1.0) -> bool:
    m = stand.read(0.0, 1e-3)
    return all(math.isfinite(m[n]) and m.age(n) < limit for n in stand.modbus_measured
               if stand.map.signal(n).poll_period_s < 0.1)


def test_modbus_exceptions_and_silence_are_counted_bounded_and_not_a_trip(emulated, codec):
    stand = emulated
    fast = [n for n in stand.modbus_measured if stand.map.signal(n).poll_period_s < 0.1]
    timeout_s = stand.transport.timeout_s
    wait_for(lambda: _slow_fresh(stand), 30.0, "every fast-polled Modbus signal fresh")
    s0 = stand.stats()
    assert s0["modbus_exceptions"] == 0 and s0["modbus_timeouts"] == 0

    # every request answered with exception 04 (SERVER DEVICE FAILURE)
    stand.test_bus.send(_fault_frame(codec, 6, True, 4.0, counter=0))
    wait_for(lambda: stand.stats()["modbus_exceptions"] >= 5, 30.0, "five exception responses counted")
    wait_for(lambda: all(_aged(stand, n, 0.5) for n in fast), 30.0, "the Modbus ages growing")
    m = stand.read(0.0, 1e-3)
    assert all(math.isfinite(m[n]) for n in fast)                 # the last good values are kept
    assert m.age("em/speed") < 0.5                               # CAN is unaffected
    assert set(stand.stale()) >= set(fast)
    st = stand.stats()
    assert set(map(int, st["modbus"]["exception_codes"])) == {4} and st["modbus_timeouts"] == 0
    assert st["trips"] == 0 and stand.last_trip is None
    stand.test_bus.send(_fault_frame(codec, 6, False, counter=1))
    wait_for(lambda: _slow_fresh(stand), 30.0, "fresh Modbus values after the exceptions")

    # the server falls silent: every request times out after the map's timeout_s, the poller
    # drops the connection and reconnects with back-off; several timeouts in a row show each ended
    s1 = stand.stats()
    stand.test_bus.send(_fault_frame(codec, 5, True, counter=2))
    wait_for(lambda: stand.stats()["modbus_timeouts"] - s1["modbus_timeouts"] >= 3, 30.0 + 10 * timeout_s,
             "three Modbus timeouts")
    wait_for(lambda: all(_aged(stand, n, 2 * timeout_s) for n in fast), 30.0, "ages beyond the timeout")
    m = stand.read(0.0, 1e-3)
    assert all(math.isfinite(m[n]) for n in fast) and m.age("em/speed") < 0.5
    assert stand.stats()["trips"] == 0 and stand.state is Lifecycle.INACTIVE
    stand.test_bus.send(_fault_frame(codec, 5, False, counter=3))
    wait_for(lambda: _slow_fresh(stand), 30.0 + 10 * timeout_s, "fresh Modbus values after the silence")
    st = stand.stats()
    assert st["modbus_reconnects"] - s1["modbus_reconnects"] >= 1
    assert st["trips"] == 0
    err = stand.helper_stderr.text()                             # the helper's poller logs each streak once
    assert "Modbus exception" in err and "Modbus timeout" in err, err[-2000:]


# ---------------------------------------------------------------- the emulator's side
def test_bad_frames_to_the_emulator_are_counted_logged_and_refused(channel, codec):
    bus = can.Bus(interface="rig_unix", channel=channel)   # join first: the emulator sends to the peers present
    emu = EmulatorProcess(STAND, channel)
    latest: dict[str, dict[str, float]] = {}
    stop = threading.Event()

    def rx() -> None:
        while not stop.is_set():
            try:
                msg = bus.recv(0.05)
            except can.CanError:
                return
            if msg is None:
                continue
            try:
                name, values, _ = codec.decode(msg)
            except Exception:  # noqa: BLE001
                continue
            latest[name] = values

    reader = threading.Thread(target=rx, daemon=True)
    try:
        emu.wait_ready(READY_TIMEOUT_S)
        reader.start()
        wait_for(lambda: "STAND_A7V" in latest, 30.0, "STAND frames from the emulator")
        good = {"a7v/displacement_setpoint": 0.5, "valve/relief_active": 0.0, "valve/relief_setpoint": 0.0}

        def cmd(counter: int, raw: dict[int, int] | None = None, values=good) -> can.Message:
            msg = codec.encode("RIG_Command", values, counter=counter)
            for i, b in (raw or {}).items():
                msg.data[i] = b
            return msg

        bus.send(cmd(1))                                          # applied
        wait_for(lambda: abs(latest["STAND_A7V"]["a7v/displacement"] - 0.5) < 0.02, 30.0,
                 "the displacement at the commanded 0.5")
        bus.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))       # unknown id
        bus.send(can.Message(arbitration_id=codec.frame_id("RIG_Command"), data=bytes(4),
                             is_extended_id=False))                                            # wrong length
        bus.send(can.Message(arbitration_id=codec.frame_id("RIG_Command"), is_remote_frame=True, dlc=8,
                             is_extended_id=False))                                            # remote frame
        bus.send(cmd(2, raw={0: 0xFF, 1: 0xFF}))        # displacement 6.55: outside [0|1], refused whole
        bus.send(cmd(3, raw={2: 0xFF, 3: 0xFF}))        # relief setpoint 655 bar: outside [0|350]
        bus.send(cmd(3))                                # repeated counter: stale, not applied
        bus.send(cmd(9, values={**good, "a7v/displacement_setpoint": 0.6}))   # skipped counter: applied
        nan = bytearray(codec.encode("TEST_FaultInjection", {"test/fault_id": 3, "test/fault_target": 4,
                                                            "test/fault_on": 1, "test/fault_value": 2e5}).data)
        nan[4:8] = struct.pack("<f", math.nan)
        bus.send(can.Message(arbitration_id=codec.frame_id("TEST_FaultInjection"), data=bytes(nan),
                             is_extended_id=False))      # NaN fault value: refused
        wait_for(lambda: abs(latest["STAND_A7V"]["a7v/displacement"] - 0.6) < 0.02, 30.0,
                 "the displacement at the last valid command, 0.6")
        time.sleep(0.5)                                   # the frames after it are read too
        assert abs(latest["STAND_A7V"]["a7v/displacement"] - 0.6) < 0.02
        assert abs(latest["STAND_Pressures"]["hst/pressure"]) < 1.0 * BAR    # no 2 bar bias was switched on
    finally:
        stop.set()
        stopped = emu.stop()
        reader.join(2.0)
        bus.shutdown()
    assert stopped is not None
    c = stopped["counters"]
    assert c["can_rx"] == 9
    assert c["can_rx_decode_errors"] == 3
    assert c["can_rx_unknown_id"] == 1 and c["can_rx_wrong_length"] == 1 and c["can_rx_bad_frame"] == 1
    assert c["can_rx_out_of_range"] == 3
    assert c["can_rx_counter_repeated"] == 1 and c["can_rx_counter_skipped"] == 1
    assert c["commands_can"] == 2                         # the first and the last valid command only
    assert c.get("fault_frames", 0) == 0 and "bias" not in str(c["faults"])
    err = "".join(emu.stderr)
    for needle in ("can_rx_unknown_id", "can_rx_wrong_length", "can_rx_bad_frame", "can_rx_out_of_range",
                   "can_rx_counter_repeated", "can_rx_counter_skipped"):
        assert f"WARNING {needle}: " in err, (needle, err[-2000:])
