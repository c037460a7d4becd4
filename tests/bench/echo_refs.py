"""Same-run references of the echo benchmark: bare ping-pongs between two processes.

* :func:`unix_pingpong` -- one 84-byte datagram (a ``rig_unix`` record) to a child process that sends
  it straight back, on UNIX datagram sockets: what a CAN frame through another process costs at the
  least on this host.
* :func:`tcp_pingpong` -- ``request`` bytes to a child process over TCP on 127.0.0.1 (TCP_NODELAY on
  both ends), ``reply`` bytes back: what one Modbus TCP request costs at the least.

Both children are plain Python (blocking ``recv``), started fresh; the parent waits in a blocking
``recv`` too.  Times are per round trip [s], from before the send to after the answer was read.
"""
from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import tempfile
import time

__all__ = ["unix_pingpong", "tcp_pingpong", "stats_us", "random_phase"]

_UNIX_CHILD = r"""
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
s.bind(sys.argv[1])
print("ready", flush=True)
while True:
    data, addr = s.recvfrom(2048)
    if data == b"stop":
        break
    s.sendto(data, addr)
"""

_TCP_CHILD = r"""
import socket, sys
n_reply = int(sys.argv[1])
srv = socket.socket()
srv.bind(("127.0.0.1", 0))
srv.listen(1)
print(srv.getsockname()[1], flush=True)
c, _ = srv.accept()
c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
reply = bytes(n_reply)
while True:
    data = c.recv(4096)
    if not data:
        break
    c.sendall(reply)
"""


def stats_us(times_s: list[float]) -> dict:
    """p1, p50, p99 [µs] and count of times [s]."""
    xs = sorted(times_s)
    if not xs:
        return {"p1": None, "p50": None, "p99": None, "n": 0}

    def q(p: float) -> float:
        return xs[min(len(xs) - 1, int(round(p / 100 * (len(xs) - 1))))] * 1e6
    return {"p1": q(1), "p50": q(50), "p99": q(99), "n": len(xs)}


def random_phase(rng: random.Random, tick_s: float = 1e-3) -> None:
    """Sleep a uniform part of a tick, so requests do not lock onto the emulator's tick."""
    time.sleep(rng.uniform(0.0, tick_s))


def unix_pingpong(n: int, size: int = 84, seed: int = 1) -> list[float]:
    """``n`` round trips of a ``size``-byte datagram through a child process (random phase) [s]."""
    d = tempfile.mkdtemp(prefix="rig-echo-ref-")
    there, here = os.path.join(d, "child.sock"), os.path.join(d, "parent.sock")
    child = subprocess.Popen([sys.executable, "-c", _UNIX_CHILD, there], stdout=subprocess.PIPE, text=True)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        child.stdout.readline()
        s.bind(here)
        s.connect(there)
        payload, rng, out = bytes(size), random.Random(seed), []
        for _ in range(n):
            random_phase(rng)
            t0 = time.perf_counter()
            s.send(payload)
            s.recv(2048)
            out.append(time.perf_counter() - t0)
        s.send(b"stop")
        child.wait(5)
        return out
    finally:
        s.close()
        if child.poll() is None:
            child.kill()
            child.wait(5)
        for p in (there, here):
            if os.path.exists(p):
                os.unlink(p)
        os.rmdir(d)


def tcp_pingpong(n: int, request: int = 12, reply: int = 12, seed: int = 2) -> list[float]:
    """``n`` round trips of ``request`` bytes out, ``reply`` bytes back over loopback TCP [s]."""
    child = subprocess.Popen([sys.executable, "-c", _TCP_CHILD, str(reply)], stdout=subprocess.PIPE, text=True)
    try:
        port = int(child.stdout.readline())
        s = socket.create_connection(("127.0.0.1", port))
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        payload, rng, out = bytes(request), random.Random(seed), []
        for _ in range(n):
            random_phase(rng)
            t0 = time.perf_counter()
            s.sendall(payload)
            got = 0
            while got < reply:
                got += len(s.recv(4096))
            out.append(time.perf_counter() - t0)
        s.close()
        child.wait(5)
        return out
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(5)
