"""The KES stand's CAN contract (config/can/kes.dbc) and register map (config/modbus/kes.yaml).

Resolutions are the characterisation requirements of the KES stand brief:
speed 0.1 rpm (0.0105 rad/s), torque 0.01 N·m, pressure 0.1 Pa over
0..110 kPa, temperature 0.1 K, vibration 0.01 mm/s.
"""
from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest

from drivers.can_codec import CanCodec
from stands.kes.profile import (KES_CAN_COMMANDS, KES_CAN_SIGNALS, KES_DBC, KES_MODBUS_COMMANDS,
                                       KES_MODBUS_SIGNALS, KES_SAFE_COMMANDS, kes_codec, load_kes_register_map)
from stands.kes.signals import KES_STAND_SIGNALS
from drivers.stand_profile import profile_for
from stands.a7v_zm44_kes.profile import A7V_PROFILE
from stands.kes.profile import KES_PROFILE
from foundation.errors import ConfigError

RPM = math.pi / 30.0


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return kes_codec()


def test_dbc_loads_strict_with_cantools():
    db = cantools.database.load_file(KES_DBC, database_format="dbc", strict=True)
    assert {m.name for m in db.messages} >= {"RIG_Command", "RIG_Heartbeat", "STAND_Status", "TEST_FaultInjection"}


def test_every_kes_measured_and_command_signal_is_on_can_or_modbus(codec):
    rmap = load_kes_register_map()
    on_can = {n for n, _f in codec.signals()}
    on_modbus = set(rmap.signals)
    for s in KES_STAND_SIGNALS:
        if s.kind in ("measured", "command"):
            assert s.name in on_can | on_modbus, s.name
    assert set(KES_CAN_SIGNALS) <= on_can
    assert set(KES_MODBUS_SIGNALS) <= on_modbus
    assert all(rmap.signals[n].writable for n in KES_MODBUS_COMMANDS)
    assert set(codec.frame_signals("RIG_Command")) == set(KES_CAN_COMMANDS)


def test_units_on_the_wire_map_to_the_si_units_of_the_signal_table(codec):
    units = {s.name: s.unit for s in KES_STAND_SIGNALS}
    for name, _frame in codec.signals():
        assert codec.signal(name).si_unit == units[name], name
    for name, sig in load_kes_register_map().signals.items():
        assert sig.si_unit == units[name], name


@pytest.mark.parametrize("name, finest", [
    ("kes/speed", 0.1 * RPM), ("drive/speed", 0.1 * RPM),
    ("kes/shaft_torque", 0.01), ("brake/torque", 0.01), ("drive/torque_setpoint", 0.01),
    ("brake/torque_setpoint", 0.01),
    ("kes/housing_pressure", 0.1), ("kes/bearing_temp_de", 0.1), ("kes/bearing_temp_nde", 0.1),
    ("kes/vibration", 0.01e-3), ("drive/power", 1.0), ("brake/power", 1.0),
])
def test_resolution_is_fine_enough_for_characterisation(codec, name, finest):
    assert codec.signal(name).resolution_si <= finest * (1 + 1e-9)


def test_ranges_cover_the_stand_and_noise_around_zero(codec):
    p = codec.signal("kes/housing_pressure")
    assert p.minimum_si < 0.0 and p.maximum_si >= 110e3
    w = codec.signal("kes/speed")
    assert w.minimum_si < 0.0 and w.maximum_si > 1.2 * 8400 * RPM     # a forced overspeed reading fits
    assert codec.signal("brake/torque").minimum_si < 0.0
    assert codec.signal("brake/torque_setpoint").maximum_si >= 400.0
    assert codec.signal("drive/torque_setpoint").maximum_si >= 200.0


def test_encode_decode_round_trip_within_half_a_bit(codec):
    values = {"kes/speed": 837.758, "drive/speed": 418.879, "kes/shaft_torque": -123.456, "brake/torque": 23.9,
              "drive/power": -74999.6, "brake/power": 19999.2, "kes/housing_pressure": 100.04,
              "kes/vibration": 2.5e-3, "kes/bearing_temp_de": 326.7, "kes/bearing_temp_nde": 293.15,
              "drive/torque_setpoint": 199.99, "brake/torque_setpoint": 23.9}
    for frame in codec.frame_names():
        sigs = codec.frame_signals(frame)
        if not set(sigs) <= set(values):
            continue
        msg = codec.encode(frame, {n: values[n] for n in sigs}, counter=5)
        name, got, counter = codec.decode(msg)
        assert name == frame and counter == 5
        for n in sigs:
            assert got[n] == pytest.approx(values[n], abs=0.5 * codec.signal(n).resolution_si + 1e-9), n


def test_status_and_test_frames_round_trip(codec):
    status = {"stand/state": 3.0, "stand/fault_overspeed": 0.0, "stand/fault_estop": 1.0,
              "stand/fault_heartbeat_lost": 0.0, "stand/fault_sensor": 0.0, "stand/fault_containment": 1.0}
    assert codec.decode(codec.encode("STAND_Status", status, counter=1))[1] == status
    fault = {"test/fault_id": 12.0, "test/fault_target": 0.0, "test/fault_on": 1.0, "test/fault_value": 500.0}
    assert codec.decode(codec.encode("TEST_FaultInjection", fault))[1] == fault


def test_heartbeat_timeout_is_written_in_the_dbc(codec):
    from sim_hw.emulator_core import heartbeat_timeout_s

    assert heartbeat_timeout_s(codec) == pytest.approx(0.05)
    assert codec.cycle_time_s("RIG_Heartbeat") == pytest.approx(0.01)


def test_the_a7v_dbc_does_not_meet_the_kes_contract():
    with pytest.raises(ConfigError):
        kes_codec(Path(KES_DBC).parent / "a7v_zm44_kes.dbc")


def test_profiles_follow_the_stand_key():
    assert profile_for("kes") is KES_PROFILE
    assert profile_for("a7v_zm44_kes") is A7V_PROFILE
    assert KES_PROFILE.safe_commands == KES_SAFE_COMMANDS
    assert KES_SAFE_COMMANDS == {"drive/enable": 0.0, "drive/torque_setpoint": 0.0, "brake/torque_setpoint": 0.0,
                                 "vacuum/pressure_setpoint": 100.0}
