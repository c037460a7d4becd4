"""``rig replay LOG``: a log's cyclogram run again on the current models and compared with the log.

Logs of ``rig simulate`` (stand and bus) and ``rig run --fast`` replay bit-exact; a stand
config edited after the log makes it a within-tolerance comparison (a tiny change: the same,
exit 0; a large one: the first diverging signal and time, exit 1); a missing input file is
bad input (exit 2).  A wall-clock log is replayed open loop from its own /commands: here one
written from a ``rig run --fast`` log relabelled as wall clock, whose model stand the open-loop
replay reproduces exactly.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_log import LogWriter, read_log
from rig.replay import add_replay_parser, run_replay_command

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
SMOKE = "config/cyclograms/stand_smoke.yaml"            # relative, as a user types it (resolved from the checkout)
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
FRICTION = "  coulomb_friction_Nm: 0.5\n"               # the EM shaft's drag (the first such line: em:)


def rig(*args):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                         text=True, env=env, timeout=600)
    assert res.returncode == 0, f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


def with_friction(value: str) -> str:
    text = STAND.read_text()
    assert FRICTION in text
    return text.replace(FRICTION, f"  coulomb_friction_Nm: {value}\n", 1)


def replay(capsys, log, *extra, as_json=True):
    """run_replay_command in process, parsed like the CLI; (exit code, report dict or text, stderr)."""
    p = argparse.ArgumentParser()
    add_replay_parser(p.add_subparsers())
    capsys.readouterr()
    code = run_replay_command(p.parse_args(["replay", str(log), *(["--json"] if as_json else []), *map(str, extra)]))
    out = capsys.readouterr()
    return code, (json.loads(out.out) if as_json and out.out else out.out), out.err


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    for name in ("sim", "changed"):
        shutil.copy(STAND, d / f"stand_{name}.yaml")
    rig("simulate", SMOKE, "--stand-config", d / "stand_sim.yaml", "--out", d / "sim.mcap", "--quiet")
    rig("simulate", SMOKE, "--stand-config", d / "stand_changed.yaml", "--out", d / "changed.mcap", "--quiet")
    rig("run", SMOKE, "--fast", "--out", d / "fast.mcap")
    return d


def test_a_simulate_log_replays_bit_exact(logs, capsys):
    code, r, _ = replay(capsys, logs / "sim.mcap")
    assert code == 0, r
    assert r["kind"] == "simulate" and r["bit_exact"] and r["mode"] == "bit-exact" and r["same"]
    assert r["first_divergence"] is None and r["rows"]["logged"] == r["rows"]["replayed"] > 4000
    assert {i["key"]: i["changed"] for i in r["inputs"]} == {"stand_config": False, "cyclogram": False}
    assert Path(next(i["path"] for i in r["inputs"] if i["key"] == "cyclogram")) == ROOT / SMOKE


def test_a_run_fast_log_replays_bit_exact_and_the_replayed_log_can_be_kept(logs, capsys, tmp_path):
    code, text, _ = replay(capsys, logs / "fast.mcap", "--out", tmp_path / "again.mcap", as_json=False)
    assert code == 0, text
    assert "rig run --fast" in text and "SAME: bit-exact" in text
    a, b = read_log(logs / "fast.mcap"), read_log(tmp_path / "again.mcap")
    assert np.array_equal(a.channels["/measurements"].values, b.channels["/measurements"].values)
    assert b.metadata["run"]["stand"].startswith("model")


def test_a_tiny_change_of_the_stand_config_is_the_same_within_tolerance(logs, capsys):
    stand = logs / "stand_changed.yaml"
    stand.write_text(with_friction("0.5000001"))
    code, r, _ = replay(capsys, logs / "changed.mcap")
    assert code == 0, r
    assert "stand_config" in r["inputs_changed"]
    assert not r["bit_exact"] and r["mode"] == "tolerance" and r["same"]
    # not bit-exact, but within 0.1 %: the friction's own work differs first (by 2e-7); the speeds' change
    # (~1e-8 at first) hides below the float32 rounding of the stored measurements for a while
    assert r["first_difference"]["signal"] == "energy/dissipated/friction"
    strict = logs / "strict.yaml"                                   # a tolerance file: no tolerance at all
    strict.write_text("rtol: 0\natol_fs: 0\nsignals:\n  'energy/*': {ignore: true}\nignore: [model/*]\n")
    code, r, _ = replay(capsys, logs / "changed.mcap", "--tolerance-file", strict)
    assert code == 1 and r["first_divergence"]["topic"] == "/measurements", r
    assert r["tolerance"]["rtol"] == 0 and r["tolerance"]["source"] == str(strict)
    assert 10 < r["signals_compared"] < 42 and not any(d["signal"].startswith("energy/") for d in r["diverged"])


def test_a_large_change_names_the_first_diverging_signal_and_time(logs, capsys):
    stand = logs / "stand_changed.yaml"
    stand.write_text(with_friction("5.0"))
    code, r, _ = replay(capsys, logs / "changed.mcap")
    assert code == 1, r
    d = r["first_divergence"]
    assert r["mode"] == "tolerance" and not r["same"] and "stand_config" in r["inputs_changed"]
    assert d["signal"] == "em/speed" and 0 < d["t"] < 1.0          # the EM spins up against the drag
    assert abs(d["replayed"] - d["logged"]) > d["tolerance"]
    assert all(x["t"] >= d["t"] for x in r["diverged"])
    code, text, _ = replay(capsys, logs / "changed.mcap", as_json=False)
    assert code == 1 and "stand_config" in text and "CHANGED" in text
    assert "DIVERGED" in text and f"first em/speed at t = {d['t']:.4f} s" in text


def test_a_bad_tolerance_file_is_bad_input(logs, capsys):
    bad = logs / "bad_tol.yaml"
    bad.write_text("rtol: 0.01\nsignals:\n  em/speed: {lag: 3}\n")
    code, _, err = replay(capsys, logs / "sim.mcap", "--tolerance-file", bad)
    assert code == 2 and f"{bad}:3: signals.em/speed.lag: unknown key" in err
    bad.write_text("rtol: -1\n")
    code, _, err = replay(capsys, logs / "sim.mcap", "--tolerance-file", bad)
    assert code == 2 and "rtol: expected a number >= 0" in err


def test_a_missing_cyclogram_is_bad_input(tmp_path, capsys):
    cyc = tmp_path / "smoke.yaml"
    shutil.copy(ROOT / SMOKE, cyc)
    rig("run", cyc, "--fast", "--stand-config", STAND, "--out", tmp_path / "run.mcap")
    cyc.unlink()
    code, _, err = replay(capsys, tmp_path / "run.mcap")
    assert code == 2 and str(cyc) in err and "cyclogram" in err and "missing" in err
    code, _, err = replay(capsys, tmp_path / "no_such.mcap")
    assert code == 2 and "no such log file" in err


def test_a_bus_scenario_log_replays_bit_exact(tmp_path, capsys):
    rig("simulate", "config/cyclograms/bus_launch.yaml", "--out", tmp_path / "bus.mcap", "--quiet")
    code, r, _ = replay(capsys, tmp_path / "bus.mcap")
    assert code == 0, r
    assert r["kind"] == "bus" and r["bit_exact"] and r["signals_compared"] > 50
    assert {i["key"] for i in r["inputs"]} >= {"scenario", "vehicle_config"}


def _as_wall_clock(src: Path, dst: Path, edit=None) -> None:
    """Copy a log, its run record saying clock "wall" (and ``edit(topic, t, values)`` applied)."""
    log = read_log(src)
    with LogWriter(dst) as w:
        for name, md in log.metadata.items():
            w.add_metadata(name, {**md, "clock": "wall"} if name == "run" else md)
        for topic, ch in log.channels.items():
            w.add_channel(topic, [(s, ch.units.get(s, "")) for s in ch.signals], precision=ch.precision)
            values = ch.values.copy()
            if topic == "/timing":
                values[:] = 0.0               # every tick on time (a stepped run's work times are not a wall clock's)
            if edit is not None:
                edit(topic, ch, values)
            w.write_block(topic, ch.t, values)


def test_a_wall_clock_log_is_replayed_open_loop_from_its_own_commands(logs, tmp_path, capsys):
    _as_wall_clock(logs / "fast.mcap", tmp_path / "wall.mcap")
    code, r, _ = replay(capsys, tmp_path / "wall.mcap")
    assert code == 0, r
    assert r["kind"] == "wall" and r["mode"] == "tolerance" and r["same"]
    assert r["bit_exact"]                     # the model stand, driven open loop, is the closed-loop run again
    assert r["signals_compared"] == 10 and r["tolerance"]["lag_ticks"] == 20
    assert "0 extra plant ticks" in r["notes"][0]

    def stall_at_2s(topic, ch, values):       # one tick 5.5 ms late: 5 deadlines skipped, the stand ran on
        if topic == "/timing":
            values[np.searchsorted(ch.t, 2.0), ch.signals.index("timing/lateness_us")] = 5500.0

    _as_wall_clock(logs / "fast.mcap", tmp_path / "wall_stall.mcap", stall_at_2s)
    code, r, _ = replay(capsys, tmp_path / "wall_stall.mcap")
    assert code == 0 and not r["bit_exact"] and r["same"], r
    assert "5 extra plant ticks" in r["notes"][0]          # from then on the stand is 5 ticks ahead of the log

    def em_off_at_2s(topic, ch, values):      # the stand was told to switch the EM off at 2 s
        if topic == "/commands":
            values[ch.t >= 2.0, ch.signals.index("em/enable")] = 0.0

    _as_wall_clock(logs / "fast.mcap", tmp_path / "wall_off.mcap", em_off_at_2s)
    code, r, _ = replay(capsys, tmp_path / "wall_off.mcap")
    assert code == 1, r
    assert 2.0 < r["first_divergence"]["t"] < 3.0 and r["first_divergence"]["topic"] == "/measurements"
