"""The stand registry: the registered stands, found from a file's ``stand:`` key or a log's metadata."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from foundation.errors import ConfigError
from foundation.stand_registry import (ROOT, StandKind, stand_key_of_file, stand_kind, stand_kinds, stand_of_file,
                                       stand_of_log)
from rig.cli import main

ROLES = ("load_config", "signals", "profile", "codec", "register_map", "fault_switches", "emulator", "simulate",
         "run", "envelope", "kpis", "report", "replay_kind", "replay_stepped", "replay_wall")


def test_both_stands_are_registered_with_their_files():
    kinds = stand_kinds()
    assert set(kinds) >= {"a7v_zm44_kes", "kes"}
    for kind in kinds.values():
        for which in ("config", "dbc", "register_map"):
            assert kind.path(which).is_file(), (kind.name, which)
        for cyc in kind.cyclograms:
            assert (ROOT / cyc).is_file(), cyc
            assert stand_of_file(ROOT / cyc) is kind
        assert stand_of_file(kind.path("config")) is kind
    assert sum(k.default_kind for k in kinds.values()) == 1


@pytest.mark.parametrize("name", ["a7v_zm44_kes", "kes"])
def test_every_part_of_a_stand_imports(name):
    kind = stand_kind(name)
    for role in ROLES:
        assert kind.part(role) is not None, role
    assert kind.part("profile").name == name
    assert kind.part("load_config")(kind.path("config")).stand == name


def test_every_shipped_stand_cyclogram_is_listed_by_its_stand():
    listed = {c for k in stand_kinds().values() for c in k.cyclograms}
    for path in sorted((ROOT / "config" / "cyclograms").glob("*.yaml")):
        name, _line = stand_key_of_file(path)
        if name is not None:
            assert str(path.relative_to(ROOT)) in listed, path.name


def test_unknown_stand_is_the_default_stand_or_an_error_naming_file_and_line(tmp_path, monkeypatch):
    f = tmp_path / "c.yaml"
    f.write_text("cyclogram: x\n# a comment\nstand: lab_copy   # the lab's own name\n")
    assert stand_of_file(f).default_kind
    import foundation.stand_registry as reg

    only_kes = {"kes": stand_kinds()["kes"]}
    monkeypatch.setattr(reg, "stand_kinds", lambda: only_kes)
    with pytest.raises(ConfigError) as err:
        reg.stand_of_file(f)
    msg = str(err.value)
    assert f"{f}:3" in msg and "unknown stand 'lab_copy'" in msg and "registered: kes" in msg
    assert err.value.exit_code == 2


def test_key_without_indentation_only_and_default_kind(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("cyclogram: x\nsteps:\n  - stand: kes\n")
    assert stand_key_of_file(f) == (None, None)
    default = next(k for k in stand_kinds().values() if k.default_kind)
    assert stand_of_file(f) is default
    f.write_text("stand: 'kes'\n")
    assert stand_key_of_file(f) == ("kes", 1)


def test_missing_role_is_a_config_error():
    kind = StandKind(name="x", description="", config="config/stands/kes.yaml", dbc="", register_map="")
    with pytest.raises(ConfigError, match="provides no 'emulator'"):
        kind.part("emulator")


def test_stand_of_log_new_and_old_metadata():
    assert stand_of_log({"run": {"stand_kind": "kes"}}).name == "kes"
    assert stand_of_log({"run": {"kind": "kes"}}).name == "kes"        # KES logs before run.stand_kind
    assert stand_of_log({"run": {}}).default_kind                 # A7V logs before run.stand_kind
    assert stand_of_log({"run": {"kind": "bus"}}) is None               # the bus model alone


def test_rig_stands_json(capsys):
    assert main(["stands", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [s["name"] for s in out["stands"]]
    assert names == sorted(names) and {"a7v_zm44_kes", "kes"} <= set(names)
    for s in out["stands"]:
        assert set(s) == {"name", "description", "config", "dbc", "register_map", "cyclograms"}
        assert Path(ROOT / s["dbc"]).is_file()
    assert main(["stands"]) == 0
    assert "kes:" in capsys.readouterr().out
