"""The fault campaign on the stepped clock (``rig faults --json``): every fault switch at every moment.

Reaction times are stepped-clock ticks (deterministic), derived from the stated constants: the signal
age limit (0.1 s; Modbus-served signals 1 s, refreshed every 50 ms), the stand's heartbeat watchdog
(50 ms) and status report (every 100 ms), the e-stop input (Modbus, 50 ms), the pressure row's
persistence (10 ticks), the plausibility row's persistence (300 ticks).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.fault_campaign import FAULTS, MOMENTS

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def campaign():
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", "faults", "--json"], cwd=ROOT, capture_output=True,
                         text=True, env=env, timeout=1800)
    return res


def test_the_branched_runs_give_the_cases_of_runs_from_the_start(campaign):
    """One run per moment forked into its faults (the default) against one run per case, for two faults."""
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    ref = subprocess.run([sys.executable, "-m", "rig.cli", "faults", "--json", "--only", "e-stop,frozen kes1/speed",
                          "--one-run-per-case"], cwd=ROOT, capture_output=True, text=True, env=env, timeout=1800)
    assert ref.returncode == 0, ref.stdout[-3000:] + ref.stderr[-3000:]
    ref_cases = _cases(ref)
    assert len(ref_cases) == 2 * len(MOMENTS)
    branched = _cases(campaign)
    assert {k: branched[k] for k in ref_cases} == ref_cases


def _cases(res):
    return {(c["fault"], c["moment"]): c for c in json.loads(res.stdout)["cases"]}


def test_every_case_is_ok_and_the_exit_code_says_so(campaign):
    assert campaign.returncode == 0, campaign.stdout[-3000:] + campaign.stderr[-3000:]
    doc = json.loads(campaign.stdout)
    assert list(doc) == ["cases"]
    assert len(doc["cases"]) == len(FAULTS) * len(MOMENTS)
    keys = ["fault", "moment", "expected", "reaction", "ticks_to_reaction", "max_overshoot_fraction", "ok"]
    for c in doc["cases"]:
        assert list(c) == keys
        assert c["ok"] is True, c
        assert 0.0 <= c["max_overshoot_fraction"] <= 0.05


def test_reaction_times_follow_the_stated_constants(campaign):
    cases = _cases(campaign)
    for (fault, moment), c in cases.items():
        t = c["ticks_to_reaction"]
        if c["reaction"] == "none":
            assert t is None
            continue
        if fault in ("can_drop 100 %", "emulator killed"):
            assert 95 <= t <= 101, c                      # the 0.1 s age limit
        elif fault.startswith("modbus"):
            assert 945 <= t <= 1001, c                    # 1 s after the last refresh (<= 50 ms earlier)
        elif fault == "heartbeat loss":
            assert 50 <= t <= 151, c                      # watchdog 50 ms + the next status report
        elif fault == "e-stop":
            assert t <= 101, c                            # the stand's own trip, or the Modbus input
        elif fault in ("overpressure", "overspeed"):
            assert t <= 11, c                             # 10 ticks' persistence, or the stand's report
        elif fault.startswith("biased") and moment.endswith(("+10 s", "+2 s", "+1 s")) and t < 1000:
            assert 300 <= t <= 330, c                     # 0.3 s persistence after the filter settles


def test_faults_that_must_not_trip_do_not(campaign):
    cases = _cases(campaign)
    for (fault, _moment), c in cases.items():
        if fault in ("can_drop 1 %", "can_drop 10 %", "latency hst/pressure 50 ms"):
            assert c["reaction"] == "none", c


def test_a_bad_only_argument_is_refused():
    res = subprocess.run([sys.executable, "-m", "rig.cli", "faults", "--only", "nope"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--only" in res.stderr and "nope" in res.stderr
