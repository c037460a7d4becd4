"""Benchmarks of the stand model (``make bench``; not part of ``make test``).

* one 1 ms tick of the full model (ROS2, 4 substeps, Jacobian once per tick)
  compiled by numba — called from Python per tick (the wall-clock loop's use)
  and inside the compiled tick loop (the stepped clock's use) — against the
  very same kernel run as plain Python/numpy in the same process (every
  ``@njit`` function of the kernel swapped for its ``py_func``);
* the offline speed of the whole Section 5.1 experiment: simulated seconds per
  wall second, for the physics and cyclogram alone and end to end with the
  MCAP log written.

Figures are printed and written to ``out/bench/stand.json``.  Timing is
reported, never asserted (this machine class stalls for up to 200 ms); the
tests assert only that the compiled and the plain-Python kernels agree.
"""
from __future__ import annotations

import contextlib
import json
import statistics
import time
from pathlib import Path

import numpy as np
import pytest

import models.stand_a7v as m
import models.stand_a7v_jacobian as jac_mod
import models.stand_a7v_ros2 as ros2
from models.stand_model import StandModel
from rig.mcap_log import read_log
from rig.simulate import load_stand, simulate

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
CYCLOGRAM = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"
OUT = ROOT / "out" / "bench"
RESULTS: dict = {}


@contextlib.contextmanager
def plain_python_kernel():
    """Swap every compiled function the step kernel calls for its Python original."""
    saved = []
    for mod in (m, ros2, jac_mod):
        for n in dir(mod):
            f = getattr(mod, n)
            if hasattr(f, "py_func") and not (mod is ros2 and n == "step"):
                saved.append((mod, n, f))
    try:
        for mod, n, f in saved:
            setattr(mod, n, f.py_func)
        yield ros2.step.py_func
    finally:
        for mod, n, f in saved:
            setattr(mod, n, f)


def _state():
    """A mid-regime-A state: constant-pressure stage, valve near null."""
    y = np.array([1.4676e-3, 0.0, 0.015, 0.0, 1.0e6, 25e5, 163.0, 80.0])
    u = np.zeros(m.N_INPUTS)
    u[m.U_EM_ENABLE], u[m.U_DISP_SET], u[m.U_RELIEF_ACTIVE], u[m.U_RELIEF_SET], u[m.U_PX06] = 1, 1, 1, 50e5, 1
    return y, u


def _time_per_call(fn, n, repeat=5):
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _i in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n)
    return statistics.median(runs)


def test_bench_one_tick_numba_vs_plain_python():
    cfg = load_stand(STAND)
    model = StandModel(cfg)
    p, sub, je = model.params, cfg.numerics.substeps_per_tick, cfg.numerics.jacobian_every_substeps
    y, u = _state()
    acc, work = m.make_acc(p), ros2.make_work()
    ros2.step(y, u, p, 1e-3, sub, acc, work, je)          # compile / load from cache
    y_nb, acc_nb = y.copy(), acc.copy()
    t_numba = _time_per_call(lambda: ros2.step(y_nb, u, p, 1e-3, sub, acc_nb, work, je), 20000)
    y_py, acc_py = y.copy(), acc.copy()
    with plain_python_kernel() as step_py:
        t_py = _time_per_call(lambda: step_py(y_py, u, p, 1e-3, sub, acc_py, work, je), 100, repeat=3)
        # same kernel, same arithmetic: 10 ticks from the same state agree
        ya, yb = y.copy(), y.copy()
        aa, ab = m.make_acc(p), m.make_acc(p)
        for _ in range(10):
            step_py(ya, u, p, 1e-3, sub, aa, work, je)
    for _ in range(10):
        ros2.step(yb, u, p, 1e-3, sub, ab, work, je)
    np.testing.assert_allclose(ya, yb, rtol=1e-9, atol=1e-12)
    # inside the compiled tick loop (stepped clock), per tick including the
    # simplified model and the log row
    out = np.zeros((20000, len(model.initial_row())))
    model.set_command("em/enable", 1.0)
    model.advance(100, out)
    t0 = time.perf_counter()
    model.advance(20000, out)
    t_loop = (time.perf_counter() - t0) / 20000
    RESULTS["tick"] = {
        "numba_per_call_us": t_numba * 1e6, "plain_python_per_call_us": t_py * 1e6,
        "speedup": t_py / t_numba, "numba_in_compiled_loop_us": t_loop * 1e6,
        "goal": "one tick <= 5 us, >= 100x faster than plain Python",
    }
    print(f"\none 1 ms tick, full model (ROS2 x{sub}): numba {t_numba * 1e6:.2f} us per call from Python, "
          f"{t_loop * 1e6:.2f} us inside the compiled loop; plain Python {t_py * 1e6:.0f} us "
          f"-> {t_py / t_numba:.0f}x")


def test_bench_whole_experiment_offline_speed(tmp_path):
    res = simulate(CYCLOGRAM, tmp_path / "run.mcap")          # warm (compiled, cached)
    res = simulate(CYCLOGRAM, tmp_path / "run2.mcap")
    log = read_log(res.log_path)
    physics_s = float(log.channels["/timing"]["timing/work_us"].sum() * 1e-6)
    size_mb = res.log_path.stat().st_size / 1e6
    RESULTS["experiment"] = {
        "simulated_s": res.sim_time_s, "wall_s": res.wall_time_s, "physics_wall_s": physics_s,
        "realtime_factor_end_to_end": res.sim_time_s / res.wall_time_s,
        "realtime_factor_physics": res.sim_time_s / physics_s,
        "log_MB": size_mb, "log_MB_per_min": size_mb / (res.sim_time_s / 60),
        "goal": ">= 200x real time",
    }
    print(f"\nwhole experiment: {res.sim_time_s:.1f} s simulated; physics + cyclogram {physics_s:.3f} s "
          f"({res.sim_time_s / physics_s:.0f}x real time); end to end with the MCAP log "
          f"{res.wall_time_s:.3f} s ({res.sim_time_s / res.wall_time_s:.0f}x); log {size_mb:.1f} MB")
    assert res.ok


@pytest.fixture(scope="module", autouse=True)
def _write_results():
    yield
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "stand.json").write_text(json.dumps(RESULTS, indent=1))
