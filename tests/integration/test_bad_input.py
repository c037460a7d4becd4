"""Realistic mistakes in stand configs and cyclograms: exit code 2, file:line: field, nothing started.

Each case edits one line of the shipped file; the expected line number is
found in the edited text itself, not asked of the loader.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
CYCLOGRAM = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"


def simulate(cyclogram: Path, stand: Path, out: Path):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    return subprocess.run([sys.executable, "-m", "rig.cli", "simulate", str(cyclogram), "--stand-config",
                           str(stand), "--out", str(out), "--quiet"], cwd=ROOT, capture_output=True,
                          text=True, env=env, timeout=300)


def edit(src: Path, dst: Path, old: str, new: str | None) -> int:
    """Replace the line containing ``old`` (or delete it); return its 1-based line number."""
    lines = src.read_text().splitlines()
    idx = next(i for i, line in enumerate(lines) if old in line)
    if new is None:
        del lines[idx]
    else:
        lines[idx] = lines[idx].replace(old, new)
    dst.write_text("\n".join(lines) + "\n")
    return idx + 1


def line_of(path: Path, text: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if text in line)


STAND_CASES = [
    # (id, old text, new text (None: delete), expected field, line: "edited" or a text to find)
    ("typo_in_key", "displacement_max_cm3: 29.0", "displacment_max_cm3: 29.0", "a7v.displacment_max_cm3", "edited"),
    ("negative_displacement", "displacement_max_cm3: 29.0", "displacement_max_cm3: -29.0",
     "a7v.displacement_max_cm3", "edited"),
    ("word_for_number", "shaft_inertia_kgm2: 0.145", "shaft_inertia_kgm2: heavy", "em.shaft_inertia_kgm2", "edited"),
    ("unit_in_value", "setpoint_max_bar: 100 ", "setpoint_max_bar: 100 bar ", "relief_valve.setpoint_max_bar",
     "edited"),
    ("missing_field", "bulk_modulus_Pa: 1.4e9", None, "fluid.bulk_modulus_Pa", "fluid:"),
    ("efficiency_above_one", "volumetric_efficiency: 0.96", "volumetric_efficiency: 1.2",
     "a7v.volumetric_efficiency", "edited"),
    ("null_below_spring_contact", "null_position_mm: 1.4676", "null_position_mm: 0.5",
     "control_valve.null_position_mm", "edited"),
]


@pytest.mark.parametrize("case", STAND_CASES, ids=[c[0] for c in STAND_CASES])
def test_bad_stand_config_names_file_line_and_field(tmp_path, case):
    _id, old, new, field, where = case
    bad = tmp_path / "stand.yaml"
    line = edit(STAND, bad, old, new)
    if where != "edited":
        line = line_of(bad, where)
    out = tmp_path / "run.mcap"
    res = simulate(CYCLOGRAM, bad, out)
    assert res.returncode == 2, res.stderr
    assert f"{bad}:{line}:" in res.stderr and field in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert not out.exists()           # nothing half-started


CYCLOGRAM_CASES = [
    ("unknown_signal", 'until: "em/speed < 0.5 rad/s"', 'until: "em/sped < 0.5 rad/s"', "steps[2].until", "em/speed"),
    ("pressure_in_rpm", "valve/relief_setpoint: 50 bar", "valve/relief_setpoint: 50 rpm", "initial", "bar"),
    ("until_without_timeout", "    timeout: 120 s\n", None, "steps[2]", "timeout"),
    ("python_in_condition", 'until: "em/speed < 0.5 rad/s"', "until: \"__import__('os').system('true')\"",
     "steps[2].until", ""),
    ("target_is_a_measurement", "targets: {em/enable: 1}", "targets: {em/speed: 1}", "steps[0].targets", "command"),
]


@pytest.mark.parametrize("case", CYCLOGRAM_CASES, ids=[c[0] for c in CYCLOGRAM_CASES])
def test_bad_cyclogram_names_file_line_and_field(tmp_path, case):
    _id, old, new, field, hint = case
    bad = tmp_path / "cyc.yaml"
    if new is None and old.endswith("\n"):
        # delete the first occurrence after the kes2_spin_down step
        text = CYCLOGRAM.read_text()
        at = text.index("name: kes2_spin_down")
        cut = text.index(old, at)
        bad.write_text(text[:cut] + text[cut + len(old):])
        line = line_of(bad, 'until: "em/speed < 0.5 rad/s"')
    else:
        line = edit(CYCLOGRAM, bad, old, new)
    out = tmp_path / "run.mcap"
    res = simulate(bad, STAND, out)
    assert res.returncode == 2, res.stderr
    assert f"{bad}:" in res.stderr and field in res.stderr, res.stderr
    reported = int(res.stderr.split(f"{bad}:")[1].split(":")[0])
    assert abs(reported - line) <= 1, (reported, line, res.stderr)   # the key's line or its step's
    assert hint in res.stderr
    assert "Traceback" not in res.stderr
    assert not out.exists()


def test_missing_cyclogram_file(tmp_path):
    res = simulate(tmp_path / "nope.yaml", STAND, tmp_path / "run.mcap")
    assert res.returncode == 2 and "nope.yaml" in res.stderr and "Traceback" not in res.stderr


def test_review_of_a_file_that_is_not_a_log(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a log")
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", "review", str(junk), "--json"], cwd=ROOT,
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 2 and "junk.mcap" in res.stderr and "Traceback" not in res.stderr
