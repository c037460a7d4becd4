"""The Stand interface's contract, on the in-process model stand.

The same behaviour (lifecycle, refusals, ownership, safe state) will be
required of the stand over the wire; these are the cases that need no wire.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from drivers.model_stand import ModelStand
from drivers.stand import Lifecycle
from foundation.errors import DriverError
from rig.simulate import load_stand

STAND = Path(__file__).resolve().parents[3] / "config" / "stands" / "a7v_zm44_kes.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_stand(STAND)


def test_lifecycle_goes_unconfigured_inactive_active_and_back(cfg):
    stand = ModelStand(cfg)
    assert stand.state is Lifecycle.UNCONFIGURED
    with pytest.raises(DriverError):
        stand.read(0.0, 1e-3)
    stand.configure()
    assert stand.state is Lifecycle.INACTIVE
    m = stand.read(0.0, 1e-3)                      # measurements readable while inactive
    assert m["em/speed"] == 0.0 and m.age("em/speed") == 0.0
    with pytest.raises(DriverError, match="inactive"):
        stand.write(0.0, 1e-3, {"em/enable": 1.0})
    with pytest.raises(DriverError):
        stand.configure()
    stand.activate()
    assert stand.state is Lifecycle.ACTIVE
    stand.deactivate()
    assert stand.state is Lifecycle.INACTIVE
    stand.shutdown()
    assert stand.state is Lifecycle.UNCONFIGURED


def test_commands_reach_the_plant_only_when_active(cfg):
    with ModelStand(cfg) as stand:
        stand.activate()
        stand.write(0.0, 1e-3, {"em/enable": 1.0})
        for k in range(500):
            m = stand.read(k * 1e-3, 1e-3)
        # EM from rest with 2 M_N = 39 N·m on 0.145 kg·m²: > 100 rad/s within 0.5 s
        assert m["em/speed"] > 100.0
        with pytest.raises(DriverError, match="not commands"):
            stand.write(0.5, 1e-3, {"em/speed": 3.0})


def test_safe_state_disables_the_em_vents_and_goes_to_minimum_displacement(cfg):
    with ModelStand(cfg) as stand:
        stand.activate()
        stand.write(0.0, 1e-3, {"em/enable": 1.0, "valve/relief_active": 1.0, "valve/relief_setpoint": 50e5})
        for k in range(3000):
            stand.read(k * 1e-3, 1e-3)
        stand.deactivate()                          # through the safe state
        assert stand.model.command("em/enable") == 0.0
        assert stand.model.command("valve/relief_active") == 0.0
        for k in range(500):
            m = stand.read(k * 1e-3, 1e-3)
        assert m["a7v/displacement"] == pytest.approx(0.2, abs=1e-9)
        assert m["hst/pressure"] < 1e5                # vented


def test_a_command_has_one_owner(cfg):
    stand = ModelStand(cfg)
    stand.claim("valve/relief_active", "cyclogram")
    stand.claim("valve/relief_active", "cyclogram")   # the same owner again is fine
    with pytest.raises(DriverError, match="already owned"):
        stand.claim("valve/relief_active", "supervisor")
    with pytest.raises(DriverError, match="not a command"):
        stand.claim("em/speed", "cyclogram")
