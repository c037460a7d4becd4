"""Tests of rig.kpis and rig.compare: KPIs of synthetic logs with hand-computed answers, tolerances, the command."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.compare import (DEFAULT_TOLERANCES, Tolerance, find_deviations, load_tolerances, main,
                         run_compare_command, tolerance_for)
from foundation.config_loader import sha256_file
from foundation.errors import ConfigError
from rig.kpis import kpis
from stands.a7v_zm44_kes.kpis import DEFAULT_STAND, stand_inertias
from rig.mcap_log import LogWriter, read_log

J_KES1, J_EM = 1.205, 0.145          # config/stands/a7v_zm44_kes.yaml: kes1/em shaft_inertia_kgm2
DT = 0.01


def _write(path: Path, channels: dict[str, tuple[list[tuple[str, str]], np.ndarray, list[np.ndarray]]],
           events: list[tuple], metadata: dict[str, dict[str, str]]) -> Path:
    with LogWriter(path) as log:
        for name, data in metadata.items():
            log.add_metadata(name, data)
        for topic, (signals, _t, _cols) in channels.items():
            log.add_channel(topic, signals)
        for topic, (_signals, t, cols) in channels.items():
            log.write_block(topic, t, np.column_stack(cols))
        for ev in events:
            log.write_event(*ev)
    return path


def stand_log(path: Path, *, kes1_top: float = 100.0, provenance: dict[str, str] | None = None,
              trips: int = 0, hil: bool = False) -> Path:
    """A stand run, dt 10 ms, 0..6 s: spin_up, regime_a (1..3 s), reverse (3..4 s), regime_b (4..6 s).

    KES1 0 -> ``kes1_top`` rad/s in regime A, holds, falls to 60 % in B; the EM shaft at 150 rad/s, off in
    ``reverse`` (to 0), 0 -> 50 rad/s in regime B; 30 bar in A, 20 bar in B.
    """
    t = np.round(np.arange(601) * DT, 9)
    a, rev, b = (t > 1.0) & (t <= 3.0 + 1e-9), t > 3.0 + 1e-9, t > 4.0 + 1e-9
    kes1 = np.interp(t, [0, 1, 3, 4, 6], [0, 0, kes1_top, kes1_top, 0.6 * kes1_top])
    em = np.interp(t, [0, 3, 4, 6], [150, 150, 0, 50])
    p = np.where(a, 30e5, np.where(b, 20e5, 0.0))
    channels = {
        "/measurements": ([("em/speed", "rad/s"), ("kes1/speed", "rad/s"), ("hst/pressure", "Pa")], t, [em, kes1, p]),
        "/commands": ([("valve/relief_active", "-"), ("valve/px10_reverse", "-")], t,
                      [(a | b).astype(float), rev.astype(float)]),
        "/timing": ([("timing/lateness_us", "us"), ("timing/late", "-")], t,
                    [np.linspace(0, 100, t.size), (t > 5.5).astype(float)]),
    }
    if hil:
        # regime B is bus mode III: the bus 10 -> 0 m/s (m_eff 1000 kg: 50 kJ), the KES +20 kJ measured, +25 kJ predicted
        v = np.interp(t, [0, 4, 6], [10, 10, 0])
        reg = np.where(b, 2.0, 0.0)
        for topic, gain in (("/bus/measured", 20e3), ("/bus/predicted", 25e3)):
            e = np.interp(t, [0, 4, 6], [1e5, 1e5, 1e5 + gain])
            channels[topic] = ([("bus/regime", "-"), ("bus/mode", "-"), ("bus/time", "s"), ("vehicle/speed", "m/s"),
                                ("kes/speed", "rad/s"), ("kes/energy", "J"), ("hst/dp", "Pa")], t,
                               [reg, np.full_like(t, 3.0), t, v, np.sqrt(e), e, p])
    events = [(0.0, "step_start", "spin_up", {"index": 0}), (1.0, "step_start", "regime_a", {"index": 1}),
              (3.0, "step_start", "reverse", {"index": 2}), (4.0, "step_start", "regime_b", {"index": 3}),
              (4.5, "supervisor", "hst/pressure: ok -> warn", {}), (4.6, "supervisor", "hst/pressure: warn -> ok", {})]
    events += [(5.0, "trip", "em/speed>max", {"em/speed": 400.0})] * trips + [(6.0, "run_end", "completed", {})]
    meta = {"run": {"clock": "stepped", "dt_s": "0.01"}, "provenance": provenance or {}}
    if hil:
        meta["bus_in_the_loop"] = {"bus_mass_eff_kg": "1000", "vehicle": "city_bus"}
    return _write(path, channels, events, meta)


def bus_log(path: Path, *, recup_per_row: float = 30.0) -> Path:
    """A bus run, dt 1 s, rows 0..20: mode II in rows 1..10, mode III in rows 11..20 (row 0: idle).

    Per row: mode II: KES out 100 J; mode III: KES in ``recup_per_row`` J, out 5 J, friction brake 10 J, wheel
    recuperation 40 J; ICE 50 J in every row.  Launch 1000 J, recovered 10 (recup - 5) J.
    """
    t = np.arange(21, dtype=float)
    mode = np.where(t == 0, 0.0, np.where(t <= 10, 2.0, 3.0))
    two, three = (mode == 2).astype(float), (mode == 3).astype(float)
    cum = np.cumsum
    v = np.interp(t, [0, 10, 20], [0, 10, 0])
    channels = {
        "/measurements": ([("vehicle/speed", "m/s"), ("vehicle/distance", "m"), ("bus/mode", "-")], t,
                          [v, cum(v), mode]),
        "/model/energy": ([("energy/input/ice", "J"), ("energy/dissipated/brake", "J"), ("kes/energy_in", "J"),
                           ("kes/energy_out", "J"), ("wheel/energy_recup", "J")], t,
                          [cum(np.where(t > 0, 50.0, 0.0)), cum(10 * three), cum(recup_per_row * three),
                           cum(100 * two + 5 * three), cum(40 * three)]),
    }
    events = [(0.0, "step_start", "launch", {}), (10.0, "step_start", "brake", {}), (20.0, "run_end", "completed", {})]
    return _write(path, channels, events, {"run": {"kind": "bus", "clock": "stepped"}})


# --------------------------------------------------------------------------- KPIs
def test_stand_kpis_by_hand(tmp_path):
    log = read_log(stand_log(tmp_path / "s.mcap", trips=1))
    k = kpis(log)
    assert k["duration_s"] == pytest.approx(6.0)
    assert [n for n in k if n.startswith("phase/")] == [f"phase/{n}/duration_s" for n in
                                                       ("spin_up", "regime_a", "reverse", "regime_b")]
    assert k["phase/regime_a/duration_s"] == pytest.approx(2.0)
    assert k["kes1/speed_max_rad_s"] == pytest.approx(100.0) and k["kes1/speed_final_rad_s"] == pytest.approx(60.0)
    assert k["em/speed_max_rad_s"] == pytest.approx(150.0)
    # regimes from the valve commands: A (1, 3] s, B (4, 6] s
    assert k["regime_a/duration_s"] == pytest.approx(2.0) and k["regime_b/duration_s"] == pytest.approx(2.0)
    assert k["regime_a/pressure_max_Pa"] == k["regime_a/pressure_mean_Pa"] == pytest.approx(30e5)
    assert k["regime_b/pressure_mean_Pa"] == pytest.approx(20e5)
    # 1/2 J w^2: KES1 0 -> 100 rad/s in A; the EM shaft 0 -> 50 rad/s in B (default stand: no provenance)
    assert k["regime_a/kes1_energy_gained_J"] == pytest.approx(0.5 * 1.205 * 100.0 ** 2)     # 6025 J
    assert k["regime_b/em_shaft_energy_returned_J"] == pytest.approx(0.5 * 0.145 * 50.0 ** 2)  # 181.25 J
    assert k["energy/return_ratio"] == pytest.approx(181.25 / 6025.0)
    assert k["events/supervisor_count"] == 2 and k["events/trips_count"] == 1 and k["events/step_timeouts_count"] == 0
    assert k["timing/late_ticks_count"] == 50 and k["timing/lateness_p99_us"] == pytest.approx(99.0)
    assert not any(n.startswith(("bus/", "hil/")) for n in k)
    assert all(isinstance(v, float) for v in k.values())
    assert "default stand config" in stand_inertias(log)[2]


def test_inertias_from_the_stand_file_the_log_names(tmp_path):
    stand = tmp_path / "stand.yaml"
    stand.write_text(DEFAULT_STAND.read_text().replace("shaft_inertia_kgm2: 1.205", "shaft_inertia_kgm2: 2.41"))
    prov = {"stand_config_path": str(stand), "stand_config_sha256": sha256_file(stand)}
    log = read_log(stand_log(tmp_path / "s.mcap", provenance=prov))
    j_k1, j_em, src = stand_inertias(log)
    assert (j_k1, j_em) == (2.41, J_EM) and src == f"log's stand config {stand.resolve()}"
    assert kpis(log)["regime_a/kes1_energy_gained_J"] == pytest.approx(0.5 * 2.41 * 100.0 ** 2)
    stand.write_text(stand.read_text() + "\n# edited after the run\n")
    assert stand_inertias(log)[2].endswith("(changed since the run)")
    gone = read_log(stand_log(tmp_path / "g.mcap", provenance={"stand_config_path": str(tmp_path / "nope.yaml")}))
    j_k1, _, src = stand_inertias(gone)
    assert j_k1 == J_KES1 and src.startswith("default stand config") and "nope.yaml not usable" in src


def test_bus_in_the_loop_kpis(tmp_path):
    k = kpis(read_log(stand_log(tmp_path / "h.mcap", hil=True)))
    # rig.bus_hil_review takes the step's rows after its start (4.01 .. 6 s): v 9.95 -> 0 m/s, the KES
    # energy from 1/200 of its gain on
    de_kin = 0.5 * 1000.0 * 9.95 ** 2
    assert k["hil/regime_b/recovery_measured_ratio"] == pytest.approx(20e3 * 199 / 200 / de_kin)
    assert k["hil/regime_b/recovery_predicted_ratio"] == pytest.approx(25e3 * 199 / 200 / de_kin)


def test_bus_kpis_by_hand(tmp_path):
    k = kpis(read_log(bus_log(tmp_path / "b.mcap")))
    assert k["bus/kes_energy_launch_J"] == pytest.approx(1000.0)
    assert k["bus/kes_energy_recovered_J"] == pytest.approx(10 * (30.0 - 5.0))
    assert k["bus/recovery_ratio"] == pytest.approx(250.0 / 1000.0)
    assert k["bus/brake_share_ratio"] == pytest.approx(100.0 / (100.0 + 400.0))
    assert k["bus/ice_energy_J"] == pytest.approx(20 * 50.0)
    assert k["bus/distance_m"] == pytest.approx(np.cumsum(np.interp(np.arange(21), [0, 10, 20], [0, 10, 0]))[-1])
    assert k["bus/vehicle_speed_max_m_s"] == pytest.approx(10.0)
    assert not any(n.startswith(("regime_", "kes1/")) for n in k)
    # net recovery below zero (the PF pumps from the KES): the ratio is 0, as in rig sweep recovery
    k = kpis(read_log(bus_log(tmp_path / "n.mcap", recup_per_row=2.0)))
    assert k["bus/kes_energy_recovered_J"] == pytest.approx(-30.0) and k["bus/recovery_ratio"] == 0.0


# --------------------------------------------------------------------------- tolerances
def test_default_tolerances():
    rules = list(DEFAULT_TOLERANCES)
    assert not tolerance_for("timing/lateness_p99_us", rules).compare
    assert not tolerance_for("timing/late_ticks_count", rules).compare
    assert tolerance_for("events/trips_count", rules) == Tolerance()
    assert tolerance_for("phase/regime_a/duration_s", rules) == Tolerance(rel=0.02, abs=0.002)
    assert tolerance_for("regime_a/kes1_energy_gained_J", rules).rel == 0.01
    assert tolerance_for("bus/recovery_ratio", rules) == Tolerance(abs=0.01)
    assert tolerance_for("something/else", rules) == Tolerance(rel=0.01)


def test_deviations():
    rules = list(DEFAULT_TOLERANCES)
    base = {"duration_s": 10.0, "regime_a/kes1_energy_gained_J": 1000.0, "events/trips_count": 0.0,
            "timing/lateness_p99_us": 50.0, "phase/x/duration_s": 1.0}
    assert find_deviations(base, dict(base), rules) == []
    run = {"duration_s": 10.19, "regime_a/kes1_energy_gained_J": 1011.0, "events/trips_count": 1.0,
           "timing/lateness_p99_us": 5000.0}
    devs = {d["kpi"]: d for d in find_deviations(base, run, rules)}
    assert set(devs) == {"regime_a/kes1_energy_gained_J", "events/trips_count", "phase/x/duration_s"}
    e = devs["regime_a/kes1_energy_gained_J"]
    assert e["relative"] == pytest.approx(0.011) and e["limit"] == pytest.approx(10.0)
    trip = devs["events/trips_count"]
    assert trip["relative"] is None and trip["difference"] == 1.0          # baseline 0: the difference
    assert devs["phase/x/duration_s"]["missing"] and devs["phase/x/duration_s"]["value"] is None


def test_tolerance_file(tmp_path):
    f = tmp_path / "tol.yaml"
    f.write_text("tolerances:\n  'phase/*/duration_s': {rel: 0.5}\n  phase/a/duration_s: {abs: 0}\n"
                 "  'timing/*': {abs: 10}\n  'hil/*': {compare: false}\n")
    rules, own = load_tolerances(str(f))
    assert own == ["phase/*/duration_s", "phase/a/duration_s", "timing/*", "hil/*"]
    assert tolerance_for("phase/a/duration_s", rules) == Tolerance()          # exact name before the pattern
    assert tolerance_for("phase/b/duration_s", rules).rel == 0.5
    assert tolerance_for("timing/lateness_p99_us", rules).abs == 10.0
    assert not tolerance_for("hil/regime_b/recovery_measured_ratio", rules).compare
    assert tolerance_for("duration_s", rules) == Tolerance(rel=0.02, abs=0.002)   # built-in after the file's
    f.write_text("replace_defaults: true\ntolerances:\n  duration_s: {rel: 0.1}\n")
    rules, _ = load_tolerances(str(f))
    assert tolerance_for("duration_s", rules).rel == 0.1 and tolerance_for("kes1/speed_max_rad_s", rules) is None


@pytest.mark.parametrize("text, line, field", [
    ("tolerances:\n  duration_s: {rel: 0.1, relative: 2}\n", 2, "tolerances.duration_s.relative"),
    ("tolerances:\n  duration_s: {rel: -0.1}\n", 2, "tolerances.duration_s.rel"),
    ("tolerances:\n  x: {rel: 0.1}\n  y:\n    abs: true\n", 4, "tolerances.y.abs"),
    ("tolerances:\n  y: {abs: .nan}\n", 2, "tolerances.y.abs"),
    ("replace_defaults: yes please\ntolerances: {}\n", 1, "replace_defaults"),
    ("tolerance:\n  duration_s: {rel: 0.1}\n", 1, "tolerances"),     # missing; the hint: unknown key 'tolerance'
])
def test_bad_tolerance_file_names_file_line_and_field(tmp_path, text, line, field):
    f = tmp_path / "tol.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_tolerances(str(f))
    assert err.value.path == str(f) and err.value.line == line and err.value.field == field, str(err.value)
    assert err.value.exit_code == 2


# --------------------------------------------------------------------------- the command
def _args(*argv):
    import argparse

    from rig.compare import add_compare_parser

    sub = argparse.ArgumentParser().add_subparsers()
    return add_compare_parser(sub).parse_args(list(argv))


def test_compare_against_a_baseline(tmp_path, capsys):
    base, same, more = (stand_log(tmp_path / "base.mcap"), stand_log(tmp_path / "same.mcap"),
                        stand_log(tmp_path / "more.mcap", kes1_top=110.0))
    assert main([str(same), str(base), "--baseline", str(base)]) == 0
    out = capsys.readouterr().out
    assert "0 deviation(s)" in out and "!" not in out
    assert main([str(same), str(more), "--baseline", str(base)]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("kes1/speed_max_rad_s"))
    assert row.split()[1:5] == ["100", "100", "110", "!+10.00"], row
    energy = next(line for line in out.splitlines() if line.startswith("regime_a/kes1_energy_gained_J"))
    assert "!+21.00 %" in energy                             # (110/100)^2 - 1
    assert "more: kes1/speed_max_rad_s" in out and "same:" not in out.splitlines()[-1]

    assert main([str(more), "--baseline", str(base), "--json"]) == 1
    res = json.loads(capsys.readouterr().out)
    assert set(res) == {"runs", "kpis", "deviations"}
    assert [r["label"] for r in res["runs"]] == ["base", "more"] and res["runs"][0]["baseline"]
    assert res["runs"][1]["inertia"]["kes1_shaft_kgm2"] == J_KES1
    assert res["kpis"]["kes1/speed_max_rad_s"] == [pytest.approx(100.0), pytest.approx(110.0)]
    assert {d["kpi"] for d in res["deviations"]} == {"kes1/speed_max_rad_s", "kes1/speed_final_rad_s",
                                                     "regime_a/kes1_energy_gained_J"}
    ratio = res["kpis"]["energy/return_ratio"]       # 181.25 / 6025 -> / 7290.25: within 1 percentage point
    assert ratio == [pytest.approx(181.25 / 6025), pytest.approx(181.25 / 7290.25)]
    assert all(d["run"] == "more" for d in res["deviations"])


def test_tolerances_from_a_file_loosen_the_check(tmp_path, capsys):
    base, more = stand_log(tmp_path / "base.mcap"), stand_log(tmp_path / "more.mcap", kes1_top=110.0)
    tol = tmp_path / "tol.yaml"
    tol.write_text("tolerances:\n  'kes1/*': {rel: 0.15}\n  '*_J': {rel: 0.25}\n  '*_ratio': {compare: false}\n"
                   "  tpyo/kpi: {abs: 1}\n")
    assert run_compare_command(_args(str(more), "--baseline", str(base), "--tolerances", str(tol))) == 0
    captured = capsys.readouterr()
    assert "'tpyo/kpi' matches no KPI" in captured.err


def test_without_baseline_only_a_table(tmp_path, capsys):
    a, b = stand_log(tmp_path / "a.mcap"), bus_log(tmp_path / "bus.mcap")
    assert main([str(a), str(b), str(a)]) == 0
    out = capsys.readouterr().out
    assert "a~2" in out and "[bus]" in out and "deviation" not in out
    row = next(line for line in out.splitlines() if line.startswith("bus/recovery_ratio"))
    assert row.split()[1:4] == ["-", "0.25", "-"]


def test_plot_overlay(tmp_path, capsys):
    a, b = stand_log(tmp_path / "a.mcap"), stand_log(tmp_path / "b.mcap", kes1_top=90.0)
    png = tmp_path / "plots" / "cmp.png"
    assert main([str(a), str(b), "--signals", "kes1/speed, hst/pressure", "--plot", str(png), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["deviations"] == [] and f"wrote {png}" in captured.err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([str(a), "--plot", str(tmp_path / "default.png")]) == 0          # default signals
    assert (tmp_path / "default.png").stat().st_size > 1000


def test_bad_input_exits_2(tmp_path, capsys):
    a = stand_log(tmp_path / "a.mcap")
    with pytest.raises(ConfigError, match="no such log file"):
        run_compare_command(_args(str(a), "--baseline", str(tmp_path / "missing.mcap")))
    assert main([str(a), str(tmp_path / "missing.mcap")]) == 2
    assert "missing.mcap: LOG: no such log file" in capsys.readouterr().err
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    assert main([str(garbage)]) == 2
    with pytest.raises(ConfigError, match="kes1/sped.*in none of the logs") as err:
        run_compare_command(_args(str(a), "--signals", "kes1/sped", "--plot", str(tmp_path / "x.png")))
    assert "kes1/speed" in err.value.hint
    with pytest.raises(ConfigError, match="give --plot"):
        run_compare_command(_args(str(a), "--signals", "kes1/speed"))
    with pytest.raises(ConfigError, match=r"\.png"):
        run_compare_command(_args(str(a), "--plot", str(tmp_path / "x.txt")))
    bad = tmp_path / "tol.yaml"
    bad.write_text("tolerances:\n  duration_s: {rel: lots}\n")
    assert main([str(a), "--baseline", str(a), "--tolerances", str(bad)]) == 2
    assert "tol.yaml:2: tolerances.duration_s.rel" in capsys.readouterr().err
