"""``run_cyclogram`` on the wall clock with skipped deadlines keeps to wall time (rig/run.py).

The loop runs against the in-process model stand (``drivers/model_stand.py``, as ``rig run --fast`` builds
it) on a wall clock whose host is simulated: every clock reading costs 1 µs, a sleep takes exactly the time
asked, and the host stalls for chosen times inside the work of chosen ticks (named by their deadline index
k, time k ms).  A stall of S + 0.5 ms in tick k makes its ``done()`` find deadline k+1 late by
S - 0.5 ms (+ µs): ``floor(S/ms - 0.5) + 1 = S/ms`` deadlines are skipped and the next tick is
k + 1 + S/ms.  Nothing depends on the machine's timing; the numbers below follow from the cyclogram:

    hold 2 s                                    0 .. 2 s    stalls 100 ms at k = 500, 1000, 1500
    ramp relief 30 -> 50 bar over 1 s           2 .. 3 s    stall 200 ms at k = 2400
    hold until oil/temperature > 250 K for 0.5 s   3 .. 3.5 s  stall 150 ms at k = 3100 (the oil is at 313 K)

650 deadlines are skipped, 3500 - 650 = 2850 ticks run; counting ticks (the old clock) the steps would
have ended at 2.3, 3.5 and 4.15 s.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import realtime.wall_clock as wall_clock
from drivers.model_stand import ModelStand
from drivers.signals import A7V_ZM44_KES_SIGNALS
from realtime.wall_clock import OverrunPolicy, WallClock
from rig.cyclogram import load_cyclogram
from rig.mcap_log import read_log
from rig.run import run_cyclogram
from rig.simulate import load_stand, provenance

ROOT = Path(__file__).resolve().parents[3]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
CYCLOGRAM = """\
cyclogram: wall_skips
stand: a7v_zm44_kes
initial: {em/enable: 0, valve/relief_active: 0, valve/relief_setpoint: 30 bar}
steps:
  - "Hold for 2 s"
  - "Ramp valve/relief_setpoint to 50 bar over 1 s"
  - "Hold until oil/temperature > 250 K for 0.5 s timeout 5 s"
"""
STALLS_S = {500: 0.1005, 1000: 0.1005, 1500: 0.1005, 2400: 0.2005, 3100: 0.1505}
BAR = 1e5


class FakeHost:
    def __init__(self):
        self.ns = 10**12

    def perf_counter_ns(self) -> int:
        self.ns += 1000
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += int(s * 1e9)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("wall_skips")
    (d / "wall_skips.yaml").write_text(CYCLOGRAM)
    cyc = load_cyclogram(d / "wall_skips.yaml", A7V_ZM44_KES_SIGNALS)
    host, done = FakeHost(), WallClock.done

    def stalled_done(self):
        host.ns += int(STALLS_S.get(self.next_k, 0.0) * 1e9)
        done(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(wall_clock, "time", SimpleNamespace(perf_counter_ns=host.perf_counter_ns, sleep=host.sleep))
        mp.setattr(WallClock, "done", stalled_done)
        with ModelStand(load_stand(STAND)) as stand:
            res = run_cyclogram(stand, cyc, d / "run.mcap", clock="wall", overrun=OverrunPolicy("skip"),
                                realtime_tuning=False, log_precision="float64",
                                metadata={"provenance": provenance({"stand_config": STAND})})
    return res, read_log(d / "run.mcap")


def test_steps_end_on_deadline_time_whatever_was_skipped(run):
    res, _ = run
    assert res.ok and res.skipped_ticks == 650 and res.ticks == 2850
    ends = [(s["t_start"], s["t_end"], s["end"]) for s in res.steps_done]
    assert ends == [(0.0, pytest.approx(2.0, abs=1e-9), "duration"),
                    (pytest.approx(2.0, abs=1e-9), pytest.approx(3.0, abs=1e-9), "duration"),
                    (pytest.approx(3.0, abs=1e-9), pytest.approx(3.5, abs=1e-9), "condition")]
    assert res.sim_time_s == pytest.approx(3.5, abs=1e-9)


def test_the_log_has_the_skipped_deadlines_as_gaps_in_t(run):
    _, log = run
    t = log.channels["/measurements"].t
    gaps = np.flatnonzero(np.diff(t) > 1.5e-3)
    assert len(t) == 2850
    assert t[gaps] == pytest.approx([0.5, 1.0, 1.5, 2.4, 3.1], abs=1e-9)             # the stalled ticks
    assert np.diff(t)[gaps] == pytest.approx([0.101, 0.101, 0.101, 0.201, 0.151], abs=1e-9)
    assert np.delete(np.diff(t), gaps) == pytest.approx(1e-3, abs=1e-9)
    # timing/wall_s: the tick's start on the host, deadline plus lateness (< 1 µs: one reading ends the spin)
    tm = log.channels["/timing"]
    assert np.all(np.abs(tm["timing/wall_s"] - t) < 2e-6)


def test_a_ramp_follows_deadline_time_and_reaches_its_target_at_its_end(run):
    _, log = run
    cmd = log.channels["/commands"]
    t, p = cmd.t, cmd["valve/relief_setpoint"]
    ramp = (t > 2.0 + 1e-9) & (t <= 3.0 + 1e-9)
    # 30 bar + 20 bar x (t - 2 s) / 1 s on every tick, across the 200 ms gap (2.400 -> 2.601 s) too
    assert p[ramp] == pytest.approx(30 * BAR + 20 * BAR * (t[ramp] - 2.0), abs=1e-3)
    assert p[np.searchsorted(t, 2.601 - 1e-9)] == pytest.approx(42.02 * BAR, abs=1e-3)
    assert p[np.searchsorted(t, 3.0 - 1e-9)] == 50 * BAR
    assert np.all(p[t > 3.0 + 1e-9] == 50 * BAR)


def test_a_wall_clock_log_with_gaps_replays_from_its_own_t(run, capsys):
    # the model stand read the plant time that passed (elapsed dt), so driven open loop by the log's
    # /commands with the plant periods from t's gaps it is the run again, bit for bit
    from rig.replay import replay
    _, log = run
    r = replay(str(log.path))
    assert r["kind"] == "wall" and r["same"] and r["bit_exact"], r
    assert "650 extra plant ticks" in r["notes"][0]
