"""The KES stand's envelope: what a cyclogram may command (rig/envelope.py checks it).

Drive torque within +- ``drive.max_torque_Nm``, brake torque within 0 .. ``brake.max_torque_Nm``, the
housing pressure setpoint between the vacuum pump's ultimate pressure and atmosphere, the drive enable
on/off.  No ramp limit: the drive and the brake follow any ramp within their 5 / 50 ms lags.
"""
from __future__ import annotations

from rig.envelope import Envelope


def kes_envelope(cfg) -> Envelope:
    """The envelope of a :class:`stands.kes.params.KesStandConfig`."""
    m_d, m_b, va = cfg.drive.max_torque_Nm, cfg.brake.max_torque_Nm, cfg.vacuum
    ranges = {"drive/torque_setpoint": (-m_d, m_d, "drive.max_torque_Nm"),
              "brake/torque_setpoint": (0.0, m_b, "brake.max_torque_Nm"),
              "vacuum/pressure_setpoint": (va.ultimate_pressure_Pa, va.atmospheric_pressure_Pa,
                                           "vacuum.ultimate_pressure_Pa .. vacuum.atmospheric_pressure_Pa"),
              "drive/enable": (0.0, 1.0, "on/off: 0 or 1")}
    return Envelope(ranges, {}, ("drive/enable",))
