"""Run ``make demo`` N times in a row and report trips, wall time, CPU and console lines per run.

    .venv/bin/python tests/bench/demo_repeat.py 10            # the project's numba cache, as a user has it
    .venv/bin/python tests/bench/demo_repeat.py 3 --cold     # an empty numba cache for every run

A run "trips" when its exit code is not 0 or its console says ``TRIPPED``.  CPU is the sum over every
process of the run (user + system, from /proc of the process tree, sampled every second after 15 s), as
a fraction of one core over the steady window.  Writes ``out/bench/demo_repeat.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from bench_util import TreeSampler  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def one_demo(cold: bool, index: int) -> dict:
    env = dict(os.environ)
    cache = None
    if cold:
        cache = tempfile.mkdtemp(prefix="rig-numba-")
        env["NUMBA_CACHE_DIR"] = cache
    out = Path(tempfile.mkdtemp(prefix="rig-demo-"))
    t0 = time.monotonic()
    proc = subprocess.Popen(["make", "demo", f"OUT={out}"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    sampler = TreeSampler(proc.pid).start()
    try:
        console, _ = proc.communicate(timeout=1800)
    finally:
        sampler.stop()
    wall = time.monotonic() - t0
    shares = sampler.shares()
    tripped = proc.returncode != 0 or "TRIPPED" in console
    res = {"run": index, "exit_code": proc.returncode, "tripped": tripped, "wall_s": round(wall, 1),
           "cpu_cores": {k: round(v, 3) for k, v in shares.items()}, "console_lines": len(console.splitlines()),
           "last_lines": console.splitlines()[-3:]}
    shutil.rmtree(out, ignore_errors=True)
    if cache:
        shutil.rmtree(cache, ignore_errors=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", type=int, nargs="?", default=10)
    ap.add_argument("--cold", action="store_true", help="an empty numba cache for every run")
    args = ap.parse_args()
    results = []
    for i in range(1, args.runs + 1):
        r = one_demo(args.cold, i)
        results.append(r)
        print(f"demo {i}/{args.runs}: exit {r['exit_code']}{' TRIPPED' if r['tripped'] else ''}, "
              f"{r['wall_s']:.0f} s, CPU {r['cpu_cores'].get('total', 0):.2f} core "
              f"({', '.join(f'{k} {v:.2f}' for k, v in r['cpu_cores'].items() if k != 'total')}), "
              f"{r['console_lines']} console lines", flush=True)
    summary = {"runs": args.runs, "cold_cache": args.cold, "trips": sum(r["tripped"] for r in results),
               "wall_s_max": max(r["wall_s"] for r in results),
               "console_lines_max": max(r["console_lines"] for r in results), "results": results}
    (ROOT / "out" / "bench").mkdir(parents=True, exist_ok=True)
    (ROOT / "out" / "bench" / "demo_repeat.json").write_text(json.dumps(summary, indent=1))
    print(f"{summary['trips']} trip(s) in {args.runs} runs; longest {summary['wall_s_max']:.0f} s; "
          f"at most {summary['console_lines_max']} console lines")
    return 1 if summary["trips"] else 0


if __name__ == "__main__":
    sys.exit(main())
