"""The bus config and its SI vector (models/bus_params.py, config/vehicles/city_bus.yaml)."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from models import bus_params as bp
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
BUS_YAML = ROOT / "config" / "vehicles" / "city_bus.yaml"


def test_table_1_values_and_si_conversions():
    cfg = bp.load_bus_config(BUS_YAML)
    p = bp.to_vector(cfg)
    assert p[bp.P_M] == 15000.0 and p[bp.P_DELTA] == 1.01 and p[bp.P_R_T] == 0.552
    assert (p[bp.P_I0], p[bp.P_II], p[bp.P_III], p[bp.P_IIII]) == (5.74, 1.0, 1.5, 4.0)
    assert p[bp.P_D_D] == pytest.approx(160e-6 / (2 * math.pi), rel=1e-15)     # cm^3/rev -> m^3/rad
    assert p[bp.P_D_PF] == pytest.approx(125e-6 / (2 * math.pi), rel=1e-15)
    assert p[bp.P_W_KES_MAX] == pytest.approx(8000 * math.pi / 30, rel=1e-15)  # rpm -> rad/s
    assert p[bp.P_DP] == pytest.approx(350e5)                                  # bar -> Pa
    assert p[bp.P_Z_D] == p[bp.P_Z_PD] == p[bp.P_Z_PF] == 2.0
    assert p[bp.P_P_MAX] == 148e3 and p[bp.P_M_MAX] == 750.0


def test_table_1_reading_of_the_gear_ratios_gives_plausible_unit_speeds():
    # D at ~2900 rpm at 70 km/h, PF at 2000 rpm with the KES at 8000 rpm (INDEX.md)
    n_d = 70 / 3.6 / 0.552 * 5.74 * 1.5 * 30 / math.pi
    assert n_d == pytest.approx(2895, abs=2)
    assert 8000 / 4.0 == 2000


def test_lossless_switches_zero_the_coefficients(tmp_path):
    text = BUS_YAML.read_text().replace("  lossless: false                     # true",
                                        "  lossless: true                     # true")
    text = text.replace("  lossless: false                     # Fig. 4", "  lossless: true  # Fig. 4")
    f = tmp_path / "bus.yaml"
    f.write_text(text)
    p = bp.to_vector(bp.load_bus_config(f))
    for i in (bp.P_CS, bp.P_CV, bp.P_CF, bp.P_C0, bp.P_KES_A, bp.P_KES_B, bp.P_KES_C):
        assert p[i] == 0.0


def test_bad_field_names_file_line_and_field(tmp_path):
    text = BUS_YAML.read_text().replace("mass_kg: 15000.0", "mass_kg: -5.0")
    f = tmp_path / "bus.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        bp.load_bus_config(f)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "mass_kg: -5.0" in s)
    assert f"bus.yaml:{line}" in str(e.value) and "body.mass_kg" in str(e.value)


def test_unknown_key_is_refused(tmp_path):
    f = tmp_path / "bus.yaml"
    f.write_text(BUS_YAML.read_text().replace("  mass_kg: 15000.0", "  mass_kg: 15000.0\n  mass_lb: 3.0"))
    with pytest.raises(ConfigError):
        bp.load_bus_config(f)
