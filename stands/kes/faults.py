"""Fault switches of the KES stand emulator (:mod:`sim_hw.faults` with the KES stand's tables).

Specs (``rig emulate --stand-config config/stands/kes.yaml --fault SPEC``, a
``faults:`` file, or :meth:`KesFaultSwitches.set`), values in SI like every
fault value of the emulators::

    vacuum_loss                 the housing vents (a broken window or seal: vacuum.fault_vent_time_constant_s)
    bearing_overheat=500        500 W of extra heat into the drive-end bearing (0..1e5 W)
    vibration_rise=0.005        +0.005 m/s = +5 mm/s rms on the vibration sensor's physics (0..0.1 m/s)
    brake_failure=0.5           the brake loses 50 % of its torque (share 0..1; 1 = no brake torque)
    containment_open            the containment interlock opens (kes/containment_closed = 0, the stand goes safe)
    estop                       the e-stop is pressed (io/estop = 1, the stand goes safe)
    overspeed                   kes/speed reads FORCED_OVERSPEED_FACTOR x the overspeed trip speed
    can_drop=0.1, freeze=kes/speed, bias=kes/housing_pressure:50, latency=kes/speed:0.02,
    modbus_silence, modbus_exception=4   as on the A7V stand (sim_hw/faults.py)

The four KES faults act on the *physics* (model inputs ``fault/*`` of
``stands/kes/model.py``): the pressure really rises, the bearing really
heats, so every sensor of it shows the effect.  The sensor faults act on the
reported values only, as on the A7V stand.  ``overpressure`` does not exist
here (the housing pressure is no trip of the stand).

At run time the DBC's ``TEST_FaultInjection`` frame (``config/can/kes.dbc``)
switches them: FaultId 1 can_drop ... 9 estop as on the A7V stand, 10
containment_open, 11 vacuum_loss, 12 bearing_overheat, 13 vibration_rise, 14
brake_failure, 255 clear all (also the operator reset); FaultTarget 1
kes/speed ... 10 brake/power; FaultValue SI.

The switches keep their state as arrays for the compiled tick
(:mod:`stands.kes.tick`) as every :class:`sim_hw.faults.FaultSwitches` does
(its module docstring): :attr:`~sim_hw.faults.FaultSwitches.sensor_state`
(a column per sensor of :data:`KES_SENSORS`), ``switches`` (:data:`SW_NAMES`)
and the latency rings.
"""
from __future__ import annotations

from sim_hw.faults import (  # noqa: F401  (the array layout, re-exported for stands/kes/tick.py)
    FORCED_OVERSPEED_FACTOR, FS_BIAS, FS_BIAS_ON, FS_DELAY, FS_FREEZE_ON, FS_FROZEN, FS_FROZEN_SET,
    FS_LATENCY_ON, FS_ROWS, HISTORY_START, FaultSwitches)

__all__ = ["KesFaultSwitches", "KES_SENSORS", "KES_FAULT_IDS", "KES_FAULT_TARGETS", "KES_MODEL_FAULTS",
           "FS_ROWS", "SW_NAMES", "HISTORY_START"]

#: TEST_FaultTarget value table of config/can/kes.dbc
KES_FAULT_TARGETS = {1: "kes/speed", 2: "kes/shaft_torque", 3: "kes/housing_pressure", 4: "kes/bearing_temp_de",
                     5: "kes/bearing_temp_nde", 6: "kes/vibration", 7: "drive/speed", 8: "drive/power",
                     9: "brake/torque", 10: "brake/power"}
#: sensors a sensor fault may name (the CAN measurements)
KES_SENSORS = tuple(KES_FAULT_TARGETS.values())
#: TEST_FaultId value table of config/can/kes.dbc
KES_FAULT_IDS = {1: "can_drop", 2: "freeze", 3: "bias", 4: "latency", 5: "modbus_silence", 6: "modbus_exception",
                 8: "overspeed", 9: "estop", 10: "containment_open", 11: "vacuum_loss", 12: "bearing_overheat",
                 13: "vibration_rise", 14: "brake_failure", 255: "clear_all"}
#: fault switch -> the model input it drives (stands/kes/model.py FAULTS)
KES_MODEL_FAULTS = {"vacuum_loss": "fault/vacuum_loss", "bearing_overheat": "fault/bearing_heat_de",
                    "vibration_rise": "fault/vibration_extra", "brake_failure": "fault/brake_failure"}

#: entries of :attr:`KesFaultSwitches.switches` (the attribute of the same name: share, 0/1 or code)
SW_NAMES = ("can_drop", "modbus_silence", "modbus_exception", "overspeed", "estop", "containment_open")
(SW_CAN_DROP, SW_MODBUS_SILENCE, SW_MODBUS_EXCEPTION, SW_OVERSPEED, SW_ESTOP, SW_CONTAINMENT_OPEN) = range(
    len(SW_NAMES))


class KesFaultSwitches(FaultSwitches):
    """All fault switches of one KES emulator or stepped KES stand (thread-safe).

    Args:
        specs: Fault specs to switch on at start (module docstring).
        seed: Seed of the frame-drop random generator.

    Raises:
        ConfigError: A spec does not parse (``--fault`` named as the field).
    """

    SENSORS = KES_SENSORS
    FLAGS = ("modbus_silence", "overspeed", "estop", "containment_open", "vacuum_loss")
    VALUE_FAULTS = {"bearing_overheat": (0.0, 1e5), "vibration_rise": (0.0, 0.1), "brake_failure": (0.0, 1.0)}
    FAULT_IDS = KES_FAULT_IDS
    FAULT_TARGETS = KES_FAULT_TARGETS
    FORCED = {"overspeed": ("kes/speed", "speed_limit", FORCED_OVERSPEED_FACTOR)}
    SWITCHES = SW_NAMES
    EXAMPLES = ("vacuum_loss, bearing_overheat=500 (W), vibration_rise=0.005 (m/s), brake_failure=0.5 (share), "
                "containment_open, estop, overspeed, can_drop=0.1, freeze=kes/speed, bias=kes/housing_pressure:50, "
                "latency=kes/speed:0.02, modbus_silence, modbus_exception=4")

    def model_inputs(self) -> dict[str, float]:
        """The model's fault inputs and containment input as the switches say now (SI)."""
        with self._lock:
            return {"fault/vacuum_loss": 1.0 if self.vacuum_loss else 0.0,
                    "fault/bearing_heat_de": self.values.get("bearing_overheat", 0.0),
                    "fault/vibration_extra": self.values.get("vibration_rise", 0.0),
                    "fault/brake_failure": self.values.get("brake_failure", 0.0),
                    "kes/containment_closed": 0.0 if self.containment_open else 1.0}
