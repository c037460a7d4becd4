"""Benchmarks of run logs (``make bench``; not part of ``make test``): size and ``rig review`` time.

The log: a synthetic one-hour, 1 kHz run with the channels of a ``rig simulate`` log
(:func:`rig.simulate.channel_specs`: /measurements, /commands, /model/state,
/model/simplified, /model/energy, /timing with their signal names and units),
written as the logger process of a real-time run writes it (blocks of 10 rows,
the 10 ms poll at 1 kHz; chunks closed every :data:`rig.log_process.CHUNK_S`).
Its signals (:func:`synthetic_rows`), by kind:

* measurements: smooth (three sinusoids per signal, periods 5-120 s, random
  phases, scaled to the unit: 100 +- 200 rad/s, 50 +- 100 bar, ...) plus
  Gaussian noise of 0.1 % of the scale; ``oil/temperature`` (313 +- 5 K) is
  polled at 10 Hz (held 100 ms);
* model state, simplified model and energies: smooth, no noise (energies also
  grow linearly, like integrals);
* commands and the model's counters: piecewise constant (a new level every 10 s;
  counters step by one now and then);
* timing: lateness and work time exponential noise (wall clock), a late tick
  one in a thousand;
* events: a ``step_start`` every 5 minutes, a ``run_end``.

Every value is a full-precision float64 as the model or the DBC scaling
produces it: a constant signal would compress unrealistically well, noise not
at all. The log is written as the run's logger writes it: with the storage
precision of :func:`rig.log_process.default_precision` (commands float64,
everything else float32) and a message per logger block. 32 of the 45 signals change at every tick; in a ``rig simulate`` log
of stand_regimes_ab 16 change at more than 90 % of the ticks and 21 at more
than half (its timing is zero on the stepped clock, a real-time run's is
not): the synthetic log is the harder case. It is cached under
``out/bench/`` (building it takes ~2 minutes), keyed by the generator and the
writer's source.

Figures (printed and written to ``out/bench/logs.json``), each next to a
reference measured in the same run:

* MB per minute of the synthetic log and of a ``rig simulate`` log (bulk
  written), against the raw size of the records and against the same chunks
  compressed with zstd's default level 3 (the writer's compression before);
  the simulate log's rows re-written as a real-time logger would;
* the writer's time for one minute of the synthetic rows, as the real-time
  logger writes them and in bulk, against the same with zstd level 3;
* ``rig review --json`` of the one-hour log in a subprocess: wall time and
  peak RSS (``ru_maxrss``), against merely reading the file's bytes and
  against reading plus decompressing every chunk (what any reader must do),
  and against the size of the decoded float64 arrays.

Timing is printed, never asserted (this machine class stalls for up to 200 ms).
Asserted: the review's output is that of a complete log, and the size against
the level-3 reference (deterministic for the seed).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk

from rig.log_process import CHUNK_S, default_precision
from rig.mcap_log import LogWriter, read_log
from rig.simulate import channel_specs

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "bench"
CYCLOGRAM = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"
DT = 1e-3
HOURS = float(os.environ.get("RIG_BENCH_LOG_HOURS", "1"))
SEED = 6
BLOCK_ROWS = 10                 # the logger process's blocks at 1 kHz (10 ms poll)
GEN_VERSION = 1                 # bump when synthetic_rows changes
GOAL_MB_PER_MIN = 10.0
GOAL_REVIEW_S = 10.0
GOAL_RSS_GB = 2.0
RESULTS: dict = {}

#: unit -> (offset, scale) of the smooth signals
_RANGE = {"rad/s": (100.0, 200.0), "Pa": (5e6, 1e7), "J": (5e3, 1e4), "m": (5e-3, 1e-2), "m/s": (0.0, 0.1),
          "m^3/s": (0.0, 1e-3), "N·m": (0.0, 50.0), "K": (313.0, 5.0), "us": (0.0, 20.0)}


def synthetic_rows(i0: int, n: int, seed: int = SEED) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Rows ``i0 .. i0+n-1`` of the synthetic log: ``(t, {topic: values (n, m)})`` (see the module doc).

    Deterministic for ``(i0, n, seed)``; the noise depends on ``i0``, so build in the same blocks.
    """
    t = np.arange(i0, i0 + n) * DT
    out = {}
    for c, ch in enumerate(channel_specs()):
        vals = np.empty((n, len(ch.signals)))
        for k, (name, unit) in enumerate(ch.signals):
            shape = np.random.default_rng([seed, c, k])
            period = shape.uniform(5.0, 120.0, 3)
            phase = shape.uniform(0.0, 2 * np.pi, 3)
            offset, scale = _RANGE.get(unit, (0.5, 1.0))
            noise = np.random.default_rng([seed, c, k, i0])
            if ch.topic == "/commands":          # a new level every 10 s
                vals[:, k] = scale * np.round(0.5 + 0.5 * np.sin(np.floor(t / 10.0) * period[0] + phase[0]), 1)
            elif "impacts" in name or "rejected" in name:   # a counter
                vals[:, k] = np.floor(t / period[0])
            elif name == "timing/late":
                vals[:, k] = (noise.random(n) < 1e-3).astype(float)
            elif ch.topic == "/timing":          # lateness, work time [us]
                vals[:, k] = noise.exponential(scale, n) + (scale if name == "timing/work_us" else 0.0)
            else:
                held = name == "oil/temperature"  # polled at 10 Hz: held for 100 rows
                tt = np.floor(t / 0.1) * 0.1 if held else t
                smooth = sum(a * np.sin(2 * np.pi * tt / p + f) for a, p, f in zip((0.5, 0.3, 0.2), period, phase))
                vals[:, k] = offset + scale * smooth
                if ch.topic == "/measurements":
                    if held:
                        vals[:, k] += np.repeat(noise.normal(scale=1e-3 * scale, size=n // 100 + 1), 100)[:n]
                    else:
                        vals[:, k] += noise.normal(scale=1e-3 * scale, size=n)
                elif ch.topic == "/model/energy":
                    vals[:, k] += scale * t / 60.0
        out[ch.topic] = vals
    return t, out


def write_synthetic_log(path: Path, hours: float = HOURS, block_rows: int = BLOCK_ROWS, **writer_kw) -> int:
    """Write the synthetic log as the real-time logger would; returns the number of rows."""
    rows = int(round(hours * 3600 / DT))
    specs = channel_specs()
    gen = 60000  # rows generated at a time (one minute)
    with LogWriter(path, profile="rig", chunk_duration_s=CHUNK_S, **writer_kw) as w:
        w.add_metadata("provenance", {"generator": f"tests/bench/test_bench_logs.py v{GEN_VERSION}",
                                      "seed": str(SEED)})
        w.add_metadata("run", {"clock": "wall", "dt": str(DT), "synthetic": "True"})
        for ch in specs:
            w.add_channel(ch.topic, list(ch.signals), precision=default_precision(ch.topic))
        step = 0
        for g0 in range(0, rows, gen):
            t, vals = synthetic_rows(g0, min(gen, rows - g0))
            for i in range(0, len(t), block_rows):
                if (g0 + i) % 300000 == 0:
                    w.write_event(float(t[i]), "step_start", f"phase_{step}", {"index": float(step)})
                    step += 1
                for ch in specs:
                    w.write_block(ch.topic, t[i:i + block_rows], vals[ch.topic][i:i + block_rows])
        w.write_event((rows - 1) * DT, "run_end", "done")
    return rows


def _cache_key(hours: float) -> str:
    """What the cached log depends on: the writer's source, the channels, the generator's version."""
    import mcap.writer

    h = hashlib.sha256()
    for rel in ("rig/mcap_writer.py", "rig/mcap_schema.py"):
        h.update((ROOT / rel).read_bytes())
    h.update(json.dumps([(ch.topic, ch.signals, default_precision(ch.topic)) for ch in channel_specs()]).encode())
    h.update(f"{hours} {SEED} {GEN_VERSION} {BLOCK_ROWS} {CHUNK_S} {np.__version__} {zstandard.__version__} "
             f"{mcap.writer.__version__}".encode())
    return h.hexdigest()[:16]


@pytest.fixture(scope="module")
def hour_log() -> dict:
    """The synthetic log under out/bench/ (rebuilt when the generator or the writer changed)."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"synthetic_{HOURS:g}h.mcap"
    key_file = path.with_suffix(".key")
    key = _cache_key(HOURS)
    if path.exists() and key_file.exists() and json.loads(key_file.read_text()).get("key") == key:
        info = json.loads(key_file.read_text())
        info["cached"] = True
        return {"path": path, **info}
    key_file.unlink(missing_ok=True)
    t0 = time.perf_counter()
    rows = write_synthetic_log(path)
    info = {"key": key, "rows": rows, "build_s": time.perf_counter() - t0}
    key_file.write_text(json.dumps(info))
    info["cached"] = False
    return {"path": path, **info}


def _chunks(path: Path):
    """The file's chunk indexes and summary."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return summary.chunk_indexes, summary


def _raw_chunk(fh, ci) -> bytes:
    """The uncompressed records of the chunk ``ci`` points at."""
    fh.seek(ci.chunk_start_offset + 9)
    rec = Chunk.read(ReadDataStream(io.BytesIO(fh.read(ci.chunk_length - 9))))
    return zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)


def _size_figures(path: Path, minutes: float, sample: int = 3000) -> dict:
    """MB/min of a log, its raw records, and a sample of its chunks recompressed at zstd level 3."""
    chunks, summary = _chunks(path)
    size = path.stat().st_size
    raw = sum(c.uncompressed_size for c in chunks)
    comp = sum(c.compressed_size for c in chunks)
    step = max(1, len(chunks) // sample)
    picked = chunks[::step]
    lvl3 = zstandard.ZstdCompressor(level=3)
    ours = sum(c.compressed_size for c in picked)
    with open(path, "rb") as fh:
        ref3 = sum(len(lvl3.compress(_raw_chunk(fh, c))) for c in picked)
    index = sum(c.message_index_length for c in chunks)
    level3_size = size - comp + comp * ref3 / ours
    return {"MB_per_min": size / 1e6 / minutes, "raw_records_MB_per_min": raw / 1e6 / minutes,
            "chunks_MB_per_min": comp / 1e6 / minutes, "message_indexes_MB_per_min": index / 1e6 / minutes,
            "level3_MB_per_min": level3_size / 1e6 / minutes, "vs_level3": size / level3_size,
            "chunks": len(chunks), "messages": summary.statistics.message_count}


def _writer_speed(tmp_path: Path) -> dict:
    """Seconds to write one minute of the synthetic rows, real-time layout and in bulk, against zstd level 3."""
    t, vals = synthetic_rows(0, 60000)
    specs = channel_specs()
    out = {}
    for name, block, kw in (("real_time", BLOCK_ROWS, {}), ("real_time_level3", BLOCK_ROWS, {"compression_level": 3}),
                            ("bulk", 2000, {}), ("bulk_level3", 2000, {"compression_level": 3})):
        best = None
        for _ in range(2):
            path = tmp_path / f"speed_{name}.mcap"
            t0 = time.perf_counter()
            with LogWriter(path, chunk_duration_s=CHUNK_S, **kw) as w:
                for ch in specs:
                    w.add_channel(ch.topic, list(ch.signals), precision=default_precision(ch.topic))
                for i in range(0, len(t), block):
                    for ch in specs:
                        w.write_block(ch.topic, t[i:i + block], vals[ch.topic][i:i + block])
            el = time.perf_counter() - t0
            best = el if best is None else min(best, el)
        out[name] = {"s_per_min_of_rows": best, "MB_per_min": path.stat().st_size / 1e6}
    return out


def test_bench_log_size(hour_log, tmp_path):
    minutes = hour_log["rows"] * DT / 60
    fig = _size_figures(hour_log["path"], minutes)
    fig["build_s"] = hour_log["build_s"]
    speed = _writer_speed(tmp_path)
    RESULTS["writer"] = speed
    print("\nwriter, one minute of the synthetic rows: " + "; ".join(
        f"{k} {v['s_per_min_of_rows']:.2f} s ({v['MB_per_min']:.1f} MB)" for k, v in speed.items()))
    RESULTS["synthetic_size"] = {**fig, "goal_MB_per_min": GOAL_MB_PER_MIN}
    print(f"synthetic {minutes:.0f} min, 1 kHz, 45 signals in 6 channels (real-time logger layout): "
          f"{fig['MB_per_min']:.2f} MB/min (goal <= {GOAL_MB_PER_MIN:g}); raw records "
          f"{fig['raw_records_MB_per_min']:.1f} MB/min; chunks {fig['chunks_MB_per_min']:.2f} + message indexes "
          f"{fig['message_indexes_MB_per_min']:.2f} MB/min; zstd level 3 would give "
          f"{fig['level3_MB_per_min']:.2f} MB/min ({fig['vs_level3']:.2f}x); "
          f"written in {hour_log['build_s']:.0f} s{' (cached)' if hour_log['cached'] else ''}")

    # a real `rig simulate` log (stepped: written in bulk) and its rows re-written as a real-time logger would
    from rig.simulate import simulate

    res = simulate(CYCLOGRAM, tmp_path / "sim.mcap")
    sim_min = res.sim_time_s / 60
    sim = _size_figures(res.log_path, sim_min)
    log = read_log(res.log_path)
    relog = tmp_path / "relogged.mcap"
    with LogWriter(relog, chunk_duration_s=CHUNK_S) as w:
        for ch in log.channels.values():
            w.add_channel(ch.topic, [(s, ch.units[s]) for s in ch.signals], precision=ch.precision)
        main = next(iter(log.channels.values()))
        for i in range(0, len(main), BLOCK_ROWS):
            for ch in log.channels.values():
                w.write_block(ch.topic, ch.t[i:i + BLOCK_ROWS], ch.values[i:i + BLOCK_ROWS])
    re_fig = _size_figures(relog, sim_min)
    RESULTS["simulate_size"] = {**sim, "simulated_s": res.sim_time_s, "wall_s": res.wall_time_s,
                                "relogged_real_time": re_fig}
    print(f"rig simulate stand_regimes_ab ({res.sim_time_s:.0f} s, written in bulk, {res.wall_time_s:.2f} s wall): "
          f"{sim['MB_per_min']:.2f} MB/min (level 3: {sim['level3_MB_per_min']:.2f}; raw "
          f"{sim['raw_records_MB_per_min']:.1f}; message indexes {sim['message_indexes_MB_per_min']:.2f}); "
          f"its rows re-written as a real-time logger would: {re_fig['MB_per_min']:.2f} MB/min "
          f"(level 3: {re_fig['level3_MB_per_min']:.2f})")
    assert fig["vs_level3"] < 0.88          # deterministic for the seed: at least 12 % below zstd level 3
    assert re_fig["vs_level3"] < 0.9


_REVIEW = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
from rig.cli import main
import io, contextlib
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    code = main(["review", sys.argv[1], "--json"])
wall = time.perf_counter() - t0
print(json.dumps({"code": code, "wall_s": wall, "maxrss_kB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "summary": json.loads(buf.getvalue())}))
"""

_READ_BYTES = r"""
import resource, sys, time
t0 = time.perf_counter()
with open(sys.argv[1], "rb", buffering=0) as fh:
    while fh.read(1 << 24):
        pass
print(time.perf_counter() - t0)
"""

_DECOMPRESS = r"""
import struct, sys, time
t0 = time.perf_counter()
import zstandard
d = zstandard.ZstdDecompressor()
raw = 0
with open(sys.argv[1], "rb") as fh:                 # every record in turn; chunks decompressed, nothing decoded
    fh.seek(8)
    while True:
        head = fh.read(9)
        if len(head) < 9:
            break
        op, n = struct.unpack("<BQ", head)
        if op != 6:
            if op == 2:
                break
            fh.seek(n, 1)
            continue
        body = fh.read(n)
        size, clen = struct.unpack_from("<Q", body, 16)[0], struct.unpack_from("<I", body, 28)[0]
        raw += len(d.decompress(memoryview(body)[40 + clen:], max_output_size=size))
print(time.perf_counter() - t0, raw)
"""


def _run(code: str, *args: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=1800)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout.strip().splitlines()[-1]


def test_bench_review_one_hour(hour_log):
    path = str(hour_log["path"])
    rows = hour_log["rows"]
    specs = channel_specs()
    arrays_gb = rows * sum(len(ch.signals) + 1 for ch in specs) * 8 / 1e9
    read_s = float(_run(_READ_BYTES, path))
    dec_s, raw = _run(_DECOMPRESS, path).split()
    dec_s = float(dec_s)
    runs = [json.loads(_run(_REVIEW, path)) for _ in range(2)]
    best = min(runs, key=lambda r: r["wall_s"])
    s = best["summary"]
    assert best["code"] == 0
    assert s["ticks"] == rows and not s["truncated"] and s["completed"]
    assert len(s["phases"]) == int(np.ceil(rows / 300000))
    assert s["timing"]["ticks"] == rows
    rss_gb = max(r["maxrss_kB"] for r in runs) * 1024 / 1e9
    RESULTS["review"] = {
        "rows": rows, "file_MB": Path(path).stat().st_size / 1e6, "raw_records_GB": int(raw) / 1e9,
        "review_wall_s": [r["wall_s"] for r in runs], "review_peak_rss_GB": rss_gb,
        "reference_read_bytes_s": read_s, "reference_read_and_decompress_s": dec_s,
        "reference_decoded_arrays_GB": arrays_gb,
        "goal": f"rig review <= {GOAL_REVIEW_S:g} s, peak RSS <= {GOAL_RSS_GB:g} GB",
    }
    print(f"\nrig review --json of {rows * DT / 3600:g} h at 1 kHz ({Path(path).stat().st_size / 1e6:.0f} MB, "
          f"{int(raw) / 1e9:.2f} GB of records): {best['wall_s']:.2f} s (runs: "
          f"{', '.join(format(r['wall_s'], '.2f') for r in runs)}; goal <= {GOAL_REVIEW_S:g} s), "
          f"peak RSS {rss_gb:.2f} GB "
          f"(goal <= {GOAL_RSS_GB:g}); references: reading the file's bytes {read_s:.2f} s, reading and "
          f"decompressing every chunk {dec_s:.2f} s, the decoded float64 arrays {arrays_gb:.2f} GB")


@pytest.fixture(scope="module", autouse=True)
def _write_results():
    yield
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "logs.json").write_text(json.dumps(RESULTS, indent=1))
