"""The compiled loop (rig/run_compiled.py) against the Python tick, on the emulated stand over the wire.

``rig run --tick compiled`` (the default) and ``--tick python`` run the same cyclogram against the
emulator process.  The wall clock and the host make two runs differ tick by tick, so what must agree
is what the cyclogram and the DBC decide, derived here without the code under test:

* ``stand_smoke.yaml``: ``spin_up`` ends on its condition, ``charge`` lasts 3 s and ``vent`` 0.5 s of
  deadline time, to one tick; in ``charge`` every row commands ``valve/relief_active`` 1 and
  ``em/enable`` 1, in ``vent`` both 0 (the cyclogram's ``set`` targets);
* ``t`` lies on the 1 ms deadline grid and ``timing/wall_s - t`` (the lateness) is never negative;
* the heartbeat goes every 10 ms of run time (the DBC's cycle time), so the run's
  ``wire_heartbeats_sent`` is ``t_end / 10 ms`` to a few, and every tick sends the command frame:
  ``wire_can_frames_sent = ticks + heartbeats`` (+ the few frames of the safe state at the end);
* the A7V torque sensor biased 300 N·m high (``--fault bias=a7v/torque:300``): both runs stop safe on
  the supervisor's EM power row, which reaches warn, derate and safe stop in this order.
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
SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
TICK_S, HB_S = 1e-3, 0.010


def _rig(*args, check=True):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         env=env, timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def _run_end(log) -> dict:
    return next(e for e in log.events if e["kind"] == "run_end")["values"]


def _steps(log) -> dict[str, tuple[float, float, str]]:
    starts = {e["message"]: e["t"] for e in log.events if e["kind"] == "step_start"}
    out = {}
    for e in log.events:
        if e["kind"] == "step_end":
            name, how = e["message"].split(": ")
            out[name] = (starts[name], e["t"], how)
    return out


@pytest.mark.parametrize("tick", ["compiled", "python"])
def test_both_ticks_run_the_smoke_cyclogram_as_the_cyclogram_says(tmp_path, tick):
    out = tmp_path / f"{tick}.mcap"
    _rig("run", str(SMOKE), "--stand", "emulated", "--stand-config", str(STAND), "--out", str(out), "--quiet",
         "--tick", tick)
    log = read_log(out)
    assert log.metadata["run"]["tick"].startswith(tick)
    steps = _steps(log)
    assert [steps[n][2] for n in ("spin_up", "charge", "vent")] == ["condition", "duration", "duration"]
    assert abs(steps["charge"][1] - steps["charge"][0] - 3.0) <= TICK_S + 1e-9
    assert abs(steps["vent"][1] - steps["vent"][0] - 0.5) <= TICK_S + 1e-9
    t, relief, _ = log.signal("valve/relief_active")
    _, enable, _ = log.signal("em/enable")
    charge = (t > steps["charge"][0] + TICK_S / 2) & (t <= steps["charge"][1] + 1e-9)
    vent = (t > steps["vent"][0] + TICK_S / 2) & (t <= steps["vent"][1] + 1e-9)
    assert charge.sum() > 1000 and vent.sum() > 100
    assert np.all(relief[charge] == 1.0) and np.all(enable[charge] == 1.0)
    assert np.all(relief[vent] == 0.0) and np.all(enable[vent] == 0.0)
    k = t / TICK_S
    assert np.all(np.abs(k - np.round(k)) < 1e-6) and np.all(np.diff(np.round(k)) >= 1)
    tw, wall, _ = log.signal("timing/wall_s")
    assert np.all(wall - tw >= -1e-6)
    end = _run_end(log)
    t_end = float(t[-1])
    assert abs(end["wire_heartbeats_sent"] - t_end / HB_S) <= 3
    ticks = len(t)                                            # (then the safe state's frames at the end)
    assert 0 <= end["wire_can_frames_sent"] - (ticks + end["wire_heartbeats_sent"]) <= 4


#: the A7V torque sensor reading 300 N·m high: the supervisor's EM power (|torque| x the EM speed through
#: the belt) passes its warn, derate and safe stop levels in turn while the EM runs up (the emulator
#: itself judges pressure and speeds, not this power: the trip is the supervisor's)
BIAS = "bias=a7v/torque:300"
P_ROW = "EM power"


def _trip_run(tmp_path, tick: str) -> list[dict]:
    out = tmp_path / f"bias_{tick}.mcap"
    res = _rig("run", str(SMOKE), "--stand", "emulated", "--fault", BIAS, "--out", str(out), "--safe-wait", "1",
               "--tick", tick, "--quiet", check=False)
    assert res.returncode == 1, res.stdout + res.stderr
    _rig("reset", "--ack", "test: both ticks stop safe on the biased torque sensor")
    return json.loads(_rig("review", str(out), "--json").stdout)["events"]


def _levels_reached(events: list[dict], row: str) -> list[str]:
    reached = []
    for e in events:
        if e["kind"] == "supervisor" and e["message"].startswith(row):
            new = e["message"].rsplit("-> ", 1)[1]
            if new not in reached:
                reached.append(new)
    return reached


def test_both_ticks_stop_safe_on_a_biased_torque_sensor_through_the_same_levels(tmp_path):
    for tick in ("compiled", "python"):
        events = _trip_run(tmp_path, tick)
        kinds = [e["kind"] for e in events]
        assert "trip" in kinds and kinds.index("trip") < kinds.index("safe_stop"), (tick, kinds)
        trip = next(e for e in events if e["kind"] == "trip")
        assert trip["message"].startswith(P_ROW), (tick, trip)
        before = [e for e in events if e["t"] <= trip["t"]]
        assert _levels_reached(before, P_ROW) == ["warn", "derate", "safe stop"], (tick, before)
