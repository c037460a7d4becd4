"""The logger process: writes a run's MCAP log outside the tick.

The loop copies each tick's row into a :class:`realtime.ring_buffer.RowRing`
in shared memory; this module's child process drains the ring in blocks and
writes the row's column groups to their MCAP channels with
:class:`rig.mcap_log.LogWriter`.  Events (rare) travel through a
``multiprocessing`` queue.  The tick therefore pays one numpy copy per row and
never waits for compression or disk (FIELD_NOTES: a logger thread in the same
process costs the loop GIL hand-offs, a process fed through shared memory
does not).

Nothing is lost silently: a full ring is counted (``overflows``) on both
sides and reported in the log's ``log_stats`` metadata; a stepped run waits
for room instead.

A killed controller.  The child closes the open MCAP chunk once it spans
:data:`CHUNK_S` (0.1 s) of run time and flushes it to the OS, so a writer
killed with the controller (``kill -9`` of both) loses at most that plus the
rows still in the ring (a poll period, ~10 ms, more if the host stalls it):
the file is then *truncated* (no summary) but readable up to its last complete
chunk.  If only the parent dies the child notices within a poll period
(``os.getppid()`` changes), drains what is in the ring, writes a
``controller_lost`` event at the last row's time and finishes the file
normally -- with no ``run_end`` event, so ``rig review`` reports the run as
not completed (``completed: false``, ``truncated: false``: nothing the
controller produced is missing) and ``log_stats`` says ``orphaned``.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from realtime.ring_buffer import RowRing

POLL_S = 0.01
#: the open chunk is closed once it spans this much run time (64 KiB alone held ~0.15 s at 1 kHz
#: of the emulated stand's 21 signals; a killed logger loses at most one chunk)
CHUNK_S = 0.1
#: live traces are sent to rerun once the kept rows span this much run time [s]
LIVE_FLUSH_S = 0.5
#: sent by :meth:`LogProcess.start` and skipped by the child: the first put starts the event queue's
#: feeder thread, which must exist before the loop pins itself to its CPU (a thread inherits the
#: affinity of the thread that starts it, and the tuning moves the threads there are off that CPU)
_FEEDER_START = "feeder-start"


#: storage precisions a log may be written with (see :meth:`rig.mcap_log.LogWriter.add_channel`)
LOG_PRECISIONS = ("float32", "float64")


def default_precision(topic: str) -> str:
    """How a channel is stored unless the run asks for ``float64`` everywhere.

    Commands are stored exactly (``float64``): they are the inputs that replay and the report's model
    re-run drive the models with. Everything else -- measurements, model state, energies, timing -- as
    ``float32``: its relative rounding (<= 6e-8) is far below any transducer on a stand and below the
    resolution of every DBC signal, and it halves what a 1 kHz log costs (``t`` is always ``float64``).
    """
    return "float64" if topic == "/commands" or topic.endswith("/commands") else "float32"


@dataclass(frozen=True)
class ChannelSpec:
    """A log channel fed from columns ``start:stop`` of the row (column 0 is always t).

    ``precision`` (``"float32"``/``"float64"``) overrides :func:`default_precision`.
    """

    topic: str
    signals: tuple[tuple[str, str], ...]
    start: int
    stop: int
    precision: str | None = None


class _LiveTraces:
    """Decimated traces to rerun (a headless .rrd file and/or a gRPC viewer), sent in batches.

    Every ``decimate``-th row is kept (default 20: 50 Hz at 1 kHz) and the kept rows are sent once
    they span :data:`LIVE_FLUSH_S` of run time: one ``send_columns`` per signal per flush.  Sending each
    logger block (10 ms) as it came made one rerun chunk per signal per block, whose fixed cost (about
    1 kB) was most of the trace file -- ~100 MB per minute of a 21-signal run; batched, it is a few
    MB per minute, and the logger's CPU for the traces falls by the same factor.
    """

    def __init__(self, live: dict, channels: Sequence[ChannelSpec]):
        from foundation.analytics import disable_usage_analytics

        disable_usage_analytics()
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("rig", recording_id=live.get("recording_id"))
        if live.get("rrd"):
            self.rec.save(live["rrd"])
        elif live.get("grpc"):
            self.rec.connect_grpc(live["grpc"])
        self.every = max(1, int(live.get("decimate", 20)))
        self.flush_s = float(live.get("flush_s", LIVE_FLUSH_S))
        self.channels = [ch for ch in channels if ch.topic != "/timing"]
        self.sent = 0
        self._kept: list[np.ndarray] = []

    def block(self, rows: np.ndarray) -> None:
        """Keep the block's decimated rows; send once they span the flush interval."""
        sel = rows[(np.arange(len(rows)) + self.sent) % self.every == 0]
        self.sent += len(rows)
        if len(sel):
            self._kept.append(sel.copy())
        if self._kept and self._kept[-1][-1, 0] - self._kept[0][0, 0] >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Send the kept rows (one column batch per signal)."""
        if not self._kept:
            return
        sel = np.concatenate(self._kept)
        self._kept.clear()
        idx = [self.rr.TimeColumn("time", duration=sel[:, 0])]
        for ch in self.channels:
            for k, (name, _unit) in enumerate(ch.signals):
                self.rec.send_columns(name, indexes=idx,
                                      columns=self.rr.Scalars.columns(scalars=sel[:, ch.start + k]))

    def close(self) -> None:
        self.flush()
        self.rec.flush()
        self.rec.disconnect()


def _child(ring_name: str, path: str, channels: Sequence[ChannelSpec], metadata: dict, events,
           parent_pid: int, chunk_block: int, live: dict | None = None, precision: str | None = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from rig.mcap_log import LogWriter

    ring = RowRing(name=ring_name)
    traces = _LiveTraces(live, channels) if live else None
    rows_written = 0
    t_last = 0.0
    with LogWriter(path, profile="rig", chunk_duration_s=CHUNK_S) as w:
        ring._hdr[7] = 1                # spare header word: the child is up (imports done, file open)
        for name, data in metadata.items():
            w.add_metadata(name, data)
        for ch in channels:
            w.add_channel(ch.topic, list(ch.signals),
                          precision=precision or ch.precision or default_precision(ch.topic))

        done = False

        def drain_events(block_s: float = 0.0) -> None:
            nonlocal done
            while not done:
                try:
                    ev = events.get(timeout=block_s) if block_s else events.get_nowait()
                except queue.Empty:
                    return
                if ev is None:          # the parent's last word: every event is in
                    done = True
                    return
                if ev == _FEEDER_START:
                    continue
                w.write_event(*ev)

        while True:
            rows = ring.pop_all(limit=chunk_block)
            if len(rows):
                t = rows[:, 0]
                for ch in channels:
                    w.write_block(ch.topic, t, rows[:, ch.start:ch.stop])
                rows_written += len(rows)
                t_last = float(t[-1])
                if traces is not None:
                    traces.block(rows)
            drain_events()
            if len(rows) == 0:
                orphan = os.getppid() != parent_pid
                if (ring.closed or orphan) and ring.pending == 0:
                    break
                time.sleep(POLL_S)
        orphaned = os.getppid() != parent_pid
        if not orphaned:
            drain_events(block_s=5.0)   # events still in the queue's pipe
        elif not done:                  # the parent died (kill -9?) before its last word
            w.write_event(t_last, "controller_lost",
                          f"the controller (pid {parent_pid}) died before the run ended; the logger wrote "
                          f"every row it had and closed the log", {"rows_written": float(rows_written)})
        w.add_metadata("log_stats", {"rows_written": str(rows_written), "ring_overflows": str(ring.overflows),
                                     "ring_capacity": str(ring.capacity), "orphaned": str(orphaned)})
    if traces is not None:
        traces.close()
    ring.release()
    if traces is None:
        # The file is complete and closed.  A spawned child would now run the
        # interpreter's teardown (numba/LLVM among it), about 0.14 s that the
        # parent's close() waits for; nothing of ours needs it.  With live
        # traces rerun's own threads get their normal shutdown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


class LogProcess:
    """A child process writing one MCAP file from rows pushed by the loop.

    Args:
        path: the MCAP file.
        channels: how the row's columns map onto channels.
        width: floats per row.
        metadata: MCAP metadata records written first (name -> {str: str}).
        capacity: rows the ring holds (default 20 s at 1 kHz).
        precision: ``"float64"`` stores every channel exactly (default: :func:`default_precision`).
        live: decimated live traces to rerun from the logger process:
            ``{"rrd": path}`` (headless file) or ``{"grpc": url}`` (a viewer,
            e.g. ``rerun --serve-grpc --bind 127.0.0.1``), ``"decimate"``
            (every Nth row, default 20: 50 Hz at 1 kHz).
    """

    def __init__(self, path: str | Path, channels: Sequence[ChannelSpec], width: int,
                 metadata: dict[str, dict[str, str]] | None = None, capacity: int = 20000,
                 live: dict | None = None, precision: str | None = None):
        if precision not in (None, *LOG_PRECISIONS):
            raise ValueError(f"log precision must be one of {LOG_PRECISIONS}, got {precision!r}")
        self.path = Path(path)
        self.ring = RowRing(width, capacity)
        ctx = mp.get_context("spawn")
        self._events = ctx.Queue()
        self._proc = ctx.Process(
            target=_child, name="rig-logger", daemon=False,
            args=(self.ring.name, str(self.path), tuple(channels), dict(metadata or {}), self._events,
                  os.getpid(), 2000, live, precision))
        self._closed = False

    def start(self, wait_s: float = 30.0) -> "LogProcess":
        """Start the child and wait until it has its imports done and the file open.

        A real-time loop must not start while the child is still importing:
        on a 2-core machine that takes the loop's CPU for a few hundred ms.
        """
        self._proc.start()
        deadline = time.monotonic() + wait_s
        while self.ring._hdr[7] == 0:
            if not self._proc.is_alive():
                raise RuntimeError(f"logger process for {self.path} failed to start "
                                   f"(exit code {self._proc.exitcode})")
            if time.monotonic() > deadline:
                raise RuntimeError(f"logger process for {self.path} did not start in {wait_s} s")
            time.sleep(0.005)
        self._events.put(_FEEDER_START)
        return self

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def push(self, row: np.ndarray) -> bool:
        """Queue one row (real-time side: never waits; a full ring is counted)."""
        return self.ring.push(row)

    def push_block_wait(self, rows: np.ndarray) -> None:
        """Queue rows, waiting for room (stepped runs: nothing may be dropped)."""
        done = 0
        while done < len(rows):
            k = self.ring.push_block(rows[done:], count_overflow=False)
            done += k
            if done < len(rows):
                if not self._proc.is_alive():
                    raise RuntimeError(f"logger process for {self.path} died")
                time.sleep(POLL_S / 2)

    def event(self, t: float, kind: str, message: str, values: dict[str, float] | None = None) -> None:
        self._events.put((float(t), kind, message, dict(values or {})))

    @property
    def overflows(self) -> int:
        return self.ring.overflows

    def close(self, timeout: float = 60.0) -> None:
        """Finish: the child drains the ring, writes the statistics and closes the file."""
        if self._closed:
            return
        self._closed = True
        self._events.put(None)
        self.ring.close()
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5)
            raise RuntimeError(f"logger process for {self.path} did not finish in {timeout} s")
        self._events.close()
        self.ring.release()
        if self._proc.exitcode != 0:
            raise RuntimeError(f"logger process for {self.path} failed (exit code {self._proc.exitcode})")

    def __enter__(self) -> "LogProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
