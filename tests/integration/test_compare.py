"""``rig compare`` on real logs of ``rig run --fast``: a run against itself and against a changed relief setting.

``rig compare`` is not wired into the CLI yet: the runs go through ``python -m rig.cli run``, the comparison
through :func:`rig.compare.main` in this process.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.compare import main as compare_main
from rig.kpis import kpis
from rig.mcap_log import read_log
from rig.review import review_summary

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"


def _run(cyclogram: Path, out: Path) -> Path:
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--fast", str(cyclogram), "--stand-config",
                          str(STAND), "--out", str(out)], cwd=ROOT, capture_output=True, text=True, env=env,
                         timeout=600)
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("compare")
    text = SMOKE.read_text()
    assert "valve/relief_setpoint: 30 bar" in text
    changed = d / "stand_smoke_35bar.yaml"
    changed.write_text(text.replace("valve/relief_setpoint: 30 bar", "valve/relief_setpoint: 35 bar"))
    return _run(SMOKE, d / "base.mcap"), _run(SMOKE, d / "again.mcap"), _run(changed, d / "relief35.mcap")


def test_kes1_energy_of_regime_a_from_its_logged_speeds(logs):
    base = read_log(logs[0])
    charge = next(p for p in review_summary(base)["phases"] if p["name"] == "charge")
    w0, w1 = charge["signals"]["kes1/speed"]["initial"], charge["signals"]["kes1/speed"]["final"]
    k = kpis(base)
    # J_KES1^Sigma = 1.205 kg m^2 (config/stands/a7v_zm44_kes.yaml, the stand file the log names)
    assert k["regime_a/kes1_energy_gained_J"] == pytest.approx(0.5 * 1.205 * (w1 ** 2 - w0 ** 2), rel=1e-9)
    assert k["regime_a/duration_s"] == pytest.approx(3.0, abs=1e-6)
    assert k["kes1/speed_final_rad_s"] == pytest.approx(read_log(logs[0]).signal("kes1/speed")[1][-1])
    assert 29e5 < k["regime_a/pressure_mean_Pa"] < 32e5           # the 30 bar relief setting
    assert "regime_b/duration_s" not in k and k["events/trips_count"] == 0


def test_a_run_against_itself_and_a_repeat_has_no_deviation(logs, capsys):
    base, again, _ = map(str, logs)
    assert compare_main([base, again, "--baseline", base, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["deviations"] == [] and len(res["runs"]) == 3 and res["runs"][0]["baseline"]
    assert res["runs"][0]["inertia"]["source"].startswith("log's stand config")
    assert res["kpis"]["duration_s"][0] == res["kpis"]["duration_s"][2]       # the stepped clock: deterministic


def test_a_changed_relief_setting_deviates_and_exits_1(logs, capsys, tmp_path):
    base, _, changed = map(str, logs)
    png = tmp_path / "overlay.png"
    assert compare_main([changed, "--baseline", base, "--plot", str(png)]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("regime_a/pressure_mean_Pa"))
    assert "!+" in row and "%" in row, row
    assert "relief35: regime_a/pressure_mean_Pa" in out and "relief35: regime_a/kes1_energy_gained_J" in out
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert compare_main([changed, "--baseline", base, "--json"]) == 1
    devs = {d["kpi"]: d for d in json.loads(capsys.readouterr().out)["deviations"]}
    assert devs["regime_a/pressure_mean_Pa"]["relative"] == pytest.approx(5 / 30, abs=0.03)   # 35 vs 30 bar
    assert not any(k.startswith(("phase/", "timing/", "events/")) for k in devs)
