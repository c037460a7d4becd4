"""Tests of rig.export_log: MDF4 (read back with asammdf) and Parquet (read back with pyarrow), exact."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from foundation.errors import ConfigError
from rig.export import FORMATS, export_log, signal_columns
from rig.mcap_log import LogWriter, read_log

MEAS = [("em/speed", "rad/s"), ("hst/pressure", "Pa"), ("a7v/displacement", "")]
STATE = [("kes1/speed", "rad/s"), ("hst/flow", "m³/s")]
META = {"run": {"clock": "stepped", "dt_s": "0.001", "cyclogram": "stand_regimes_ab",
                "started_utc": "2025-03-04T05:06:07+00:00"},
        "provenance": {"git_revision": "abc123", "user": "lab"}}
EVENTS = [(0.25, "step_start", "ramp, then hold", {"index": 0}), (0.125, "trip", 'pressure "high" ü', {}),
          (0.3, "note", "", {"p": float("nan")})]


def _values(n: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    meas = rng.normal(scale=1e5, size=(n, 3))
    meas[3] = [0.1 + 0.2, 1.0 / 3.0, -0.0]
    meas[4] = [np.nan, np.inf, -np.inf]
    meas[5] = [5e-324, 1.7976931348623157e308, -1e-300]
    state = np.column_stack([np.sin(t), np.cos(t) * 1e-4])
    return t, meas, state


@pytest.fixture()
def log(tmp_path):
    path = tmp_path / "run.mcap"
    t, meas, state = _values(500)
    with LogWriter(path) as w:
        for name, rec in META.items():
            w.add_metadata(name, rec)
        w.add_channel("/measurements", MEAS)
        w.add_channel("/model/state", STATE)
        w.add_channel("/commands", [("em/speed_setpoint", "rad/s")])  # registered, never written
        w.write_block("/measurements", t, meas)
        w.write_block("/model/state", t[::2], state[::2])
        for ev in EVENTS:
            w.write_event(*ev)
    return read_log(path)


def _mdf_groups(mdf) -> dict[str, int]:
    return {g.channel_group.acq_name: i for i, g in enumerate(mdf.groups)}


def _check_mdf(path: Path, log) -> None:
    from asammdf import MDF

    mdf = MDF(path)
    try:
        groups = _mdf_groups(mdf)
        assert list(groups) == [*log.channels, "/events"]
        for topic, ch in log.channels.items():
            gi = groups[topic]
            group = mdf.groups[gi]
            assert [c.name for c in group.channels] == ["time", *ch.signals]
            assert topic in group.channel_group.comment and log.path.name in group.channel_group.comment
            master = mdf.get_master(gi)
            assert master.dtype == np.float64
            np.testing.assert_array_equal(master, ch.t)
            assert group.channels[0].unit == "s"
            for j, name in enumerate(ch.signals):
                sig = mdf.get(name, group=gi)
                assert sig.unit == ch.units[name]
                assert name in sig.comment and topic in sig.comment and log.path.name in sig.comment
                git = log.metadata.get("provenance", {}).get("git_revision")
                assert git is None or f"git {git}" in sig.comment
                assert sig.samples.dtype == np.float64
                np.testing.assert_array_equal(sig.samples, ch.values[:, j])   # exact, NaN == NaN
                assert np.array_equal(np.signbit(sig.samples), np.signbit(ch.values[:, j]))
                np.testing.assert_array_equal(sig.timestamps, ch.t)
        ev_group = groups["/events"]
        times = [e["t"] for e in log.events]
        for name in ("kind", "message"):
            sig = mdf.get(name, group=ev_group)
            assert [s.decode("utf-8") for s in sig.samples] == [e[name] for e in log.events]
            np.testing.assert_array_equal(sig.timestamps, times)
        values = [json.loads(s) for s in mdf.get("values", group=ev_group).samples]
        assert [json.dumps(v, sort_keys=True) for v in values] == [json.dumps(e["values"], sort_keys=True)
                                                                   for e in log.events]
        assert [(ev.name, ev.comment, ev.value) for ev in mdf.events] == [
            (e["kind"], e["message"], e["t"]) for e in log.events]
        props = mdf.header._common_properties
        for name, rec in log.metadata.items():
            assert props[name] == rec
        assert props["source_log"] == str(log.path)
        assert props["truncated"] == ("true" if log.truncated else "false")
        assert log.path.name in mdf.header.description
    finally:
        mdf.close()


def test_mdf4_round_trip(log, tmp_path):
    out = tmp_path / "nested" / "run.mf4"
    assert export_log(log, "mdf4", out) == [out]
    _check_mdf(out, log)
    from asammdf import MDF

    with MDF(out) as mdf:
        assert mdf.version == "4.10"
        assert mdf.header.author == "lab" and mdf.header.subject == "stand_regimes_ab"
        assert mdf.header.start_time.isoformat() == "2025-03-04T05:06:07+00:00"
        assert any("rig" in fh.comment for fh in mdf.file_history)
        assert len(mdf.get("em/speed_setpoint", group=_mdf_groups(mdf)["/commands"]).samples) == 0


def test_mdf4_into_a_directory_names_the_file_after_the_log(log, tmp_path):
    assert export_log(log, "mdf4", tmp_path) == [tmp_path / "run.mf4"]
    assert export_log(log, "mdf4", f"{tmp_path}/new/") == [tmp_path / "new" / "run.mf4"]


def _check_parquet(out: Path, paths: list[Path], log) -> None:
    import pyarrow.parquet as pq

    names = {"/measurements": "measurements", "/model/state": "model_state", "/commands": "commands"}
    assert paths == [out / f"{names[t]}.parquet" for t in log.channels] + [out / "events.parquet"]
    for topic, path in zip(log.channels, paths):
        ch = log.channels[topic]
        table = pq.read_table(path)
        assert table.column_names == ["t", *ch.signals]
        meta = {k.decode(): v.decode() for k, v in table.schema.metadata.items()}
        assert meta["topic"] == topic and meta["source_log"] == str(log.path)
        assert meta["truncated"] == ("true" if log.truncated else "false")
        assert json.loads(meta["rig.metadata"]) == log.metadata
        for field in table.schema:
            assert str(field.type) == "double" and not field.nullable
            fmeta = {k.decode(): v.decode() for k, v in field.metadata.items()}
            assert fmeta == {"unit": ch.units[field.name], "topic": topic, "signal": field.name}
        assert all(table.column(k).null_count == 0 for k in table.column_names)  # NaN stays a value
        np.testing.assert_array_equal(table.column("t").to_numpy(), ch.t)
        got = np.column_stack([table.column(name).to_numpy() for name in ch.signals]) if ch.signals else None
        if got is not None:
            np.testing.assert_array_equal(got.reshape(ch.values.shape), ch.values)
            assert np.array_equal(np.signbit(got.reshape(ch.values.shape)), np.signbit(ch.values))
    events = pq.read_table(paths[-1])
    assert events.column_names == ["t", "kind", "message", "values"]
    assert events.column("t").to_pylist() == [e["t"] for e in log.events]
    assert events.column("kind").to_pylist() == [e["kind"] for e in log.events]
    assert events.column("message").to_pylist() == [e["message"] for e in log.events]
    assert [json.dumps(json.loads(v), sort_keys=True) for v in events.column("values").to_pylist()] == [
        json.dumps(e["values"], sort_keys=True) for e in log.events]
    assert events.schema.metadata[b"topic"] == b"/events"


def test_parquet_round_trip(log, tmp_path):
    out = tmp_path / "nested" / "pq"
    paths = export_log(log, "parquet", out)
    _check_parquet(out, paths, log)


def test_truncated_log_exports_what_it_has(tmp_path):
    path = tmp_path / "full.mcap"
    n = 4000
    t = np.arange(n) * 1e-3
    v = np.column_stack([np.sin(t), 1e5 * np.cos(t), t * t])
    with LogWriter(path, chunk_size=16 * 1024) as w:
        w.add_metadata("run", {"clock": "wall"})
        w.add_channel("/measurements", [("a/x", "m"), ("b/p", "Pa"), ("c/y", "-")])
        for i in range(0, n, 50):
            w.write_block("/measurements", t[i:i + 50], v[i:i + 50])
            if i % 1000 == 0:
                w.write_event(t[i], "tick", f"row {i}", {"i": i})
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    log = read_log(cut)
    assert log.truncated
    rows = len(log.channels["/measurements"])
    assert 0 < rows < n
    np.testing.assert_array_equal(log.channels["/measurements"].values, v[:rows])
    _check_mdf(export_log(log, "mdf4", tmp_path / "cut.mf4")[0], log)
    _check_parquet(tmp_path / "pq", export_log(log, "parquet", tmp_path / "pq"), log)
    from asammdf import MDF

    with MDF(tmp_path / "cut.mf4") as mdf:
        assert "truncated" in mdf.header.description


def test_empty_log_exports_events_only(tmp_path):
    path = tmp_path / "empty.mcap"
    LogWriter(path).close()
    log = read_log(path)
    mf4 = export_log(log, "mdf4", tmp_path / "e.mf4")[0]
    _check_mdf(mf4, log)
    paths = export_log(log, "parquet", tmp_path / "pq")
    assert [p.name for p in paths] == ["events.parquet"]
    _check_parquet(tmp_path / "pq", paths, log)


def test_unknown_format_is_a_config_error(log, tmp_path):
    with pytest.raises(ConfigError, match=r"--format: unknown export format 'hdf5'; expected one of csv, mdf4"):
        export_log(log, "hdf5", tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert FORMATS == ("csv", "mdf4", "parquet")


def test_csv_through_the_dispatcher(log, tmp_path):
    paths = export_log(log, "csv", tmp_path / "csv")
    assert [p.name for p in paths] == ["measurements.csv", "model_state.csv", "commands.csv", "events.csv"]


def test_signal_columns_is_the_transpose():
    v = np.random.default_rng(1).normal(size=(10_001, 7))
    cols = signal_columns(v, block=64)
    assert cols.flags.c_contiguous
    np.testing.assert_array_equal(cols, v.T)
    assert signal_columns(np.empty((0, 3))).shape == (3, 0)


def test_exporters_import_their_libraries_lazily():
    import subprocess
    import sys

    code = ("import sys, rig.export, rig.export_mdf4, rig.export_parquet; "
            "print(any(m in sys.modules for m in ('asammdf', 'pyarrow')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "False"


def test_awkward_text_is_exported_not_fatal(tmp_path):
    path = tmp_path / "odd.mcap"
    with LogWriter(path) as w:
        w.add_metadata("run", {"command": "rig run \x01 <a & b>"})
        w.add_channel("/m", [("x", "unit \x00 with nul")])
        w.write_block("/m", np.arange(3) * 1.0, np.ones((3, 1)))
        w.write_event(0.5, "trip", "nul \x00 and surrogate \udfff", {})
    log = read_log(path)
    from asammdf import MDF

    with MDF(export_log(log, "mdf4", tmp_path / "odd.mf4")[0]) as mdf:
        assert mdf.header._common_properties["run"]["command"] == "rig run \ufffd <a & b>"
        assert [ev.name for ev in mdf.events] == ["trip"]
        np.testing.assert_array_equal(mdf.get("x").samples, np.ones(3))
    import pyarrow.parquet as pq

    paths = export_log(log, "parquet", tmp_path / "pq")
    assert pq.read_table(paths[-1]).column("message").to_pylist() == ["nul \ufffd and surrogate ?"]
