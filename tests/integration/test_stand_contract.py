"""The contract of :class:`drivers.stand.Stand`, over the wire and in process.

One suite of behaviour, in the spirit of python-can's back2back tests (the part of it that holds for
any stand also runs over every registered stand, at the end):

* ``emulator``: :class:`drivers.wire_stand.WireStand` against ``rig emulate``
  (a child process on its own rig_unix channel directory and a free Modbus
  port).  Always runs.
* ``lab``: the same class against a lab stand when ``RIG_LAB_STAND_CONFIG``
  names its stand config (CAN from ``RIG_LAB_CAN_INTERFACE`` /
  ``RIG_LAB_CAN_CHANNEL``, Modbus host and port from the register map).
  Skipped when the variable is unset.  The fault-switch tests need the
  emulator's test harness and never run against the lab.
* ``model``: :class:`drivers.model_stand.ModelStand`, for the cases that need
  no wire (lifecycle, commands reaching the plant, the safe state).

Timing: the emulator runs against wall time and this VM stalls for up to
200 ms, so nothing asserts a wall-clock duration; every check waits, with a
generous timeout, for a condition.  The wire variants are ticked by a thread
every ~2 ms (read, then write when active) like the real loop; the model is
stepped 1 ms per tick and its timeouts are model time.  Expected numbers
(hand estimates on config/stands/a7v_zm44_kes.yaml, see test_emulator.py):
EM from rest > 100 rad/s within ~0.5 s; the relief valve set to 30 bar caps
p_A at the setting plus at most its 2 bar override at full flow (so > 20 bar
and < 36 bar); the stroke limiter at 0.5 puts k_hat at 0.5 while p_A is far
below the pressure controller's setting.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

import can
import pytest

from drivers.can_codec import CanCodec
from drivers.model_stand import ModelStand
from drivers.modbus_map import load_register_map
from drivers.stand import Lifecycle
from drivers.wire_stand import WireStand
from foundation.errors import DriverError
from rig.simulate import load_stand
from sim_hw.launcher import EmulatorProcess

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
BAR = 1e5
READY_TIMEOUT_S = 120.0      # the first start may compile the numba kernels
LAB = os.environ.get("RIG_LAB_STAND_CONFIG")
SAFE_STOP = 3                # STAND_State value table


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


class Driver:
    """Ticks a stand like the loop does: ``read(t, period)``, then ``write`` when active.

    Wire stands are ticked by a thread every ~2 ms of wall time; the model is
    stepped 1 ms per tick inside :meth:`until` / :meth:`hold` (model time).  A stand is used from one
    thread at a time (the loop's): the test's own calls that read the wire (activate, deactivate,
    readback, stats, stale) wait for the tick in progress, as the loop's steps would.
    """

    DT = 1e-3

    def __init__(self, stand, realtime: bool) -> None:
        self.stand, self.realtime = stand, realtime
        self.commands: dict[str, float] = {}
        self.writing = True
        self.history: list[tuple[float, dict[str, float], dict[str, float]]] = []
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._stand_lock = threading.RLock()
        self._stop = threading.Event()
        self._t = 0.0
        for name in ("activate", "deactivate", "readback", "stats", "stale"):
            if hasattr(stand, name):
                self._serialise(name)
        self._tick(self.DT)
        if realtime:
            self._thread = threading.Thread(target=self._loop, daemon=True)
            self._thread.start()

    def _serialise(self, name: str) -> None:
        inner = getattr(self.stand, name)

        def one_at_a_time(*args, **kwargs):
            with self._stand_lock:
                return inner(*args, **kwargs)

        setattr(self.stand, name, one_at_a_time)

    def _tick(self, period: float) -> None:
        with self._stand_lock:
            self._t += period
            m = self.stand.read(self._t, period)
            values = dict(zip(m.table.names, m.table.values.tolist()))
            ages = dict(zip(m.table.names, m.age_s.tolist()))
            with self._lock:
                self.history.append((self._t, values, ages))
                cmds = dict(self.commands)
            if self.writing and self.stand.state is Lifecycle.ACTIVE:
                self.stand.write(self._t, period, cmds)

    def _loop(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(0.002)
            now = time.monotonic()
            try:
                self._tick(now - last)
            except BaseException as exc:  # noqa: BLE001 - reported by until()
                self.error = exc
                return
            last = now

    def set(self, commands: dict[str, float]) -> None:
        with self._lock:
            self.commands.update(commands)

    def latest(self) -> tuple[dict[str, float], dict[str, float]]:
        with self._lock:
            _t, v, a = self.history[-1]
        return v, a

    def since(self, t: float) -> list[dict[str, float]]:
        with self._lock:
            return [v for tt, v, _a in self.history if tt >= t]

    def now(self) -> float:
        return self._t

    def until(self, cond, timeout: float, what: str):
        """Tick until ``cond(values, ages)``; timeout in wall time (wire) or model time (model)."""
        if self.realtime:
            def check():
                if self.error is not None:
                    raise self.error
                return cond(*self.latest())
            return wait_for(check, timeout, what)
        for _ in range(int(timeout / self.DT)):
            self._tick(self.DT)
            if cond(*self.latest()):
                return True
        pytest.fail(f"model: {what} not reached within {timeout:g} s of model time")

    def hold(self, seconds: float) -> None:
        if self.realtime:
            time.sleep(seconds)
            if self.error is not None:
                raise self.error
        else:
            for _ in range(int(seconds / self.DT)):
                self._tick(self.DT)

    def close(self) -> None:
        self._stop.set()
        if self.realtime:
            self._thread.join(2.0)


# ---------------------------------------------------------------- fixtures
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
def emulator(request):
    """A factory: ``emulator(*faults)`` starts ``rig emulate`` and returns ``(proc, channel, port)``."""
    started: list[tuple[Emulator, str]] = []

    def start(*faults: str):
        d = tempfile.mkdtemp(prefix="rigsc", dir="/tmp")   # UNIX socket paths are limited to 107 bytes
        channel = os.path.join(d, "can")
        emu = EmulatorProcess(STAND, channel, faults=tuple(faults))
        started.append((emu, d))
        ready = emu.wait_ready(READY_TIMEOUT_S)
        return emu, channel, ready["modbus_port"]

    yield start
    for emu, d in started:
        emu.stop()
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def wire_stand(emulator, cfg, codec, rmap):
    """A factory: a configured WireStand against a fresh emulator (faults, configure options)."""
    stands: list[WireStand] = []

    def make(*faults: str, **kwargs):
        _emu, channel, port = emulator(*faults)
        stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, **kwargs)
        stands.append(stand)
        stand.configure()
        stand.channel = channel
        return stand

    yield make
    for s in stands:
        s.shutdown()


def _lab_stand(codec, rmap) -> WireStand:
    if not LAB:
        pytest.skip("no lab stand: set RIG_LAB_STAND_CONFIG (and RIG_LAB_CAN_INTERFACE, RIG_LAB_CAN_CHANNEL)")
    stand = WireStand(load_stand(LAB), codec, rmap,
                      can_interface=os.environ.get("RIG_LAB_CAN_INTERFACE", "socketcan"),
                      can_channel=os.environ.get("RIG_LAB_CAN_CHANNEL", "can0"))
    stand.configure()
    return stand


@pytest.fixture(params=["emulator", "lab"])
def wire(request, wire_stand, codec, rmap):
    """A configured stand over the wire, with its driver thread."""
    stand = wire_stand() if request.param == "emulator" else _lab_stand(codec, rmap)
    drv = Driver(stand, realtime=True)
    yield drv
    drv.close()
    stand.shutdown()


@pytest.fixture(params=["model", "emulator", "emulator-process", "emulator-threads", "lab"])
def any_stand(request, cfg, wire_stand, codec, rmap):
    """A configured stand of every implementation, with its driver.

    ``emulator`` receives in the loop's own thread (``io="inline"``, the default
    on rig_unix); ``emulator-process`` in a helper process (``io="process"``, the
    default on socketcan); ``emulator-threads`` in threads of this process
    (``io="thread"``, what pcan/kvaser use).
    """
    if request.param == "model":
        stand = ModelStand(cfg)
        stand.configure()
    elif request.param == "emulator":
        stand = wire_stand(io="inline")
    elif request.param == "emulator-process":
        stand = wire_stand(io="process")
    elif request.param == "emulator-threads":
        stand = wire_stand(io="thread")
    else:
        stand = _lab_stand(codec, rmap)
    drv = Driver(stand, realtime=request.param != "model")
    yield drv
    drv.close()
    stand.shutdown()


RUN = {"em/enable": 1.0, "a7v/displacement_setpoint": 0.2, "valve/relief_active": 0.0,
       "valve/relief_setpoint": 0.0}


# ---------------------------------------------------------------- lifecycle (every stand)
def test_inactive_stand_reads_but_refuses_commands(any_stand):
    stand = any_stand.stand
    assert stand.state is Lifecycle.INACTIVE
    values, _ages = any_stand.latest()
    assert math.isfinite(values["em/speed"])
    with pytest.raises(DriverError, match="inactive"):
        stand.write(any_stand.now(), 1e-3, {"em/enable": 1.0})
    with pytest.raises(DriverError):
        stand.configure()                           # already configured
    stand.claim("em/enable", "cyclogram")
    with pytest.raises(DriverError, match="already owned"):
        stand.claim("em/enable", "supervisor")
    stand.activate()
    assert stand.state is Lifecycle.ACTIVE
    with pytest.raises(DriverError, match="not commands"):
        stand.write(any_stand.now(), 1e-3, {"em/speed": 3.0})
    stand.deactivate()
    assert stand.state is Lifecycle.INACTIVE
    stand.shutdown()
    assert stand.state is Lifecycle.UNCONFIGURED
    stand.shutdown()                                # idempotent
    with pytest.raises(DriverError):
        stand.read(0.0, 1e-3)


def test_em_enable_spins_the_em_above_100_rad_s(any_stand):
    any_stand.stand.activate()
    any_stand.set(RUN)
    any_stand.until(lambda v, a: v["em/speed"] > 100.0, 15.0, "em/speed > 100 rad/s")


def test_relief_valve_at_30_bar_holds_the_pressure_between_20_and_36_bar(any_stand):
    any_stand.stand.activate()
    any_stand.set({**RUN, "valve/relief_active": 1.0, "valve/relief_setpoint": 30 * BAR})
    any_stand.until(lambda v, a: v["hst/pressure"] > 20 * BAR, 15.0, "hst/pressure > 20 bar")
    t = any_stand.now()
    any_stand.hold(1.0)
    after = [v["hst/pressure"] for v in any_stand.since(t)]
    assert len(after) > 10
    assert max(after) < 36 * BAR                     # setting + 2 bar override + margin
    assert min(after) > 20 * BAR


def test_displacement_setpoint_0_5_puts_the_displacement_at_0_5(any_stand):
    any_stand.stand.activate()
    any_stand.set({**RUN, "a7v/displacement_setpoint": 0.5})
    any_stand.until(lambda v, a: abs(v["a7v/displacement"] - 0.5) <= 0.01, 15.0, "a7v/displacement 0.5 +- 0.01")
    any_stand.hold(0.3)
    assert any_stand.latest()[0]["a7v/displacement"] == pytest.approx(0.5, abs=0.01)


def test_deactivate_puts_the_stand_in_its_safe_state(any_stand):
    stand = any_stand.stand
    stand.activate()
    any_stand.set({**RUN, "a7v/displacement_setpoint": 0.8, "valve/relief_active": 1.0,
                   "valve/relief_setpoint": 30 * BAR})
    any_stand.until(lambda v, a: v["hst/pressure"] > 15 * BAR and v["a7v/displacement"] > 0.5, 15.0,
                    "pressure built at displacement 0.8")
    stand.deactivate()
    assert stand.state is Lifecycle.INACTIVE
    with pytest.raises(DriverError, match="inactive"):
        stand.write(any_stand.now(), 1e-3, RUN)
    # minimum displacement, relief vented: the pump's flow passes at a few bar
    any_stand.until(lambda v, a: v["a7v/displacement"] < 0.25 and v["hst/pressure"] < 5 * BAR, 10.0,
                    "displacement to k_min and pressure vented")
    if isinstance(stand, WireStand):
        any_stand.until(lambda v, a: v["stand/state"] == SAFE_STOP, 5.0, "STAND_Status SafeStop")
        wait_for(lambda: stand.readback("em/enable")[0] == 0.0, 5.0, "em/enable read back as 0")
        with pytest.raises(DriverError, match="SafeStop"):
            stand.activate()                        # latched until an operator reset


# ---------------------------------------------------------------- the wire
def test_every_dbc_and_register_map_measurement_arrives_fresh(wire, codec, rmap):
    stand: WireStand = wire.stand
    can_names = {s for f in codec.frames_from("STAND") if codec.cycle_time_s(f) for s in codec.frame_signals(f)}
    mb_names = {n for n, s in rmap.signals.items() if not s.writable}
    assert set(stand.can_measured) == can_names and set(stand.modbus_measured) == mb_names
    assert can_names | mb_names <= {s.name for s in stand.measured}

    def all_fresh(v, a):
        return all(math.isfinite(v[n]) and a[n] < 0.5 for n in can_names | mb_names)
    wire.until(all_fresh, 10.0, "every measurement finite and younger than 0.5 s")
    wait_for(lambda: stand.stats()["can_frames_received"] > 100, 10.0, "100 STAND frames received")
    st = stand.stats()
    assert st["can_decode_errors"] == 0
    assert st["modbus_round_trips"] > 0 and st["modbus_timeouts"] == 0
    assert st["can_counter_repeated"] == 0
    assert {"can_frames_sent", "can_frames_dropped", "can_counter_errors", "modbus_reconnects",
            "max_signal_age_s"} <= set(st)


def test_heartbeat_keeps_the_stand_active_and_its_loss_makes_it_safe(wire):
    stand: WireStand = wire.stand
    stand.activate()
    wire.set(RUN)
    wire.until(lambda v, a: v["stand/state"] == 2 and v["em/speed"] > 50.0, 15.0, "STAND Active, EM turning")
    t = wire.now()
    wire.hold(1.0)                                   # write() every ~2 ms: heartbeat every 10 ms
    states = {v["stand/state"] for v in wire.since(t)}
    assert states == {2.0}
    assert stand.stats()["heartbeats_sent"] > 20
    wire.writing = False                             # the controller stops: no command, no heartbeat
    wire.until(lambda v, a: v["stand/state"] == SAFE_STOP and v["stand/fault_heartbeat_lost"] == 1, 5.0,
               "SafeStop with the heartbeat-lost flag")
    wait_for(lambda: stand.readback("em/enable")[0] == 0.0, 5.0, "em/enable read back as 0")


# ---------------------------------------------------------------- fault switches (emulator only)
def test_frozen_pressure_sensor_reads_constant_while_the_physics_runs(wire_stand):
    stand = wire_stand("freeze=hst/pressure")
    drv = Driver(stand, realtime=True)
    try:
        stand.activate()
        drv.set({**RUN, "valve/relief_active": 1.0, "valve/relief_setpoint": 50 * BAR})
        drv.until(lambda v, a: v["em/speed"] > 120.0, 15.0, "the EM running")
        t = drv.now()
        drv.hold(0.5)                                # unfrozen, p_A would be at 50 bar by now
        seen = drv.since(t)
        assert len({v["hst/pressure"] for v in seen}) == 1
        assert abs(seen[-1]["hst/pressure"]) < 0.5 * BAR
        assert seen[-1]["a7v/displacement"] == pytest.approx(0.2, abs=0.03)    # others live
        assert drv.latest()[1]["hst/pressure"] < 0.5                          # frames keep coming
    finally:
        drv.close()


def test_all_can_frames_dropped_reads_nan_with_infinite_age(wire_stand):
    stand = wire_stand("can_drop=1.0", require=("modbus",))
    m = stand.read(0.0, 1e-3)
    for n in stand.can_measured:
        assert math.isnan(m[n]) and m.age(n) == math.inf
    assert set(stand.can_measured) <= set(stand.stale(m))
    wait_for(lambda: stand.read(0.0, 1e-3).age("oil/tank_temperature") < 1.0, 5.0, "Modbus data")
    assert stand.stats()["can_frames_received"] == 0


def test_can_drop_switched_on_at_run_time_makes_the_ages_grow(wire_stand, codec):
    stand = wire_stand()
    wait_for(lambda: stand.read(0.0, 1e-3).age("em/speed") < 0.2, 5.0, "fresh em/speed")
    harness = can.Bus(interface="rig_unix", channel=stand.channel)
    try:
        harness.send(codec.encode("TEST_FaultInjection", {"test/fault_id": 1, "test/fault_target": 0,
                                                          "test/fault_on": 1, "test/fault_value": 1.0}))
        wait_for(lambda: stand.read(0.0, 1e-3).age("em/speed") > 0.5, 5.0, "em/speed older than 0.5 s")
    finally:
        harness.shutdown()
    m = stand.read(0.0, 1e-3)
    a1 = m.age("em/speed")
    assert math.isfinite(m["em/speed"]) and "em/speed" in stand.stale(m)
    time.sleep(0.2)
    assert stand.read(0.0, 1e-3).age("em/speed") > a1                       # still growing
    assert stand.stats()["max_signal_age_s"] > 0.5


def test_pressure_bias_of_2_bar_reads_2_bar_on_a_stand_at_rest(wire_stand):
    stand = wire_stand("bias=hst/pressure:2e5")
    # EM off, relief valve vented: p_A is 0 (a stand at rest); the sensor adds 2 bar
    wait_for(lambda: stand.read(0.0, 1e-3).age("hst/pressure") < 0.2, 5.0, "fresh hst/pressure")
    assert stand.read(0.0, 1e-3)["hst/pressure"] == pytest.approx(2.0 * BAR, abs=0.5 * BAR)


def test_speed_latency_lags_em_speed_behind_the_belted_kes2_during_the_spin_up(wire_stand, cfg):
    # KES2 hangs on the EM shaft through the V-belt: omega_EM = i_kes * omega_KES2 at every instant.
    # With em/speed reported 0.2 s late, the EM (≈ 200 rad/s² in the spin-up) reads tens of rad/s
    # below i_kes * kes2/speed while it accelerates, and the two agree again once it runs steady.
    stand = wire_stand("latency=em/speed:0.2")
    i_kes = cfg.gears.i_kes
    drv = Driver(stand, realtime=True)
    try:
        stand.activate()
        t = drv.now()
        drv.set({**RUN})
        drv.until(lambda v, a: v["kes2/speed"] * i_kes > 150.0, 15.0, "the EM near its torque-free speed")
        gap = max(v["kes2/speed"] * i_kes - v["em/speed"] for v in drv.since(t))
        assert gap > 15.0
        drv.hold(2.0)
        v, _ = drv.latest()
        assert v["em/speed"] == pytest.approx(v["kes2/speed"] * i_kes, abs=2.0)
    finally:
        drv.close()


def test_modbus_exception_counts_exceptions_and_leaves_the_slow_signals_unread(wire_stand):
    stand = wire_stand("modbus_exception=4", require=("can",))
    wait_for(lambda: stand.stats()["modbus_exceptions"] >= 2, 20.0, "two Modbus exceptions counted")
    m = stand.read(0.0, 1e-3)
    for n in stand.modbus_measured:
        assert math.isnan(m[n]) and m.age(n) == math.inf
    assert m.age("em/speed") < 0.5                                          # CAN unaffected
    assert set(map(int, stand.stats()["modbus"]["exception_codes"])) == {4}      # JSON keys from rig-wire-io


@pytest.mark.parametrize("fault, signal, expect", [
    ("overpressure", "hst/pressure", lambda cfg: 1.2 * cfg.limits.pressure_max_bar * BAR),
    ("overspeed", "em/speed", lambda cfg: 1.2 * cfg.limits.em_speed_max_rpm * math.pi / 30.0),
], ids=["overpressure", "overspeed"])
def test_forced_overpressure_and_overspeed_read_1_2_times_the_limit(wire_stand, cfg, fault, signal, expect):
    stand = wire_stand(fault)
    wait_for(lambda: stand.read(0.0, 1e-3).age(signal) < 0.2, 5.0, f"fresh {signal}")
    # the DBC's resolution: 0.01 bar, 0.125 rpm
    assert stand.read(0.0, 1e-3)[signal] == pytest.approx(expect(cfg), abs=0.02 * BAR if "pressure" in signal
                                                          else 0.125 * math.pi / 30.0)


def test_pressed_estop_reads_on_both_wires_and_refuses_activation(wire_stand):
    stand = wire_stand("estop")
    wait_for(lambda: stand.read(0.0, 1e-3)["io/estop"] == 1.0, 5.0, "io/estop = 1 on Modbus")
    m = stand.read(0.0, 1e-3)
    assert m["stand/fault_estop"] == 1.0 and m["stand/state"] in (3.0, 4.0)   # SafeStop / Fault
    with pytest.raises(DriverError, match="latched"):
        stand.activate()
    assert stand.state is Lifecycle.INACTIVE


def test_configure_fails_and_leaves_nothing_open_when_no_frame_arrives(emulator, cfg, codec, rmap):
    _emu, channel, port = emulator("can_drop=1.0")
    before = {t.name for t in threading.enumerate()}
    stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, configure_timeout_s=1.0)
    with pytest.raises(DriverError, match="no STAND frame"):
        stand.configure()
    assert stand.state is Lifecycle.UNCONFIGURED
    assert {t.name for t in threading.enumerate() if t.is_alive()} - before == set()
    assert len([f for f in os.listdir(channel) if f.endswith(".sock")]) == 1   # only the emulator's socket


def test_modbus_silence_ages_the_slow_signals_and_counts_timeouts(wire_stand):
    stand = wire_stand("modbus_silence", require=("can",))
    wait_for(lambda: stand.stats()["modbus_timeouts"] >= 2, 20.0, "two Modbus timeouts counted")
    m = stand.read(0.0, 1e-3)
    for n in stand.modbus_measured:
        assert math.isnan(m[n]) and m.age(n) == math.inf
    assert m.age("em/speed") < 0.5                                          # CAN unaffected
    assert stand.stats()["modbus_round_trips"] == 0


def test_configure_fails_when_modbus_never_answers(emulator, cfg, codec, rmap):
    _emu, channel, port = emulator("modbus_silence")
    stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, configure_timeout_s=1.0)
    with pytest.raises(DriverError, match="Modbus 127.0.0.1:.* never answered"):
        stand.configure()
    assert stand.state is Lifecycle.UNCONFIGURED


def test_a_send_error_is_a_trip_to_the_safe_state(wire_stand):
    stand = wire_stand()
    stand.activate()
    t0 = time.monotonic()

    def enabled() -> bool:      # keep writing: one write's heartbeat alone trips the stand's 50 ms watchdog,
        stand.write(time.monotonic() - t0, 1e-3, RUN)     # and the readback (every 0.1 s) may miss the moment
        return stand.readback("em/enable")[0] == 1.0

    wait_for(enabled, 5.0, "em/enable read back as 1")
    stand._bus.shutdown()                             # the CAN interface fails under the driver
    with pytest.raises(DriverError, match="tripped"):
        stand.write(0.001, 1e-3, RUN)
    assert stand.state is Lifecycle.INACTIVE
    assert stand.stats()["trips"] == 1
    wait_for(lambda: stand.readback("em/enable")[0] == 0.0, 5.0, "em/enable 0 via Modbus after the trip")


def test_a_dead_wire_io_process_is_a_trip_and_the_stand_goes_safe_on_its_own(emulator, cfg, codec, rmap):
    emu, channel, port = emulator()
    stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, io="process")
    stand.configure()
    try:
        stand.activate()
        t0 = time.monotonic()               # the heartbeat goes every 10 ms of the t passed in: pass wall time

        def active() -> bool:
            t = time.monotonic() - t0
            stand.write(t, 1e-3, RUN)
            return stand.read(t, 1e-3)["stand/state"] == 2

        wait_for(active, 10.0, "stand/state Active", poll=0.002)
        (pid,) = stand.helper_pids()
        os.kill(pid, signal.SIGKILL)                  # the helper process this stand started
        tripped = None
        deadline = time.monotonic() + 10.0
        while tripped is None and time.monotonic() < deadline:
            t = time.monotonic() - t0
            try:
                stand.read(t, 1e-3)
                stand.write(t, 1e-3, RUN)             # the heartbeat goes on until the trip
            except DriverError as exc:
                tripped = str(exc)
            time.sleep(1e-3)
        assert tripped is not None and "wire I/O process died" in tripped
        assert stand.state is Lifecycle.INACTIVE
    finally:
        stand.shutdown()
    # the Modbus half of the safe state could not be delivered; the heartbeat stopped, so the
    # stand's own watchdog (50 ms) put it in its safe state
    time.sleep(0.5)                                   # 10 watchdog periods
    stopped = emu.stop()
    assert stopped is not None and stopped["counters"].get("trip_heartbeat_lost") == 1, stopped["counters"]


def test_process_io_needs_an_interface_that_opens_a_channel_twice(cfg, codec, rmap):
    with pytest.raises(ValueError, match="opens a channel twice"):
        WireStand(cfg, codec, rmap, can_interface="pcan", can_channel="PCAN_USBBUS1", io="process")
    assert WireStand(cfg, codec, rmap, can_interface="pcan", can_channel="PCAN_USBBUS1").io_mode == "thread"
    assert WireStand(cfg, codec, rmap, can_interface="socketcan", can_channel="can0").io_mode == "process"
    assert WireStand(cfg, codec, rmap, can_interface="rig_unix", can_channel="x").io_mode == "inline"
    with pytest.raises(ValueError, match="raw records"):
        WireStand(cfg, codec, rmap, can_interface="socketcan", can_channel="can0", io="inline")


@pytest.mark.parametrize("io", ["inline", "thread"])
def test_the_ticks_and_the_safe_state_frame_continue_one_rolling_counter(emulator, cfg, codec, rmap, io):
    """The tick's compiled send and the safe state's cantools frame number RIG_Command alike: the
    emulator sees no repeated counter, and a skipped one only where a full queue dropped a frame."""
    emu, channel, port = emulator()
    stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=port, io=io)
    stand.configure()
    drv = Driver(stand, realtime=True)
    try:
        stand.activate()
        drv.set({**RUN, "a7v/displacement_setpoint": 0.6})
        drv.until(lambda v, a: abs(v["a7v/displacement"] - 0.6) < 0.05, 15.0, "the displacement at 0.6")
        drv.hold(0.5)                                       # ~250 ticks of frames
        stand.deactivate()                                  # the safe state's frame, through cantools
        drv.until(lambda v, a: v["a7v/displacement"] < 0.25, 10.0, "the displacement back at k_min")
        dropped = stand.stats()["can_frames_dropped"]
    finally:
        drv.close()
        stand.shutdown()
    c = emu.stop()["counters"]
    assert c["can_rx"] > 100                                # the ticks' frames arrived
    assert c.get("can_rx_counter_repeated", 0) == 0         # (a counter that never counted is absent)
    assert c.get("can_rx_counter_skipped", 0) <= dropped


# ---------------------------------------------------------------- every registered stand
# The parts of the contract that hold for any stand, run over every stand in the registry
# (foundation/stand_registry.py) against its own emulator: its stand file, DBC, register map and wire
# profile.  The commands used are the profile's: its first Modbus command is the stand's on/off enable
# (em/enable, drive/enable), off in the safe state.
def _registered():
    from foundation.stand_registry import stand_kinds

    return sorted(stand_kinds())


@pytest.fixture(params=_registered())
def registered(request):
    """A factory for the registered stand ``request.param``: ``make(*faults, configure=True, **kw)`` starts
    its emulator and returns ``(kind, stand, channel)``."""
    from foundation.stand_registry import stand_kind

    kind = stand_kind(request.param)
    cfg = kind.part("load_config")(kind.path("config"))
    codec = kind.part("codec")(kind.path("dbc"))
    rmap = kind.part("register_map")(kind.path("register_map"))
    started: list[tuple[EmulatorProcess, str, WireStand]] = []

    def make(*faults: str, configure: bool = True, **kwargs):
        d = tempfile.mkdtemp(prefix="rigsk", dir="/tmp")
        channel = os.path.join(d, "can")
        emu = EmulatorProcess(kind.path("config"), channel, faults=tuple(faults))
        ready = emu.wait_ready(READY_TIMEOUT_S)
        stand = WireStand(cfg, codec, rmap, can_channel=channel, modbus_port=ready["modbus_port"], **kwargs)
        started.append((emu, d, stand))
        if configure:
            stand.configure()
        return kind, stand, channel

    yield make
    for emu, d, stand in started:
        stand.shutdown()
        emu.stop()
        shutil.rmtree(d, ignore_errors=True)


def test_every_registered_stand_keeps_the_lifecycle(registered):
    kind, stand, _channel = registered()
    profile = kind.part("profile")
    assert stand.profile is profile
    enable, measured = profile.modbus_commands[0], stand.can_measured[0]
    drv = Driver(stand, realtime=True)
    try:
        assert stand.state is Lifecycle.INACTIVE
        drv.until(lambda v, a: math.isfinite(v[measured]), 10.0, f"{measured} read")
        with pytest.raises(DriverError, match="inactive"):
            stand.write(drv.now(), 1e-3, {enable: 1.0})
        with pytest.raises(DriverError):
            stand.configure()                       # already configured
        stand.claim(enable, "cyclogram")
        with pytest.raises(DriverError, match="already owned"):
            stand.claim(enable, "supervisor")
        stand.activate()
        assert stand.state is Lifecycle.ACTIVE
        with pytest.raises(DriverError, match="not commands"):
            stand.write(drv.now(), 1e-3, {measured: 3.0})
        stand.deactivate()
        assert stand.state is Lifecycle.INACTIVE
    finally:
        drv.close()
    stand.shutdown()
    assert stand.state is Lifecycle.UNCONFIGURED
    stand.shutdown()                                # idempotent
    with pytest.raises(DriverError):
        stand.read(0.0, 1e-3)


def test_every_registered_stand_sends_every_measurement_fresh(registered):
    kind, stand, _channel = registered()
    codec = kind.part("codec")(kind.path("dbc"))
    rmap = kind.part("register_map")(kind.path("register_map"))
    can_names = {s for f in codec.frames_from("STAND") if codec.cycle_time_s(f) for s in codec.frame_signals(f)}
    mb_names = {n for n, s in rmap.signals.items() if not s.writable}
    assert set(stand.can_measured) == can_names and set(stand.modbus_measured) == mb_names
    drv = Driver(stand, realtime=True)
    try:
        drv.until(lambda v, a: all(math.isfinite(v[n]) and a[n] < 0.5 for n in can_names | mb_names), 10.0,
                  "every measurement finite and younger than 0.5 s")
        # from here on (the emulator's start-up, which may compile, is behind us): nothing lost or repeated
        st0 = stand.stats()
        wait_for(lambda: stand.stats()["can_frames_received"] > st0["can_frames_received"] + 100, 10.0,
                 "100 more STAND frames received")
        st = stand.stats()
        for key in ("can_decode_errors", "can_counter_repeated", "modbus_timeouts"):
            assert st[key] == st0[key], key
        assert st["modbus_round_trips"] > 0
    finally:
        drv.close()


def test_every_registered_stand_goes_safe_when_the_heartbeat_stops(registered):
    kind, stand, _channel = registered()
    profile = kind.part("profile")
    enable = profile.modbus_commands[0]
    assert profile.safe_commands[enable] == 0.0
    drv = Driver(stand, realtime=True)
    try:
        stand.activate()
        drv.set({enable: 1.0})
        drv.until(lambda v, a: v["stand/state"] == 2, 15.0, "STAND Active")
        wait_for(lambda: stand.readback(enable)[0] == 1.0, 5.0, f"{enable} read back as 1")
        drv.writing = False                          # the controller stops: no command, no heartbeat
        drv.until(lambda v, a: v["stand/state"] == SAFE_STOP and v["stand/fault_heartbeat_lost"] == 1, 5.0,
                  "SafeStop with the heartbeat-lost flag")
        wait_for(lambda: stand.readback(enable)[0] == 0.0, 5.0, f"{enable} read back as 0")
    finally:
        drv.close()


def test_every_registered_stand_refuses_to_configure_without_frames(registered):
    _kind, stand, channel = registered("can_drop=1.0", configure=False, configure_timeout_s=1.0)
    before = {t.name for t in threading.enumerate()}
    with pytest.raises(DriverError, match="no STAND frame"):
        stand.configure()
    assert stand.state is Lifecycle.UNCONFIGURED
    assert {t.name for t in threading.enumerate() if t.is_alive()} - before == set()
    assert len([f for f in os.listdir(channel) if f.endswith(".sock")]) == 1   # only the emulator's socket
