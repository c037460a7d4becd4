"""`rig scale`: the equivalence table, bad references, and a stand cyclogram generated from a bus scenario
that the stand model then runs to the end."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rig.mcap_log import read_log

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"


def _rig(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)


def test_scale_json_has_the_factors():
    r = _rig("scale", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert {"lambda_A", "lambda_B", "p_eq_A_Pa", "p_eq_B_Pa", "em_power_eq_W", "kes2_inertia_eq_kgm2"} <= set(d)
    assert d["lambda_A"] > 0 and d["lambda_B"] > 0


def test_a_deceleration_beyond_full_d_stroke_is_bad_input():
    r = _rig("scale", "--a-ref", "3")
    assert r.returncode == 2
    assert "--a-ref" in r.stderr and "full stroke" in r.stderr and "Traceback" not in r.stderr


def test_generated_stand_cyclogram_runs_on_the_stand_model(tmp_path):
    out = tmp_path / "stand_from_bus.yaml"
    r = _rig("scale", "--bus-scenario", str(ROOT / "config" / "cyclograms" / "bus_fig4_single_cycle.yaml"),
             "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    names = [s["name"] for s in doc["steps"]]
    # the Fig. 4 cycle is I II IV III I: two regimes A around one regime B; II and IV have no stand regime
    assert [n for n in names if n.startswith("regime")] == ["regime_a_1", "regime_b_1", "regime_a_2"]
    assert "Skipped (no stand regime): II" in out.read_text()
    d = json.loads(_rig("scale", "--json").stdout)
    a1 = next(s for s in doc["steps"] if s["name"] == "regime_a_1")
    assert float(a1["duration"].split()[0]) == __import__("pytest").approx(20.0 * d["lambda_A"], abs=2e-3)
    log = tmp_path / "run.mcap"
    r = _rig("simulate", str(out), "--stand-config", str(STAND), "--out", str(log), "--quiet")
    assert r.returncode == 0, r.stdout + r.stderr
    lg = read_log(log)
    kes1 = lg.channels["/measurements"]["kes1/speed"]
    assert kes1.max() > 100.0                       # regime A charged KES1 ...
    ends = [e for e in lg.events if e["kind"] == "step_end" and e["message"].startswith("regime_b_1")]
    assert ends, "regime B ran"
