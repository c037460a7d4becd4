"""The KES stand emulator over the wire (``rig emulate --stand-config config/stands/kes.yaml``).

Each test starts the KES emulator with the launcher on its own rig_unix
channel and a free Modbus port on 127.0.0.1, connects a
:class:`drivers.wire_stand.WireStand` for the KES stand (``stand: kes`` picks
its profile) and plays the controller.  The emulator runs against wall time
and this VM stalls for up to 200 ms: no test asserts a duration; every check
waits, with a generous timeout, for a condition, and the physics is judged
from the logged readings and their own arrival times.

Expected numbers from config/stands/kes.yaml by hand: J = 10.11 kg·m², so
100 N·m gives dw/dt = 9.89 rad/s² (losses below 0.4 N·m at these speeds, the
drive's 5 ms lag: together under 1 %; the tolerance of 10 % is for the
catch-up after host stalls and the 1 kHz sampling of a python loop); venting
to a 1000 Pa setpoint with tau_vent = 10 s raises the pressure by 900 (1 -
exp(-t/10)) Pa; a bearing heated with 3000 W on C = 6000 J/K rises 0.5 K/s.
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import can
import numpy as np
import pytest

from stands.kes.profile import kes_codec, load_kes_register_map
from drivers.wire_stand import WireStand
from stands.kes.params import load_kes_stand_config
from stands.kes.faults import KES_FAULT_IDS
from sim_hw.launcher import EmulatorProcess

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "kes.yaml"
READY_TIMEOUT_S = 120.0
FAULT_ID = {v: k for k, v in KES_FAULT_IDS.items()}


@pytest.fixture(scope="module")
def cfg():
    return load_kes_stand_config(STAND)


@pytest.fixture
def rig(cfg):
    """A KES emulator process, a WireStand connected to it, and a test-harness sender."""
    d = tempfile.mkdtemp(prefix="rigkes", dir="/tmp")          # short: UNIX socket paths are limited
    channel = os.path.join(d, "can")
    emu = EmulatorProcess(STAND, channel)
    stand = harness = None

    class Rig:
        pass

    r = Rig()
    try:
        ready = emu.wait_ready(READY_TIMEOUT_S)
        codec = kes_codec()
        stand = WireStand(cfg, codec, load_kes_register_map(), can_channel=channel,
                          modbus_port=ready["modbus_port"], configure_timeout_s=10.0)
        stand.configure()
        harness = can.Bus(interface="rig_unix", channel=channel, receive=False)
        r.stand, r.emu, r.codec, r.harness, r.t0 = stand, emu, codec, harness, time.monotonic()
        r.fault_counter = 0
        yield r
    finally:
        if stand is not None:
            stand.shutdown()
        if harness is not None:
            harness.shutdown()
        emu.stop()                                               # SIGTERM to the PID it started
        shutil.rmtree(d, ignore_errors=True)


def fault(r, kind: str, on: bool = True, value: float = 0.0) -> None:
    """Switch a fault through the DBC's TEST_FaultInjection frame (sent twice: a lost frame is no failure)."""
    values = {"test/fault_id": float(FAULT_ID[kind]), "test/fault_target": 0.0, "test/fault_on": float(on),
              "test/fault_value": float(value)}
    msg = r.codec.encode("TEST_FaultInjection", values, counter=r.fault_counter)
    r.fault_counter += 1
    r.harness.send(msg)


def run(r, seconds: float, commands: dict[str, float] | None = None, names=("kes/speed",), until=None,
        hold_safe: dict[str, float] | None = None):
    """Read and write at ~1 kHz for ``seconds`` (or until ``until(m)``); return {name: [(t_arrival, value)]}."""
    out = {n: [] for n in names}
    end = time.monotonic() + seconds
    last_t = {n: None for n in names}
    while time.monotonic() < end:
        now = time.monotonic()
        t = now - r.t0
        m = r.stand.read(t, 1e-3)
        for n in names:
            stamp = now - m.age(n)
            if math.isfinite(stamp) and stamp != last_t[n]:      # each new value once, at its arrival
                last_t[n] = stamp
                out[n].append((stamp - r.t0, m[n]))
        if until is not None and until(m):
            break
        if hold_safe is not None:
            r.stand.hold_safe(hold_safe)
        elif commands is not None:
            r.stand.write(t, 1e-3, commands)
        time.sleep(0.001)
    return {n: np.array(v).reshape(-1, 2) for n, v in out.items()}


def slope(series: np.ndarray) -> float:
    """Least-squares slope of value over time."""
    return float(np.polyfit(series[:, 0], series[:, 1], 1)[0])


def test_drive_torque_accelerates_the_rotor_at_m_over_j_and_vacuum_setpoint_moves_the_pressure(rig, cfg):
    r = rig
    r.stand.activate()
    m_set = 100.0
    log = run(r, 2.5, {"drive/enable": 1.0, "drive/torque_setpoint": m_set, "vacuum/pressure_setpoint": 1000.0},
              names=("kes/speed", "kes/housing_pressure"))
    w = log["kes/speed"]
    moving = w[(w[:, 1] > 1.0) & (w[:, 1] < w[-1, 1] - 0.5)]        # after the enable arrived, before the end
    assert len(moving) > 200 and moving[-1, 0] - moving[0, 0] > 1.0
    assert slope(moving) == pytest.approx(m_set / cfg.rotor.inertia_kgm2, rel=0.10)
    p = log["kes/housing_pressure"]
    assert p[-1, 1] - p[0, 1] > 50.0                                  # ~900 (1 - exp(-0.2)) = 163 Pa in 2 s
    value, _age = r.stand.readback("vacuum/pressure_setpoint")
    assert value == pytest.approx(1000.0)
    assert r.stand.readback("drive/enable")[0] == 1.0


def test_the_four_kes_faults_act_on_the_physics(rig, cfg):
    r = rig
    r.stand.activate()
    run(r, 1.0, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0})            # spin up to ~10 rad/s
    base = run(r, 0.5, {"drive/enable": 1.0, "drive/torque_setpoint": 0.0, "brake/torque_setpoint": 20.0},
               names=("brake/torque", "kes/vibration", "kes/housing_pressure", "kes/bearing_temp_de",
                      "kes/bearing_temp_nde"))
    assert np.mean(base["brake/torque"][-50:, 1]) == pytest.approx(20.0, abs=0.5)
    fault(r, "brake_failure", value=0.5)
    fault(r, "vibration_rise", value=5e-3)                                        # m/s
    fault(r, "bearing_overheat", value=3000.0)                                    # W
    fault(r, "vacuum_loss")
    log = run(r, 3.0, {"drive/enable": 1.0, "drive/torque_setpoint": 0.0, "brake/torque_setpoint": 20.0},
              names=("brake/torque", "kes/vibration", "kes/housing_pressure", "kes/bearing_temp_de",
                     "kes/bearing_temp_nde", "kes/speed"))
    assert np.mean(log["brake/torque"][-50:, 1]) == pytest.approx(10.0, abs=0.5)   # half the brake lost
    assert np.mean(log["kes/vibration"][-50:, 1]) == pytest.approx(
        np.mean(base["kes/vibration"][:, 1]) + 5e-3, abs=0.1e-3)
    de = log["kes/bearing_temp_de"]
    assert slope(de[de[:, 0] > de[0, 0] + 0.5]) == pytest.approx(3000.0 / cfg.bearings.de.heat_capacity_J_K, rel=0.25)
    nde = log["kes/bearing_temp_nde"][:, 1]
    assert nde.max() - nde.min() < 0.35                                            # the other bearing: noise only
    assert log["kes/housing_pressure"][-1, 1] > 10_000.0                            # venting: ~40 kPa in 3 s
    assert log["kes/speed"][-1, 1] > 0.0


def test_lost_heartbeat_puts_the_emulator_in_its_safe_state_and_the_rotor_coasts(rig, cfg):
    r = rig
    r.stand.activate()
    run(r, 1.0, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0})
    # the controller stops sending (no heartbeat, no command): the emulator's watchdog trips
    log = run(r, 10.0, None, names=("stand/state", "stand/fault_heartbeat_lost", "kes/speed", "kes/shaft_torque"),
              until=lambda m: m["stand/state"] == 3)
    assert log["stand/state"][-1, 1] == 3
    coast = run(r, 1.0, None, names=("kes/speed", "kes/shaft_torque", "stand/fault_heartbeat_lost"))
    assert coast["stand/fault_heartbeat_lost"][-1, 1] == 1
    assert abs(np.mean(coast["kes/shaft_torque"][-100:, 1])) < 0.5                 # drive torque gone
    w = coast["kes/speed"]
    assert -0.5 < slope(w) < 0.0                                                     # coasting: losses only
    assert wait_readback(r, "drive/enable", 0.0)                                     # the coil reads back 0
    # the controller's safe-stop sequence brakes (hold_safe), the emulator applies it while latched
    r.stand.deactivate()
    brake = run(r, 1.5, names=("kes/speed", "brake/torque"), hold_safe={"brake/torque_setpoint": 30.0})
    assert np.mean(brake["brake/torque"][-50:, 1]) == pytest.approx(30.0, abs=0.5)
    late = brake["kes/speed"][brake["kes/speed"][:, 0] > brake["kes/speed"][0, 0] + 0.3]
    assert slope(late) == pytest.approx(-30.0 / cfg.rotor.inertia_kgm2, rel=0.15)


def wait_readback(r, name: str, value: float, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if r.stand.readback(name)[0] == value:
            return True
        time.sleep(0.02)
    return False
