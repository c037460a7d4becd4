"""``rig run`` of a KES cyclogram over the wire to the KES emulator: a run, a trip, the braked safe stop, the latch.

The emulator (``rig emulate --stand-config config/stands/kes.yaml``, started
by ``rig run`` as a child process on loopback) runs against wall time and
this VM stalls for up to 200 ms: nothing here asserts a duration; the physics
is judged from the log.

Expected values from config/stands/kes.yaml by hand (J = 10.11 kg·m²):

* spin-up at 200 N·m for 20 s: dw/dt = 200 / 10.11 = 19.8 rad/s² up to the
  drive's power corner 75 kW / 200 N·m = 375 rad/s (at 18.96 s), then the
  drive's 75 kW (the losses, below 1 N·m, and the 5 ms torque lag change
  that by < 0.5 %);
* ``bearing_overheat=60000``: 60 kW more into the drive-end bearing
  (C = 6000 J/K) heats it by 10 K/s from 20 °C (the cooling, (T - 20 °C) / R C
  with R C = 600 s, takes < 1 % of that), so it passes the 100 °C trip
  about 8 s after the emulator started and the supervisor stops after its
  1 s persistence, by 9 s (the run starts up to a second or two
  later): during the spin-up, at about 150 rad/s (19.8 rad/s² from 0.5 s),
  three times the brake's corner speed 20 kW / 400 N·m = 50 rad/s; the safe
  stop then brakes at min(400 N·m, 20 kW / w): the brake power never exceeds
  its 20 kW rating (measured ``brake/power``; + 1 % for the sensor's noise and
  the 50 ms caliper lag against a falling speed), and the rotor reaches the
  safe speed (100 rpm).  (The rotor's 114 kJ at 150 rad/s take about 6 s to
  brake; 30 kW, which trips at about 17 s and 310 rad/s, took 25 s.)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_log import read_log

ROOT = Path(__file__).resolve().parents[2]
RIG = [sys.executable, "-m", "rig.cli"]
STAND = ROOT / "config" / "stands" / "kes.yaml"

CYCLOGRAM = """\
cyclogram: kes_wire_spin
stand: kes
initial: {drive/enable: 0, drive/torque_setpoint: 0, brake/torque_setpoint: 0, vacuum/pressure_setpoint: 100 Pa}
steps:
  - "Set drive/enable to 1 for 0.5 s"
  - name: spin_up
    text: "Set drive/torque_setpoint to 200 N·m for 20 s"
  - name: regenerate
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 20 rpm timeout 60 s"
  - "Set drive/torque_setpoint to 0 N·m, drive/enable to 0 for 0.5 s"
"""


def rig(*args, check=True):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1", CI="1")
    res = subprocess.run(RIG + [str(a) for a in args], cwd=ROOT, capture_output=True, text=True, env=env,
                         timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {' '.join(map(str, args))} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def _host_stalled(out: Path) -> bool:
    """The host stalled the rig: the supervisor saw a signal go stale (the emulator sends every 1 to 100 ms,
    so a measurement older than its limit means the receive side did not run) or the stand reported its
    heartbeat lost (the controller did not send for 50 ms).  This machine class stalls for up to 200 ms
    (FIELD_NOTES.md); the supervisor is right to react, and the test runs again."""
    log = read_log(out)
    return any(e["kind"] in ("supervisor", "trip") and (e["message"].startswith("signal age")
                                                        or e["message"].startswith("heartbeat lost"))
               for e in log.events)


def run_on_the_wire(*args, out: Path, note, attempts: int = 3):
    """``rig run ... --stand emulated``, again (at most ``attempts`` times, each ``note``d) when a host stall
    disturbed it."""
    for k in range(attempts):
        res = rig("run", *args, "--stand", "emulated", "--stand-config", STAND, "--out", out, check=False)
        if k + 1 < attempts and res.returncode in (0, 1) and out.exists() and _host_stalled(out):
            note(f"attempt {k + 1}: a signal went stale or the heartbeat was lost")
            rig("reset", "--stand-config", STAND, "--ack", "test: the host stalled the controller")
            continue
        return res
    return res


@pytest.fixture
def cyclogram(tmp_path):
    path = tmp_path / "kes_wire_spin.yaml"
    path.write_text(CYCLOGRAM)
    return path


def _rows(ch, t0, t1):
    return (ch.t >= t0) & (ch.t <= t1)


def test_a_kes_cyclogram_runs_over_the_wire(cyclogram, tmp_path, host_stall_retry):
    out = tmp_path / "wire.mcap"
    res = run_on_the_wire(cyclogram, out=out, note=host_stall_retry)
    assert res.returncode == 0, res.stdout + res.stderr
    log = read_log(out)
    m = log.channels["/measurements"]
    assert {"kes/speed", "kes/shaft_torque", "kes/housing_pressure", "kes/containment_closed",
            "stand/state"} <= set(m.signals)
    steps = {e["message"]: e["t"] for e in log.events if e["kind"] == "step_start"}
    t0 = steps["spin_up"]
    sel = _rows(m, t0 + 1.0, t0 + 7.0)                       # the torque is up, below the power corner
    slope = np.polyfit(m.t[sel], m["kes/speed"][sel], 1)[0]
    # 19.8 rad/s^2 on the controller's clock, which drifts against the emulator's when the host is loaded
    # (measured: +7.5 % beside a parallel test run): 15 %; the exact physics is tested on the stepped clock
    assert slope == pytest.approx(200 / 10.11, rel=0.15)
    # above the power corner (375 rad/s) the drive delivers its 75 kW: M w from the transducer and the encoder
    # (how far above the corner the rotor gets depends on when the step's end reaches the emulator: not judged)
    corner = (m["kes/speed"] > 380.0) & (m["kes/shaft_torque"] > 100.0)
    assert corner.sum() > 50
    assert np.median((m["kes/shaft_torque"] * m["kes/speed"])[corner]) == pytest.approx(75e3, rel=0.02)
    assert not [e for e in log.events if e["kind"] in ("trip", "supervisor")]
    s = json.loads(rig("review", out, "--json").stdout)
    assert s["completed"] and s["timing"]["clock"] == "wall"
    # replayed open loop on the model from the log's own commands: the same within the wall-clock tolerance
    r = json.loads(rig("replay", out, "--json").stdout)
    assert r["kind"] == "wall" and r["same"] and r["signals_compared"] == 4, r


@pytest.mark.offline
def test_a_stepped_kes_run_replays_bit_for_bit(cyclogram, tmp_path):
    out = tmp_path / "fast.mcap"
    rig("run", cyclogram, "--fast", "--stand-config", STAND, "--out", out)
    r = json.loads(rig("replay", out, "--json").stdout)
    assert r["kind"] == "kes" and r["bit_exact"] and r["same"], r


def test_a_bearing_overheating_trips_and_the_brake_stops_the_rotor_within_its_rating(cyclogram, tmp_path,
                                                                                    host_stall_retry):
    out = tmp_path / "trip.mcap"
    res = run_on_the_wire(cyclogram, "--fault", "bearing_overheat=60000", "--safe-wait", "120", out=out,
                          note=host_stall_retry)
    assert res.returncode == 1, res.stdout + res.stderr
    log = read_log(out)
    kinds = [e["kind"] for e in log.events]
    trip = next(e for e in log.events if e["kind"] == "trip")
    assert "bearing temperature DE" in trip["message"]
    assert 4.0 < trip["t"] < 9.0                                 # 8 s + 1 s after the emulator's start, by hand
    policy = [e for e in log.events if e["kind"] == "safe_stop_policy"]
    assert policy and "braking within 20 kW" in policy[0]["message"]
    assert "safe" in kinds[kinds.index("safe_stop"):]
    m, c = log.channels["/measurements"], log.channels["/commands"]
    after = m.t > trip["t"]
    assert m["kes/speed"][after][0] > 2 * 20e3 / 400.0           # the stop starts above twice the brake's corner
    assert np.nanmax(m["brake/power"][after]) <= 20e3 * 1.01
    assert np.nanmax(m["brake/torque"][after]) > 100.0           # it did brake
    assert np.all(c["drive/torque_setpoint"][c.t > trip["t"] + 0.01] == 0.0)
    end = next(e for e in log.events if e["kind"] == "safe")
    assert max(abs(v) for v in end["values"].values()) < 100 * np.pi / 30
    # the stand is latched until an operator acknowledges it
    again = rig("run", cyclogram, "--stand", "emulated", "--stand-config", STAND, "--out", tmp_path / "again.mcap",
                check=False)
    assert again.returncode == 3 and "latched" in (again.stdout + again.stderr)
    rig("reset", "--stand-config", STAND, "--ack", "bearing checked, grease renewed")
