"""``rig review LOG --report DIR``: the HTML report, checked the way a person would look at it.

The report is rendered by headless Chromium (Debian's package; .ci/run installs it): every plot must be
decoded at its stated pixel size and laid out at that width (plus its 1 px border); the page must not
reference anything outside itself.  The theory re-run of a --fast log must equal the measurement bit for
bit (the same model, the same commands, one tick later: the loop reads, then writes).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_reader import read_log
from rig.report_theory import rerun_stand_models

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"


def rig(*args):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         env=env, timeout=600)
    assert res.returncode == 0, f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("RIG_REQUIRE_CHROMIUM"):
            pytest.fail("chromium is required here (RIG_REQUIRE_CHROMIUM) but not installed")
        pytest.skip("chromium not installed (Debian: apt-get install chromium)")
    return exe


@pytest.fixture(scope="module")
def fast_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    log = d / "smoke.mcap"
    rig("run", str(SMOKE), "--fast", "--out", str(log))
    return log


def test_the_theory_rerun_of_a_fast_log_is_the_measurement(fast_log):
    log = read_log(fast_log)
    th = rerun_stand_models(log)
    m = log.channels["/measurements"]
    for sig in ("em/speed", "kes1/speed", "hst/pressure", "a7v/displacement"):
        assert np.array_equal(m[sig], th.full[sig][:len(m)]), sig


def test_the_report_is_self_contained_and_renders_its_plots(fast_log, tmp_path):
    out = tmp_path / "rep"
    rig("review", str(fast_log), "--report", str(out))
    page = (out / "index.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads(rig("review", str(fast_log), "--json").stdout) | {"log": summary["log"]}
    for h in ("Run and provenance", "Phases and events", "Signals", "Theory beside measurement", "Energy flow",
              "KPIs", "Timing"):
        assert f"<h2>{h}</h2>" in page, h
    assert not re.search(r'(src|href)="(?!data:)', page)          # nothing outside the file
    declared = re.findall(r'<img class="plot" alt="([^"]+)" width="(\d+)" height="(\d+)"', page)
    assert len(declared) >= 4                  # timeline, signals, theory, energy (+ lateness on the wall clock)
    dom = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          "--dump-dom", (out / "index.html").as_uri()], capture_output=True, text=True, timeout=120)
    rendered = re.findall(r'data-rendered="(\d+)x(\d+)/(\d+)"', dom.stdout)
    assert len(rendered) == len(declared), dom.stderr[-2000:]
    for (alt, w, h), (nw, nh, lw) in zip(declared, rendered):
        assert (nw, nh) == (w, h), alt                             # decoded at its stated size
        assert abs(int(lw) - int(w)) <= 2 and int(w) >= 600, alt    # laid out at that width
    shot = tmp_path / "first_page.png"
    subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--window-size=1100,1400",
                    f"--screenshot={shot}", (out / "index.html").as_uri()], capture_output=True, timeout=120)
    assert shot.stat().st_size > 20_000


def test_a_bus_log_and_a_bus_in_the_loop_log_get_their_reports(tmp_path):
    bus = tmp_path / "bus.mcap"
    rig("simulate", str(ROOT / "config" / "cyclograms" / "bus_launch.yaml"), "--out", str(bus), "--quiet")
    rig("review", str(bus), "--report", str(tmp_path / "bus"))
    page = (tmp_path / "bus" / "index.html").read_text()
    assert "vehicle" in page and page.count('<img class="plot"') >= 2
    hil = tmp_path / "hil.mcap"
    rig("run", str(ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml"), "--fast", "--out", str(hil))
    rig("review", str(hil), "--report", str(tmp_path / "hil"))
    page = (tmp_path / "hil" / "index.html").read_text()
    assert "Bus in the loop: prediction" in page and "energy recovered" in page
