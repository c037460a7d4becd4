"""The stand's DBC and its codec (config/can/a7v_zm44_kes.dbc, drivers/can_codec.py).

Expected ranges, resolutions and raw bytes are written here from the DBC's
scaling and hand unit factors (rpm = 2*pi/60 rad/s, bar = 1e5 Pa, mm = 1e-3 m,
degC = K - 273.15), not taken from the codec.
"""
from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.can_codec import CanCodec, DecodeError
from drivers.can_unix import UnixDatagramBus
from drivers.signals import A7V_ZM44_KES_SIGNALS
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
RPM = 2.0 * math.pi / 60.0

#: canonical -> (frame, minimum SI, maximum SI, resolution SI); resolution 0 = float32
EXPECTED = {
    "em/speed": ("STAND_Speeds", -4000 * RPM, 4000 * RPM, 0.125 * RPM),
    "kes1/speed": ("STAND_Speeds", -4000 * RPM, 4000 * RPM, 0.125 * RPM),
    "kes2/speed": ("STAND_Speeds", -4000 * RPM, 4000 * RPM, 0.125 * RPM),
    "hst/pressure": ("STAND_Pressures", -1e5, 400e5, 0.01e5),
    "a7v/control_pressure": ("STAND_Pressures", -1e5, 400e5, 0.01e5),
    "a7v/displacement": ("STAND_A7V", 0.0, 1.0, 1e-4),
    "a7v/spool_position": ("STAND_A7V", -5e-3, 15e-3, 1e-6),
    "a7v/torque": ("STAND_Torques", -300.0, 300.0, 0.01),
    "zm44/torque": ("STAND_Torques", -300.0, 300.0, 0.01),
    "oil/temperature": ("STAND_Temperatures", 233.15, 423.15, 0.1),
    "stand/state": ("STAND_Status", 0, 4, 1),
    "stand/fault_overpressure": ("STAND_Status", 0, 1, 1),
    "stand/fault_overspeed": ("STAND_Status", 0, 1, 1),
    "stand/fault_estop": ("STAND_Status", 0, 1, 1),
    "stand/fault_heartbeat_lost": ("STAND_Status", 0, 1, 1),
    "stand/fault_sensor": ("STAND_Status", 0, 1, 1),
    "a7v/displacement_setpoint": ("RIG_Command", 0.0, 1.0, 1e-4),
    "valve/relief_setpoint": ("RIG_Command", 0.0, 350e5, 0.01e5),
    "valve/relief_active": ("RIG_Command", 0, 1, 1),
    "rig/heartbeat": ("RIG_Heartbeat", 0, 255, 1),
    "test/fault_id": ("TEST_FaultInjection", 0, 255, 1),
    "test/fault_target": ("TEST_FaultInjection", 0, 10, 1),
    "test/fault_on": ("TEST_FaultInjection", 0, 1, 1),
    "test/fault_value": ("TEST_FaultInjection", -1e9, 1e9, 0),
    "test/echo_token": ("TEST_Echo", 0, 65535, 1),
    "stand/echo_token": ("STAND_Echo", 0, 65535, 1),
}


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec(DBC)


def frame_values(codec: CanCodec, frame: str, **override: float) -> dict[str, float]:
    """All signals of a frame at their minimum, with overrides by canonical name."""
    out = {name: EXPECTED[name][1] for name in codec.frame_signals(frame)}
    out.update({k.replace("__", "/"): v for k, v in override.items()})
    return out


def tolerance(name: str, value: float) -> float:
    resolution = EXPECTED[name][3]
    return 0.5 * resolution * (1 + 1e-9) if resolution else abs(value) * 2.0**-24 + 1e-30


def test_dbc_maps_exactly_the_expected_signals_with_their_ranges(codec):
    assert dict(codec.signals()) == {name: spec[0] for name, spec in EXPECTED.items()}
    for name, (_, lo, hi, res) in EXPECTED.items():
        sig = codec.signal(name)
        assert sig.minimum_si == pytest.approx(lo, rel=1e-12, abs=1e-12), name
        assert sig.maximum_si == pytest.approx(hi, rel=1e-12, abs=1e-12), name
        assert sig.resolution_si == pytest.approx(res, rel=1e-12), name


def test_every_fast_measurement_of_the_signal_table_is_on_can(codec):
    from drivers.signals import FAST_MEASUREMENTS
    assert set(FAST_MEASUREMENTS) <= {name for name, _ in codec.signals()}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_every_signal_round_trips_at_min_max_zero_within_half_a_bit(codec, name):
    frame, lo, hi, _ = EXPECTED[name]
    points = [lo, hi, min(max(0.0, lo), hi), lo + 0.37 * (hi - lo)]
    for point in points:
        values = frame_values(codec, frame)
        values[name] = point
        decoded_frame, decoded, _ = codec.decode(codec.encode(frame, values, counter=3))
        assert decoded_frame == frame
        assert abs(decoded[name] - point) <= tolerance(name, point), (name, point, decoded[name])


def test_raw_bytes_follow_the_documented_scaling(codec):
    # 1500 rpm at 0.125 rpm/bit = 12000 = 0x2EE0, Intel order; -8 rpm = -64 = 0xFFC0
    msg = codec.encode("STAND_Speeds", {"em/speed": 1500 * RPM, "kes1/speed": -8 * RPM, "kes2/speed": 0.0}, 9)
    assert (msg.arbitration_id, msg.dlc, bytes(msg.data)) == (0x100, 8, bytes.fromhex("e02ec0ff00000090"))
    # 25 bar: (25 + 1) / 0.01 = 2600 = 0x0A28; -1 bar = raw 0
    msg = codec.encode("STAND_Pressures", {"hst/pressure": 25e5, "a7v/control_pressure": -1e5}, 0)
    assert bytes(msg.data)[:4] == bytes.fromhex("280a0000")
    # 40 degC = 313.15 K at 0.1 degC/bit = 400 = 0x0190
    msg = codec.encode("STAND_Temperatures", {"oil/temperature": 313.15}, 1)
    assert bytes(msg.data)[:2] == bytes.fromhex("9001")
    _, values, _ = codec.decode(msg)
    assert values["oil/temperature"] == pytest.approx(313.15, abs=0.05)


def test_counter_wraps_modulo_sixteen(codec):
    assert codec.counter_modulus("STAND_Speeds") == 16
    values = frame_values(codec, "STAND_Speeds")
    seen = [codec.decode(codec.encode("STAND_Speeds", values, counter=n))[2] for n in range(40)]
    assert seen == [n % 16 for n in range(40)]
    assert codec.encode("STAND_Speeds", values, counter=16).data == codec.encode("STAND_Speeds", values, 0).data


def test_out_of_range_encode_names_the_signal(codec):
    values = frame_values(codec, "STAND_Pressures")
    with pytest.raises(ValueError, match=r"hst/pressure.*outside the DBC range \[-1, 400\] bar"):
        codec.encode("STAND_Pressures", {**values, "hst/pressure": 401e5})
    with pytest.raises(ValueError, match="a7v/control_pressure"):
        codec.encode("STAND_Pressures", {**values, "a7v/control_pressure": -1e5 - 0.6e3})  # 0.6 bit below
    # within half a bit of the limit: rounded onto it
    _, decoded, _ = codec.decode(codec.encode("STAND_Pressures", {**values, "hst/pressure": 400e5 + 0.4e3}))
    assert decoded["hst/pressure"] == pytest.approx(400e5, abs=1.0)
    with pytest.raises(ValueError, match="a7v/displacement_setpoint.*not a finite"):
        codec.encode("RIG_Command", {**frame_values(codec, "RIG_Command"), "a7v/displacement_setpoint": float("nan")})
    with pytest.raises(ValueError, match="em/speed"):
        codec.encode("STAND_Speeds", {**frame_values(codec, "STAND_Speeds"), "em/speed": np.float64(5000 * RPM)})


def test_encode_wants_exactly_the_frame_signals(codec):
    values = frame_values(codec, "RIG_Command")
    with pytest.raises(ValueError, match="missing valve/relief_active"):
        codec.encode("RIG_Command", {k: v for k, v in values.items() if k != "valve/relief_active"})
    with pytest.raises(ValueError, match="not in this frame: em/speed"):
        codec.encode("RIG_Command", {**values, "em/speed": 0.0})
    with pytest.raises(ValueError, match="no frame 'RIG_Cmd'"):
        codec.encode("RIG_Cmd", values)


def test_decode_refuses_unknown_ids_and_wrong_lengths(codec):
    with pytest.raises(DecodeError, match="unknown 11-bit id 0x555"):
        codec.decode(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))
    with pytest.raises(DecodeError, match="unknown 29-bit id 0x100"):
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)))
    with pytest.raises(DecodeError, match="STAND_Speeds.*7 data bytes, the DBC says 8") as err:
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(7)))
    assert (err.value.frame_id, err.value.length) == (0x100, 7)
    with pytest.raises(DecodeError, match="remote frame"):
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8))


def test_frames_by_node_and_their_cycle_times(codec):
    assert set(codec.frames_from("STAND")) == {
        "STAND_Speeds", "STAND_Pressures", "STAND_A7V", "STAND_Torques", "STAND_Temperatures", "STAND_Status",
        "STAND_Echo"}
    assert set(codec.frames_from("RIG")) == {"RIG_Command", "RIG_Heartbeat"}
    assert codec.frames_from("TEST") == ["TEST_FaultInjection", "TEST_Echo"]
    rates = {f: codec.cycle_time_s(f) for f in codec.frame_names()}
    assert rates == {
        "RIG_Command": 0.001, "RIG_Heartbeat": 0.01, "STAND_Status": 0.1, "STAND_Speeds": 0.001,
        "STAND_Pressures": 0.001, "STAND_A7V": 0.001, "STAND_Torques": 0.001, "STAND_Temperatures": 0.1,
        "TEST_FaultInjection": None, "TEST_Echo": None, "STAND_Echo": None,
    }
    with pytest.raises(ValueError, match="no node 'EMU'"):
        codec.frames_from("EMU")


def test_ids_are_11_bit_and_commands_outrank_measurements(codec):
    ids = {f: codec.frame_id(f) for f in codec.frame_names()}
    assert all(0 <= i <= 0x7FF for i in ids.values())
    assert max(ids[f] for f in codec.frames_from("RIG")) < min(ids[f] for f in codec.frames_from("STAND"))
    harness = {"TEST_FaultInjection", "TEST_Echo", "STAND_Echo"}          # the test harness's 0x6F0-0x6FF
    assert all(0x6F0 <= ids[f] <= 0x6FF for f in harness)
    assert max(ids[f] for f in ids if f not in harness) < 0x6F0


def test_fault_target_table_names_canonical_signals(codec):
    targets = codec.signal("test/fault_target").choices
    table = {s.name for s in A7V_ZM44_KES_SIGNALS}
    assert all(text in table for raw, text in targets.items() if raw != 0)


def test_a_frame_survives_the_bus_between_two_codecs(codec):
    channel = Path(tempfile.mkdtemp(prefix="rc-", dir="/tmp"))
    try:
        with UnixDatagramBus(channel) as rig, UnixDatagramBus(channel) as stand:
            command = {"a7v/displacement_setpoint": 0.65, "valve/relief_active": 1.0, "valve/relief_setpoint": 85e5}
            rig.send(codec.encode("RIG_Command", command, counter=21))
            frame, values, counter = codec.decode(stand.recv(30.0))
    finally:
        shutil.rmtree(channel, ignore_errors=True)
    assert (frame, counter) == ("RIG_Command", 5)
    assert values == pytest.approx(command, abs=0.5e3)


def _mutate(tmp_path: Path, old: str, new: str) -> Path:
    text = DBC.read_text()
    assert old in text, old
    path = tmp_path / "bad.dbc"
    path.write_text(text.replace(old, new, 1))
    return path


def _line_of(path: Path, text: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if text in line)


@pytest.mark.parametrize(
    "old, new, field, message",
    [
        ("BO_ 24 RIG_Heartbeat: 8 RIG", "BO_ 24 RIG_Heartbeat 8 RIG", "", "not a valid DBC file"),
        ('STAND_KES1_Speed "signal: kes1/speed; ', 'STAND_KES1_Speed "', "STAND_Speeds.STAND_KES1_Speed",
         "does not name the canonical signal"),
        ('[-40|150] "degC"', '[-40|150] "furlong"', "STAND_Temperatures.STAND_Oil_Temperature",
         "unit 'furlong' does not fit oil/temperature"),
        ('[-1|400] "bar" RIG\n SG_ STAND_A7V_Control', '[-1|700] "bar" RIG\n SG_ STAND_A7V_Control',
         "STAND_Pressures.STAND_HST_Pressure", "does not fit the signal's raw bits"),
        ("signal: kes2/speed;", "signal: kes1/speed;", "STAND_Speeds.STAND_KES2_Speed", "already used"),
        ('[0|4] "-" RIG', '[0|4] "rpm" RIG', "STAND_Status.STAND_State", "does not fit stand/state"),
    ],
    ids=["syntax", "no-canonical-comment", "unknown-unit", "range-too-wide", "duplicate", "unit-on-extra"],
)
def test_malformed_dbc_raises_config_error_naming_file_line_and_field(tmp_path, old, new, field, message):
    path = _mutate(tmp_path, old, new)
    with pytest.raises(ConfigError, match=message) as err:
        CanCodec(path)
    assert err.value.path == str(path) and err.value.field == field
    anchor = new.split("\n")[0] if not field else f"SG_ {field.split('.')[1]} :"
    assert err.value.line == _line_of(path, anchor)
    assert err.value.exit_code == 2


def test_missing_or_empty_dbc_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        CanCodec(tmp_path / "nowhere.dbc")
    empty = tmp_path / "empty.dbc"
    empty.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_:\n')
    with pytest.raises(ConfigError, match="no messages"):
        CanCodec(empty)


def test_float32_logs_keep_every_dbc_value_exactly():
    """A log stores measurements as float32 (rig.log_process.default_precision): for every DBC signal the
    float32 spacing at its largest value is below half a bit of the signal, so the float64 value the
    controller decoded is the float32 nearest to it and comes back exactly by rounding to the DBC grid."""
    codec = CanCodec(DBC)
    checked = 0
    for canonical, _unit in codec.signals():
        sig = codec.signal(canonical)
        if sig.is_float or sig.resolution_si == 0.0:
            continue
        top = max(abs(sig.minimum_si), abs(sig.maximum_si))
        spacing = float(np.spacing(np.float32(top)))
        assert spacing < 0.5 * sig.resolution_si, (canonical, spacing, sig.resolution_si)
        # the round trip itself, at the top of the range and a few grid points
        k = np.arange(0, int(round((sig.maximum_si - sig.minimum_si) / sig.resolution_si)) + 1,
                      max(1, int((sig.maximum_si - sig.minimum_si) / sig.resolution_si) // 997))
        grid = sig.minimum_si + k * sig.resolution_si
        stored = grid.astype(np.float32).astype(np.float64)
        back = sig.minimum_si + np.round((stored - sig.minimum_si) / sig.resolution_si) * sig.resolution_si
        np.testing.assert_array_equal(back, grid)
        checked += 1
    assert checked >= 10
