"""The stand emulator (``rig emulate``) over the wire: CAN through rig_unix, Modbus TCP on 127.0.0.1.

Each test starts the emulator as a child process on its own CAN channel (a
fresh directory) and a free Modbus port, and plays the controller with a
python-can bus + the DBC codec and a ModbusPoller.  The emulator runs the
physics against wall time and this VM stalls for up to 200 ms, so no test
asserts a wall-clock duration: every check waits, with a generous timeout,
for a condition to become true.  Expected numbers come from hand estimates
on the stand config (config/stands/a7v_zm44_kes.yaml):

* EM from rest: starting torque M_N * mu = 19.62 * 2 = 39 N*m on J = 0.145 kg*m^2
  (270 rad/s^2) against at most ~5 N*m of pump load at k = 0.2 and 50 bar, so
  > 100 rad/s after ~0.5 s of model time; torque-free speed 1.0962 * omega_N = 167.6 rad/s.
* Relief valve vented: full flow passes at 0.5 bar, so p_A stays below a few bar.
* Relief valve set to 50 bar with k = 0.2: the pump's 1.4e-4 m^3/s charges the
  2.1 L circuit (E/V = 6.6e11 Pa/m^3) within ~0.1 s and KES1 accelerates at
  D_M p eta / J ~ 11 rad/s^2 toward 45 rad/s, so p_A sits at the relief setting
  (plus at most the 2 bar override at full flow) for several seconds.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import can
import pytest

from drivers.can_codec import CanCodec
from drivers.modbus_map import load_register_map
from drivers.modbus_poller import ModbusPoller
from sim_hw.launcher import EmulatorProcess

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
BAR = 1e5
READY_TIMEOUT_S = 120.0     # first start may compile the numba kernels


def _env() -> dict[str, str]:
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1", PYTHONUNBUFFERED="1")
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    return env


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


class CanSide:
    """The controller's CAN side: a reader thread keeping the newest frames, and senders."""

    def __init__(self, channel: str, codec: CanCodec) -> None:
        self.codec = codec
        self.bus = can.Bus(interface="rig_unix", channel=channel)
        self.lock = threading.Lock()
        self.latest: dict[str, dict[str, float]] = {}
        self.count: Counter[str] = Counter()
        self.counters: dict[str, list[int]] = defaultdict(list)
        self.history: dict[str, list[tuple[float, float]]] = defaultdict(list)  # (t, value) of some signals
        self.decode_errors = 0
        self._stop = threading.Event()
        self._tx_counter: Counter[str] = Counter()
        self._hb_run = threading.Event()
        self._cmd: dict[str, float] | None = None
        threading.Thread(target=self._rx, daemon=True).start()
        threading.Thread(target=self._tx, daemon=True).start()

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                return
            if msg is None:
                continue
            try:
                name, values, ctr = self.codec.decode(msg)
            except Exception:  # noqa: BLE001
                self.decode_errors += 1
                continue
            with self.lock:
                self.latest[name] = values
                self.count[name] += 1
                if ctr is not None and len(self.counters[name]) < 2000:
                    self.counters[name].append(ctr)
                for sig in ("em/speed", "hst/pressure"):
                    if sig in values:
                        self.history[sig].append((time.monotonic(), values[sig]))

    def _tx(self) -> None:
        """Heartbeat every 10 ms while enabled; the command (if set) with it."""
        beat = 0
        while not self._stop.is_set():
            if self._hb_run.is_set():
                beat = (beat + 1) % 256
                self.send("RIG_Heartbeat", {"rig/heartbeat": beat})
            cmd = self._cmd
            if cmd is not None:
                self.send("RIG_Command", cmd)
            time.sleep(0.005)

    def send(self, frame: str, values: dict[str, float]) -> None:
        c = self._tx_counter[frame]
        self._tx_counter[frame] += 1
        try:
            self.bus.send(self.codec.encode(frame, values, counter=c))
        except can.CanError:
            pass

    def heartbeat(self, on: bool) -> None:
        (self._hb_run.set if on else self._hb_run.clear)()

    def command(self, displacement: float, relief_active: bool, relief_bar: float) -> None:
        self._cmd = {"a7v/displacement_setpoint": displacement, "valve/relief_active": float(relief_active),
                     "valve/relief_setpoint": relief_bar * BAR}

    def value(self, frame: str, sig: str) -> float | None:
        with self.lock:
            v = self.latest.get(frame)
            return None if v is None else v[sig]

    def close(self) -> None:
        self._stop.set()
        time.sleep(0.1)
        self.bus.shutdown()


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec(DBC)


@pytest.fixture
def channel():
    d = tempfile.mkdtemp(prefix="rigemu", dir="/tmp")   # short: UNIX socket paths are limited to 107 bytes
    yield os.path.join(d, "can")
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def rig(channel, codec, request):
    """Start an emulator (faults: indirect parameter, a tuple of specs) and a controller side."""
    faults = tuple(getattr(request, "param", ()))
    can_side = CanSide(channel, codec)       # join first: the emulator sends to the peers present
    emu = EmulatorProcess(STAND, channel, faults=faults)
    pollers: list[ModbusPoller] = []

    class Rig:
        pass

    r = Rig()
    r.can, r.emu, r.codec = can_side, emu, codec

    def poller() -> ModbusPoller:
        p = ModbusPoller(load_register_map(RMAP).with_transport(port=r.port))
        p.start()
        pollers.append(p)
        return p

    r.poller = poller
    try:
        ready = emu.wait_ready(READY_TIMEOUT_S)
        r.port = ready["modbus_port"]
        yield r
    finally:
        for p in pollers:
            p.stop()
        emu.stop()
        can_side.close()


def _stand_frames(codec: CanCodec) -> list[str]:
    return [f for f in codec.frames_from("STAND") if codec.cycle_time_s(f)]


def test_every_stand_frame_arrives_decodes_and_its_counter_rolls(rig):
    frames = _stand_frames(rig.codec)
    assert {"STAND_Speeds", "STAND_Pressures", "STAND_A7V", "STAND_Torques", "STAND_Status",
            "STAND_Temperatures"} <= set(frames)
    wait_for(lambda: all(rig.can.count[f] >= 20 for f in frames), 30.0, "20 frames of each STAND frame")
    assert rig.can.decode_errors == 0
    with rig.can.lock:
        seq = list(rig.can.counters["STAND_Speeds"])
        n_fast, n_slow = rig.can.count["STAND_Speeds"], rig.can.count["STAND_Temperatures"]
        status = dict(rig.can.latest["STAND_Status"])
    steps = Counter((b - a) % 16 for a, b in zip(seq, seq[1:]))
    assert set(seq) == set(range(16))                     # 4-bit counter wraps 15 -> 0
    assert steps[1] >= 0.9 * sum(steps.values())          # +1 per frame (a skip only if our reader lagged)
    assert steps[0] == 0                                  # never repeated
    # 1 ms vs 100 ms frames: nominally 100:1; stalls and start-up make it fuzzy
    assert n_fast > 20 * n_slow
    assert status["stand/state"] == 1                     # Standby: nothing enabled, no fault
    assert rig.can.value("STAND_Temperatures", "oil/temperature") == pytest.approx(313.15, abs=0.11)
    assert rig.can.value("STAND_Pressures", "hst/pressure") == pytest.approx(0.0, abs=0.5 * BAR)
    assert rig.can.value("STAND_A7V", "a7v/displacement") == pytest.approx(1.0, abs=0.01)  # at rest: k_max


def test_enable_and_relief_commands_spin_the_em_and_build_pressure(rig):
    p = rig.poller()
    rig.can.heartbeat(True)
    rig.can.command(0.2, relief_active=False, relief_bar=50.0)
    wait_for(lambda: p.latest("em/enable")[0] == 0.0, 10.0, "the first Modbus poll")
    p.write("em/enable", 1.0)
    wait_for(lambda: (rig.can.value("STAND_Speeds", "em/speed") or 0) > 100.0, 15.0,
             "em/speed > 100 rad/s after enabling the EM")
    assert rig.can.value("STAND_Status", "stand/state") == 2 or wait_for(
        lambda: rig.can.value("STAND_Status", "stand/state") == 2, 2.0, "state Active")
    # vented relief valve: the pump's flow passes at under a bar
    assert rig.can.value("STAND_Pressures", "hst/pressure") < 3 * BAR
    wait_for(lambda: rig.can.value("STAND_Speeds", "em/speed") > 150.0, 15.0, "em/speed near 167 rad/s")
    assert rig.can.value("STAND_Speeds", "em/speed") < 168.5          # torque-free speed 167.6 rad/s
    assert rig.can.value("STAND_A7V", "a7v/displacement") == pytest.approx(0.2, abs=0.03)
    # Modbus side: the drive's speed, a current, the relief feedback
    wait_for(lambda: abs(p.latest("em/drive_speed")[0] - rig.can.value("STAND_Speeds", "em/speed")) < 10.0,
             5.0, "em/drive_speed (Modbus) close to em/speed (CAN)")
    assert p.latest("em/current")[0] >= 2.4
    assert p.latest("valve/relief_active_fb")[0] == 0.0
    # set the relief valve to 50 bar over CAN: p_A rises to the setting and the valve caps it
    t_set = time.monotonic()
    rig.can.command(0.2, relief_active=True, relief_bar=50.0)
    wait_for(lambda: rig.can.value("STAND_Pressures", "hst/pressure") > 40 * BAR, 15.0, "p_A > 40 bar")
    wait_for(lambda: p.latest("valve/relief_active_fb")[0] == 1.0, 5.0, "relief feedback on Modbus")
    assert p.latest("valve/relief_setpoint_fb")[0] == pytest.approx(50 * BAR, abs=0.02 * BAR)
    time.sleep(0.5)
    with rig.can.lock:
        after = [v for t, v in rig.can.history["hst/pressure"] if t > t_set]
    assert max(after) < 56 * BAR                          # setting + 2 bar override + margin
    assert rig.can.value("STAND_Status", "stand/fault_overpressure") == 0
    kes1 = rig.can.value("STAND_Speeds", "kes1/speed")
    assert 0.0 < kes1 < 45.0                              # accelerating toward Q_P / D_M ~ 45 rad/s


def test_lost_heartbeat_puts_the_stand_in_its_safe_state(rig):
    p = rig.poller()
    rig.can.heartbeat(True)
    rig.can.command(0.5, relief_active=True, relief_bar=30.0)
    wait_for(lambda: p.latest("em/enable")[0] == 0.0, 10.0, "the first Modbus poll")
    p.write("em/enable", 1.0)
    wait_for(lambda: rig.can.value("STAND_Status", "stand/state") == 2, 10.0, "state Active")
    wait_for(lambda: (rig.can.value("STAND_Speeds", "em/speed") or 0) > 50.0, 15.0, "the EM turning")
    rig.can.heartbeat(False)                              # commands keep coming, the heartbeat stops
    wait_for(lambda: rig.can.value("STAND_Status", "stand/state") == 3, 5.0, "state SafeStop")
    assert rig.can.value("STAND_Status", "stand/fault_heartbeat_lost") == 1
    assert rig.can.value("STAND_Status", "stand/fault_estop") == 0
    wait_for(lambda: p.latest("em/enable")[0] == 0.0 and p.latest("em/enable")[1] < 0.5, 5.0,
             "em/enable read back as 0")
    wait_for(lambda: p.latest("valve/relief_active_fb")[0] == 0.0, 5.0, "relief valve vented")
    # em/current sits in another Modbus block than em/enable: its poll may be one period older
    wait_for(lambda: p.latest("em/current")[0] == 0.0, 5.0, "em/current read back as 0")
    wait_for(lambda: rig.can.value("STAND_A7V", "a7v/displacement") < 0.25, 5.0, "displacement to k_min")
    # latched: the heartbeat coming back and a new enable do not restart the EM
    rig.can.heartbeat(True)
    p.write("em/enable", 1.0)
    time.sleep(0.5)
    assert rig.can.value("STAND_Status", "stand/state") == 3
    stopped = rig.emu.stop()
    assert stopped is not None
    c = stopped["counters"]
    assert c["trip_heartbeat_lost"] == 1 and c["commands_refused_safe_state"] >= 1


@pytest.mark.parametrize("rig", [("freeze=hst/pressure",)], indirect=True, ids=["freeze=hst/pressure"])
def test_frozen_pressure_sensor_keeps_its_value_while_the_physics_runs(rig):
    p = rig.poller()
    rig.can.heartbeat(True)
    rig.can.command(0.2, relief_active=True, relief_bar=50.0)
    wait_for(lambda: p.latest("em/enable")[0] == 0.0, 10.0, "the first Modbus poll")
    p.write("em/enable", 1.0)
    wait_for(lambda: (rig.can.value("STAND_Speeds", "em/speed") or 0) > 120.0, 15.0, "the EM running")
    time.sleep(0.5)                                       # unfrozen, p_A would be at 50 bar by now
    with rig.can.lock:
        values = {v for _t, v in rig.can.history["hst/pressure"]}
    assert len(values) == 1
    assert abs(values.pop()) < 0.5 * BAR                  # frozen at its value at rest
    assert rig.can.value("STAND_A7V", "a7v/displacement") == pytest.approx(0.2, abs=0.03)  # others live


@pytest.mark.parametrize("rig", [("can_drop=1.0",)], indirect=True, ids=["can_drop=1.0"])
def test_dropping_all_frames_publishes_nothing_and_counts_the_drops(rig):
    time.sleep(1.5)
    assert rig.can.count["STAND_Speeds"] == 0
    stopped = rig.emu.stop()
    assert stopped is not None
    c = stopped["counters"]
    assert c["can_tx_dropped_fault"] > 500                # ~4 frames per ms for > 1 s
    assert c["faults"] == {"can_drop": 1.0}


@pytest.mark.parametrize("rig", [("modbus_silence",)], indirect=True, ids=["modbus_silence"])
def test_modbus_silence_makes_the_poller_time_out(rig):
    p = rig.poller()
    wait_for(lambda: p.stats()["timeouts"] >= 2, 20.0, "two Modbus timeouts")
    assert p.stats()["round_trips"] == 0
    assert math.isnan(p.latest("em/enable")[0])


def test_fault_frame_presses_the_estop_and_clear_all_resets(rig):
    p = rig.poller()
    wait_for(lambda: p.latest("io/estop")[0] == 0.0, 10.0, "the first Modbus poll")
    assert p.latest("io/guard_closed")[0] == 1.0
    rig.can.send("TEST_FaultInjection", {"test/fault_id": 9, "test/fault_target": 0, "test/fault_on": 1,
                                         "test/fault_value": 0.0})
    wait_for(lambda: rig.can.value("STAND_Status", "stand/state") == 3, 5.0, "state SafeStop")
    assert rig.can.value("STAND_Status", "stand/fault_estop") == 1
    wait_for(lambda: p.latest("io/estop")[0] == 1.0, 5.0, "io/estop = 1 on Modbus")
    rig.can.send("TEST_FaultInjection", {"test/fault_id": 255, "test/fault_target": 0, "test/fault_on": 1,
                                         "test/fault_value": 0.0})
    wait_for(lambda: rig.can.value("STAND_Status", "stand/state") == 1, 5.0, "Standby after clear_all")
    assert rig.can.value("STAND_Status", "stand/fault_estop") == 0
    wait_for(lambda: p.latest("io/estop")[0] == 0.0, 5.0, "io/estop released")


def test_bias_fault_over_can_offsets_the_reported_pressure(rig):
    before = wait_for(lambda: rig.can.value("STAND_Pressures", "hst/pressure") is not None, 10.0, "a pressure")
    assert before
    rig.can.send("TEST_FaultInjection", {"test/fault_id": 3, "test/fault_target": 4, "test/fault_on": 1,
                                         "test/fault_value": 2e5})
    wait_for(lambda: rig.can.value("STAND_Pressures", "hst/pressure") > 1.5 * BAR, 5.0, "p_A biased by 2 bar")
    assert rig.can.value("STAND_Pressures", "hst/pressure") == pytest.approx(2 * BAR, abs=0.3 * BAR)


def test_modbus_server_listens_on_loopback_only(rig):
    port = rig.port
    listening = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":       # 0A = LISTEN
                listening.append(addr)
    assert listening == ["0100007F"]                      # 127.0.0.1, nothing else


@pytest.mark.parametrize("spec", ["can_drop=2", "freeze=nope/sensor", "bias=hst/pressure", "warp=9",
                                  "modbus_exception=x", "latency=em/speed:-1", "estop=1"])
@pytest.mark.offline
def test_bad_fault_spec_is_bad_input_naming_the_argument(spec, tmp_path):
    r = subprocess.run([sys.executable, "-m", "rig.cli", "emulate", "--stand-config", str(STAND),
                        "--can-channel", str(tmp_path / "c"), "--fault", spec],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--fault" in r.stderr and repr(spec) in r.stderr
    assert not (tmp_path / "c").exists()                  # nothing was started


def test_can_logger_records_the_emulators_frames(rig, tmp_path):
    out = tmp_path / "traffic.asc"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "rig_unix", "-c", rig.can.bus.channel_name,
                               "-f", str(out)], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        base = rig.can.count["STAND_Speeds"]
        time.sleep(3.0)                                   # python-can imports slowly
        wait_for(lambda: rig.can.count["STAND_Speeds"] > base + 100, 10.0, "traffic")
    finally:
        os.kill(logger.pid, signal.SIGINT)
        try:
            logger.wait(15)
        except subprocess.TimeoutExpired:
            os.kill(logger.pid, signal.SIGKILL)
            logger.wait(5)
    rx = [line.split() for line in out.read_text().splitlines() if " Rx " in line]
    ids = Counter(fields[2] for fields in rx)             # "<t> <channel> <hex id> Rx d <dlc> <data>"
    assert ids["100"] > 50 and ids["101"] > 50            # STAND_Speeds 0x100, STAND_Pressures 0x101
    assert all(fields[5] == "8" for fields in rx)


@pytest.mark.parametrize("rig", [("modbus_exception=4",)], indirect=True, ids=["modbus_exception=4"])
def test_modbus_exception_fault_answers_every_request_with_the_code(rig):
    p = rig.poller()
    wait_for(lambda: p.stats()["exceptions"] >= 3, 20.0, "three exception responses")
    assert set(p.stats()["exception_codes"]) == {4}
    assert math.isnan(p.latest("em/enable")[0])


def test_bad_and_stale_frames_are_counted(rig):
    good = {"a7v/displacement_setpoint": 0.5, "valve/relief_active": 0.0, "valve/relief_setpoint": 0.0}
    rig.can.bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))   # unknown id
    rig.can.bus.send(can.Message(arbitration_id=0x010, data=bytes(4), is_extended_id=False))   # RIG_Command, 4 bytes
    for counter in (3, 3, 3, 9):                           # two repeats, then a skip
        rig.can.bus.send(rig.codec.encode("RIG_Command", good, counter=counter))
    wait_for(lambda: (rig.can.value("STAND_A7V", "a7v/displacement") or 1.0) < 0.9, 10.0,
             "the displacement setpoint acting")
    stopped = rig.emu.stop()
    assert stopped is not None
    c = stopped["counters"]
    assert c["can_rx"] == 6
    assert c["can_rx_decode_errors"] == 2
    assert c["can_rx_unknown_id"] == 1 and c["can_rx_wrong_length"] == 1
    assert c["can_rx_counter_repeated"] == 2 and c["can_rx_counter_skipped"] == 1
    assert c["commands_can"] == 2                         # the repeated frames are stale, not applied


def test_after_a_host_stall_the_model_catches_up_with_the_wall_clock(rig):
    wait_for(lambda: rig.can.count["STAND_Speeds"] > 100, 10.0, "traffic")
    os.kill(rig.emu.proc.pid, signal.SIGSTOP)             # a 1 s stall of the emulator's process
    time.sleep(1.0)
    os.kill(rig.emu.proc.pid, signal.SIGCONT)
    wait_for(lambda: rig.can.count["STAND_Speeds"] > 0, 5.0, "traffic again")
    time.sleep(0.3)
    stopped = rig.emu.stop()
    assert stopped is not None
    c = stopped["counters"]
    assert c["stalls"] >= 1 and c["stall_max_s"] >= 0.9
    assert c["catchup_ticks"] >= 900                      # the second was integrated in 1 ms ticks ...
    assert c.get("ticks_skipped", 0) == 0                 # ... not skipped (cap 5 s)


# ---------------------------------------------------------------- fault switches in process
@pytest.mark.offline
def test_fault_specs_parse_into_switches():
    from sim_hw.faults import FaultSwitches

    f = FaultSwitches(["can_drop=0.25", "freeze=hst/pressure", "bias=em/speed:-3", "latency=kes1/speed:0.02",
                       "modbus_exception=6", "modbus_silence", "overpressure", "estop"])
    assert f.describe() == {"can_drop": 0.25, "freeze": ["hst/pressure"], "bias": {"em/speed": -3.0},
                            "latency": {"kes1/speed": 0.02}, "modbus_exception": 6, "modbus_silence": True,
                            "overpressure": True, "estop": True}
    f.set("clear_all", True)
    assert f.describe() == {}


@pytest.mark.offline
def test_sensor_faults_freeze_bias_delay_and_force_readings():
    from sim_hw.faults import FORCED_OVERPRESSURE_FACTOR, FaultSwitches

    f = FaultSwitches(["freeze=hst/pressure", "bias=em/speed:2", "latency=kes1/speed:0.005", "overpressure"])
    f.set("overpressure", False)
    seen = []
    for i in range(20):                                   # 1 ms samples, ramp of 1 per ms
        t = i * 1e-3
        v = f.filter(t, {"hst/pressure": 10.0 + i, "em/speed": 100.0 + i, "kes1/speed": float(i)},
                     pressure_limit=1e7, speed_limit=300.0)
        seen.append(v)
    assert all(v["hst/pressure"] == 10.0 for v in seen)   # frozen at the first value seen
    assert [v["em/speed"] for v in seen] == [102.0 + i for i in range(20)]
    assert [v["kes1/speed"] for v in seen[5:]] == [float(i - 5) for i in range(5, 20)]   # 5 ms late
    f.set("overpressure", True)
    v = f.filter(0.02, {"hst/pressure": 0.0}, pressure_limit=1e7, speed_limit=300.0)
    assert v["hst/pressure"] == FORCED_OVERPRESSURE_FACTOR * 1e7


@pytest.mark.offline
def test_can_drop_fraction_drops_about_that_share():
    from sim_hw.faults import FaultSwitches

    f = FaultSwitches(["can_drop=0.1"], seed=1)
    drops = sum(f.drop_frame() for _ in range(20000))
    assert 1700 < drops < 2300                            # binomial: 2000 +- 5 sigma (sigma = 42)
