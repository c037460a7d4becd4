"""The floor of a tick's I/O on this host (``make bench``; nothing is asserted about time).

``tick_floor.c`` does in C what the loop's tick does on the wire and nothing else: sleep to an
absolute 1 ms deadline, drain a UNIX datagram socket without waiting, send one datagram to a peer
(which waits in ``recv`` for it, as the emulator does, or sends on its own schedule).  Its work per
tick is the reference for ``timing/work_us``: what is left above it is the loop's own code.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).parent
TICKS = int(os.environ.get("RIG_BENCH_FLOOR_TICKS", "20000"))


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")
def test_bench_the_floor_of_a_ticks_io(tmp_path):
    exe = tmp_path / "tick_floor"
    subprocess.run(["cc", "-O2", "-o", str(exe), str(HERE / "tick_floor.c")], check=True)
    for label, env in (("peer on its own schedule", {}), ("peer waiting in recv (the emulator)", {"WAKE": "1"})):
        out = subprocess.run([str(exe), str(TICKS)], env={**os.environ, **env}, capture_output=True, text=True,
                             check=True, timeout=TICKS / 1000 + 60).stdout.strip()
        print(f"tick I/O floor in C, {label}: {out}")
