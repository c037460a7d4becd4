"""Tests of rig.review: summary numbers from synthetic logs with hand-computed answers."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_log import ChannelData, LogData, LogWriter, read_log
from rig.review import format_summary, review_summary


def _channel(topic: str, signals: list[tuple[str, str]], t: np.ndarray, columns: list[np.ndarray]) -> ChannelData:
    units = {"t": "s", **dict(signals)}
    return ChannelData(topic, [n for n, _ in signals], units, np.asarray(t, float), np.column_stack(columns))


def _synthetic_log(truncated: bool = False) -> LogData:
    t = np.arange(201) * 0.01  # 0 .. 2 s, dt 10 ms
    meas = _channel("/measurements", [("em/speed", "rad/s"), ("hst/pressure", "Pa")],
                    t, [100.0 * t, np.where(t < 1.0, 1e5, 2e7)])
    # input 1000 W, stored starts at 50 J and grows 600 W, dissipated 350 W:
    # over 2 s: in 2000 J, stored change 1200 J, dissipated 700 J -> residual |2000-1200-700|/2000 = 0.05
    energy = _channel("/model/state",
                      [("energy/input/em", "J"), ("energy/stored/kes1", "J"), ("energy/dissipated/relief", "J"),
                       ("kes1/speed", "rad/s")],
                      t, [1000.0 * t, 50.0 + 600.0 * t, 350.0 * t, np.full_like(t, 10.0)])
    tt = np.arange(101) * 0.02
    lateness = np.arange(101, dtype=float)  # 0..100 us: p50 = 50, p99 = 99, max = 100
    timing = _channel("/timing", [("timing/lateness_us", "us"), ("timing/late", "-")],
                      tt, [lateness, (lateness > 90).astype(float)])  # 10 late ticks
    events = [
        {"t": 0.0, "kind": "step_start", "message": "accelerate", "values": {"index": 0.0}},
        {"t": 1.2, "kind": "step_start", "message": "brake", "values": {"index": 1.0}},
        {"t": 1.5, "kind": "trip", "message": "hst/pressure > limit", "values": {"hst/pressure": 4.2e7}},
        {"t": 1.9, "kind": "run_end", "message": "done", "values": {}},
    ]
    metadata = {"run": {"clock": "stepped", "stand": "a7v"}, "provenance": {"git": "abc123", "host": "ci"}}
    return LogData(Path("synthetic.mcap"), {c.topic: c for c in (meas, energy, timing)}, events, metadata,
                   truncated)


def _plain(obj) -> None:
    """Assert the object holds only plain JSON types."""
    if isinstance(obj, dict):
        assert all(isinstance(k, str) for k in obj)
        for v in obj.values():
            _plain(v)
    elif isinstance(obj, list):
        for v in obj:
            _plain(v)
    else:
        assert obj is None or type(obj) in (bool, int, float, str), (obj, type(obj))
        if isinstance(obj, float):
            assert math.isfinite(obj)


def test_summary_of_synthetic_log():
    s = review_summary(_synthetic_log())
    _plain(s)
    json.dumps(s, allow_nan=False)
    for key in ("duration_s", "dt_s", "ticks", "truncated", "phases", "signals", "energy", "timing", "events",
                "provenance", "run"):
        assert key in s
    assert s["duration_s"] == pytest.approx(2.0, abs=1e-12)
    assert s["dt_s"] == pytest.approx(0.01, abs=1e-12)
    assert s["ticks"] == 201
    assert s["truncated"] is False
    assert [(p["name"], p["t_start"], p["t_end"]) for p in s["phases"]] == [("accelerate", 0.0, 1.2),
                                                                           ("brake", 1.2, 1.9)]
    assert set(s["signals"]) == {"em/speed", "hst/pressure", "kes1/speed"}  # no energy/*, no /timing
    speed = s["signals"]["em/speed"]
    assert speed["unit"] == "rad/s"
    assert speed["min"] == 0.0 and speed["max"] == pytest.approx(200.0) and speed["final"] == pytest.approx(200.0)
    assert speed["mean"] == pytest.approx(100.0, rel=1e-12)
    p = s["signals"]["hst/pressure"]
    assert (p["min"], p["max"], p["final"]) == (1e5, 2e7, 2e7)
    assert p["mean"] == pytest.approx((100 * 1e5 + 101 * 2e7) / 201)

    e = s["energy"]
    assert e["input"] == {"em": pytest.approx(2000.0)}
    assert e["stored"] == {"kes1": pytest.approx(1200.0)}
    assert e["dissipated"] == {"relief": pytest.approx(700.0)}
    assert e["total_input_J"] == pytest.approx(2000.0)
    assert e["total_stored_change_J"] == pytest.approx(1200.0)
    assert e["total_dissipated_J"] == pytest.approx(700.0)
    assert e["residual_fraction"] == pytest.approx(0.05, rel=1e-9)

    tm = s["timing"]
    assert tm["clock"] == "stepped" and tm["ticks"] == 101 and tm["late_ticks"] == 10
    assert tm["lateness_us"] == {"p50": pytest.approx(50.0), "p99": pytest.approx(99.0), "max": 100.0}

    assert [ev["kind"] for ev in s["events"]] == ["step_start", "step_start", "trip", "run_end"]
    assert s["events"][2]["values"] == {"hst/pressure": 4.2e7}
    assert "values" not in s["events"][3]
    assert s["provenance"] == {"git": "abc123", "host": "ci"}
    assert s["run"] == {"clock": "stepped", "stand": "a7v"}


def test_last_phase_ends_at_last_sample_without_run_end():
    log = _synthetic_log()
    log.events = [e for e in log.events if e["kind"] != "run_end"]
    s = review_summary(log)
    assert s["phases"][-1]["t_end"] == pytest.approx(2.0)


def test_missing_parts_are_null_or_zero_and_nan_is_null():
    t = np.arange(5) * 0.1
    ch = _channel("/measurements", [("a/x", "m"), ("a/nan", "m")], t, [t, np.full(5, np.nan)])
    log = LogData(Path("x.mcap"), {"/measurements": ch}, [], {}, True)
    s = review_summary(log)
    _plain(s)
    assert s["energy"] is None
    assert s["timing"] == {"clock": "unknown", "ticks": 0, "late_ticks": 0,
                           "lateness_us": {"p50": 0.0, "p99": 0.0, "max": 0.0}}
    assert s["signals"]["a/nan"] == {"unit": "m", "min": None, "max": None, "mean": None, "final": None}
    assert s["phases"] == [] and s["events"] == [] and s["provenance"] == {} and s["run"] == {}
    assert s["truncated"] is True
    empty = review_summary(LogData(Path("e.mcap"), {}, [], {"run": {"clock": "wall"}}, True))
    _plain(empty)
    assert empty["duration_s"] == 0.0 and empty["ticks"] == 0 and empty["dt_s"] is None
    assert empty["timing"]["clock"] == "wall"


def test_summary_from_a_written_and_truncated_file(tmp_path):
    path = tmp_path / "run.mcap"
    n = 3000
    t = np.arange(n) * 1e-3
    with LogWriter(path, chunk_size=8 * 1024) as log:
        log.add_metadata("run", {"clock": "wall"})
        log.add_channel("/measurements", [("em/speed", "rad/s")])
        log.add_channel("/timing", [("timing/lateness_us", "us"), ("timing/late", "-")])
        log.write_event(0.0, "step_start", "only", {"index": 0})
        for i in range(0, n, 100):
            tb = t[i:i + 100]
            log.write_block("/measurements", tb, 10.0 * tb)
            log.write_block("/timing", tb, np.column_stack([np.full(100, 20.0), np.zeros(100)]))
    full = review_summary(read_log(path))
    assert full["ticks"] == n and full["duration_s"] == pytest.approx(2.999)
    assert full["timing"]["ticks"] == n and full["timing"]["late_ticks"] == 0
    assert full["timing"]["lateness_us"]["p99"] == 20.0
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    cut = review_summary(read_log(tmp_path / "cut.mcap"))
    _plain(cut)
    assert cut["truncated"] is True
    assert 0 < cut["ticks"] < n
    assert cut["phases"][0]["t_end"] == pytest.approx(cut["duration_s"])
    assert cut["signals"]["em/speed"]["final"] == pytest.approx(10.0 * cut["duration_s"])


def test_format_summary_text():
    s = review_summary(_synthetic_log(truncated=True))
    text = format_summary(s)
    assert isinstance(text, str)
    assert "WARNING" in text and "truncated" in text
    assert "accelerate" in text and "brake" in text
    assert re.search(r"^\s+rpm\s+0\s+1909.86\s+1909.86$", text, re.M)  # 200 rad/s
    assert re.search(r"^\s+bar\s+1\s+200\s+200$", text, re.M)  # 1e5 .. 2e7 Pa
    assert "residual" in text and "5 %" in text
    assert "10 late" in text and "p99 99" in text
    assert "trip" in text and "hst/pressure > limit" in text
    plain = format_summary(review_summary(LogData(Path("e.mcap"), {}, [], {}, False)))
    assert "truncated" not in plain and "did not finish" in plain and "Duration 0" in plain


def test_vibration_and_vacuum_are_shown_in_their_own_units():
    """m/s is shown as km/h for a vehicle but as mm/s for a vibration; a housing vacuum in mbar, not bar."""
    s = {"signals": {"kes/vibration": {"unit": "m/s", "min": 0.0005, "max": 0.0071, "final": 0.001},
                     "kes/housing_pressure": {"unit": "Pa", "min": 100.0, "max": 2000.0, "final": 100.0},
                     "vehicle/speed": {"unit": "m/s", "min": 0.0, "max": 10.0, "final": 0.0}}}
    text = format_summary(s)
    assert re.search(r"^\s+mm/s\s+0.5\s+7.1\s+1$", text, re.M)
    assert re.search(r"^\s+mbar\s+1\s+20\s+1$", text, re.M)
    assert re.search(r"^\s+km/h\s+0\s+36\s+0$", text, re.M)


# --------------------------------------------------------------------------- per-phase statistics
def _ramp_log() -> LogData:
    """Ramps on a 10 ms grid over 0 .. 3 s; phases [0, 1] and [1, 2.5] (run_end at 2.5 s)."""
    t = np.arange(301) * 0.01
    oil = np.where(t <= 2.0, 300.0 + 10.0 * t, np.nan)  # NaN after 2 s
    meas = _channel("/measurements",
                    [("em/speed", "rad/s"), ("kes1/speed", "rad/s"), ("hst/pressure", "Pa"), ("oil/temperature", "K")],
                    t, [100.0 * t, np.full_like(t, 20.0), 1e5 + 1e7 * t, oil])
    simplified = _channel("/model/simplified", [("simplified/em/speed", "rad/s")], t, [90.0 * t])
    commands = _channel("/commands", [("em/speed_setpoint", "rad/s")], t, [np.full_like(t, 300.0)])
    # input 1000 W, stored 50 J + 600 W, dissipated 350 W (residual 5 % of the input in every window)
    energy = _channel("/model/energy",
                      [("energy/input/em", "J"), ("energy/stored/kes1", "J"), ("energy/dissipated/relief", "J")],
                      t, [1000.0 * t, 50.0 + 600.0 * t, 350.0 * t])
    events = [
        {"t": 0.0, "kind": "step_start", "message": "spin up", "values": {"index": 0.0}},
        {"t": 1.0, "kind": "step_start", "message": "load", "values": {"index": 1.0}},
        {"t": 2.5, "kind": "run_end", "message": "completed", "values": {}},
    ]
    return LogData(Path("ramp.mcap"), {c.topic: c for c in (meas, simplified, commands, energy)}, events, {}, False)


def test_phase_signals_of_a_ramp_are_its_endpoints_and_midpoint():
    s = review_summary(_ramp_log())
    _plain(s)
    first, second = s["phases"]
    # only /measurements and /model/simplified, no /commands or energy/*
    assert set(first["signals"]) == {"em/speed", "kes1/speed", "hst/pressure", "oil/temperature",
                                     "simplified/em/speed"}
    # em/speed = 100 t over t in [0, 1] (101 rows) and [1, 2.5] (151 rows); mean of a ramp = its midpoint
    assert first["signals"]["em/speed"] == {"min": 0.0, "max": pytest.approx(100.0, rel=1e-12),
                                            "mean": pytest.approx(50.0, rel=1e-12), "initial": 0.0,
                                            "final": pytest.approx(100.0, rel=1e-12)}
    sp = second["signals"]["em/speed"]
    assert sp["min"] == pytest.approx(100.0, rel=1e-12) and sp["initial"] == pytest.approx(100.0, rel=1e-12)
    assert sp["max"] == pytest.approx(250.0, rel=1e-12) and sp["final"] == pytest.approx(250.0, rel=1e-12)
    assert sp["mean"] == pytest.approx(175.0, rel=1e-12)
    assert second["signals"]["simplified/em/speed"]["mean"] == pytest.approx(90.0 * 1.75, rel=1e-12)
    assert second["signals"]["kes1/speed"] == {"min": 20.0, "max": 20.0, "mean": 20.0, "initial": 20.0,
                                               "final": 20.0}
    p = first["signals"]["hst/pressure"]
    assert (p["min"], p["max"], p["mean"]) == (pytest.approx(1e5), pytest.approx(1.01e7), pytest.approx(5.1e6))
    # oil/temperature is NaN after 2 s: statistics over t in [1, 2] (300 + 10 t), last row null
    oil = second["signals"]["oil/temperature"]
    assert oil["min"] == pytest.approx(310.0) and oil["max"] == pytest.approx(320.0)
    assert oil["mean"] == pytest.approx(315.0, rel=1e-12)
    assert oil["initial"] == pytest.approx(310.0) and oil["final"] is None


def test_phase_energy_is_the_change_over_the_phase_and_adds_up():
    s = review_summary(_ramp_log())
    first, second = (ph["energy"] for ph in s["phases"])
    assert first["input"] == {"em": pytest.approx(1000.0)}
    assert first["stored"] == {"kes1": pytest.approx(600.0)}
    assert first["dissipated"] == {"relief": pytest.approx(350.0)}
    assert first["total_input_J"] == pytest.approx(1000.0)
    assert first["residual_fraction"] == pytest.approx(0.05, rel=1e-9)
    assert second["total_input_J"] == pytest.approx(1500.0)
    assert second["total_stored_change_J"] == pytest.approx(900.0)
    assert second["total_dissipated_J"] == pytest.approx(525.0)
    assert second["residual_fraction"] == pytest.approx(0.05, rel=1e-9)
    # adjacent phases share their boundary row, so the phase inputs add up to the input over 0 .. 2.5 s
    assert first["total_input_J"] + second["total_input_J"] == pytest.approx(2500.0)
    assert s["energy"]["total_input_J"] == pytest.approx(3000.0)  # the whole log, 0 .. 3 s


def test_phase_without_rows_has_empty_signals_and_null_energy():
    log = _ramp_log()
    log.events = [{"t": 5.0, "kind": "step_start", "message": "after the data", "values": {}}]
    (phase,) = review_summary(log)["phases"]
    assert (phase["t_start"], phase["t_end"]) == (5.0, 5.0)
    assert phase["signals"] == {} and phase["energy"] is None


def test_phases_without_energy_fields_or_simplified_channel():
    s = review_summary(_synthetic_log())  # no /model/simplified; energy in /model/state
    assert set(s["phases"][0]["signals"]) == {"em/speed", "hst/pressure"}
    t = np.arange(11) * 0.1
    ch = _channel("/measurements", [("em/speed", "rad/s")], t, [t])
    log = LogData(Path("x.mcap"), {"/measurements": ch},
                  [{"t": 0.0, "kind": "step_start", "message": "only", "values": {}}], {}, False)
    (phase,) = review_summary(log)["phases"]
    assert "energy" not in phase
    assert phase["signals"]["em/speed"]["final"] == pytest.approx(1.0)


def test_row_a_rounding_error_past_the_phase_end_belongs_to_the_phase():
    t = np.cumsum(np.full(6, 0.1)) - 0.1  # 0, 0.1, 0.2, 0.30000000000000004, ...
    assert t[3] > 0.3
    ch = _channel("/measurements", [("em/speed", "rad/s")], t, [np.arange(6.0)])
    events = [{"t": 0.0, "kind": "step_start", "message": "a", "values": {}},
              {"t": 0.3, "kind": "step_start", "message": "b", "values": {}}]
    a, b = review_summary(LogData(Path("x.mcap"), {"/measurements": ch}, events, {}, False))["phases"]
    assert a["signals"]["em/speed"]["final"] == 3.0
    assert b["signals"]["em/speed"]["initial"] == 3.0 and b["signals"]["em/speed"]["final"] == 5.0


def test_phase_statistics_do_not_depend_on_row_order():
    t = np.arange(101) * 0.01
    order = np.random.default_rng(0).permutation(t.size)
    ch = _channel("/measurements", [("em/speed", "rad/s")], t[order], [100.0 * t[order]])
    events = [{"t": 0.25, "kind": "step_start", "message": "a", "values": {}},
              {"t": 0.75, "kind": "run_end", "message": "done", "values": {}}]
    (phase,) = review_summary(LogData(Path("x.mcap"), {"/measurements": ch}, events, {}, False))["phases"]
    st = phase["signals"]["em/speed"]
    assert (st["min"], st["max"]) == (pytest.approx(25.0), pytest.approx(75.0))
    assert st["mean"] == pytest.approx(50.0, rel=1e-12)


def test_format_summary_prints_phase_energy_and_final_values():
    text = format_summary(review_summary(_ramp_log()))
    # phase 1 ends at em/speed 100 rad/s = 954.9 rpm, kes1/speed 20 rad/s = 191 rpm, 1.01e7 Pa = 101 bar;
    # phase 2 at 250 rad/s = 2387 rpm and 2.51e7 Pa = 251 bar
    assert re.search(r"^\s+energy in 1 kJ, em/speed 954\.9 rpm, kes1/speed 191 rpm, hst/pressure 101 bar$",
                     text, re.M)
    assert re.search(r"^\s+energy in 1\.5 kJ, em/speed 2387 rpm, kes1/speed 191 rpm, hst/pressure 251 bar$",
                     text, re.M)
