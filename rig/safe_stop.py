"""The safe stop: its cause (:class:`Trip`), the wait for the flywheels, and the latch that outlives the run.

The sequence (run by :func:`rig.run.run_cyclogram` when the supervisor's
level reaches "safe stop", or the stand reports its own):

1. **commands** — :meth:`drivers.stand.Stand.deactivate`: displacement to
   minimum, relief valve 13 open (vented), EM disabled, heartbeat stopped;
   event ``safe_stop`` with the cause and the values behind it;
2. **wait** — the loop keeps reading and logging at its tick until every
   flywheel is below ``safe_speed_rpm`` (the EM shaft with KES2, KES1; the
   stand file's ``limits.safe_speed_rpm``, default :data:`SAFE_SPEED_RPM`),
   then event ``safe``; after ``safe_wait_max_s`` without reaching it, event
   ``safe_stop_timeout`` with the speeds (the stand is left in its safe
   state, still turning — the operator must know); a stale measurement
   during the wait means the speeds are unknown: event ``safe_unconfirmed``;
3. **latch** — for a real-time stand (``emulated`` or ``lab``) the trip is
   written to ``<state dir>/latch-<kind>-<stand>.json``; ``rig run`` refuses
   that stand (exit code 3) until ``rig reset --ack TEXT`` clears it.  Every
   latch and every acknowledgement is appended to ``<state dir>/latch_history.jsonl``
   (nothing is lost).  The state dir is ``$RIG_STATE_DIR``, else
   ``$XDG_STATE_HOME/rig``, else ``~/.local/state/rig``.  The in-process
   model (``--fast``) is not latched: there is nothing to protect.

Within a run the supervisor's safe-stop level latches too: a violation that
clears does not resume the cyclogram.
"""
from __future__ import annotations

import getpass
import json
import os
import socket
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from foundation.errors import DriverError

__all__ = ["Trip", "SAFE_SPEED_RPM", "SAFE_WAIT_MAX_S", "state_dir", "Latch", "LatchedError"]

#: below this every flywheel counts as safe [rpm] (the stand file's limits.safe_speed_rpm overrides)
SAFE_SPEED_RPM = 100.0
#: the longest the sequence waits for the flywheels [s] (KES1 coasts from 3000 rpm in ~30 min)
SAFE_WAIT_MAX_S = 2400.0


@dataclass
class Trip:
    """Why the run stopped."""

    cause: str
    values: dict[str, float] = field(default_factory=dict)


def state_dir() -> Path:
    """Where latches live (see the module docstring)."""
    if os.environ.get("RIG_STATE_DIR"):
        return Path(os.environ["RIG_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "rig"


class LatchedError(DriverError):
    """``rig run`` refused: the stand's last run ended in a safe stop that nobody acknowledged."""


class Latch:
    """The persistent safe-stop latch of one stand (``kind``: ``emulated`` or ``lab``)."""

    def __init__(self, kind: str, stand: str):
        self.key = f"{kind}-{stand}"
        self.dir = state_dir()
        self.path = self.dir / f"latch-{self.key}.json"

    def get(self) -> dict | None:
        """The latched trip, or None."""
        try:
            return json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:     # unreadable: stay latched, say why
            return {"cause": f"unreadable latch file ({exc})", "log": "?", "utc": "?"}

    def set(self, trip: Trip, log_path: str | Path) -> None:
        """Latch ``trip`` (atomically) and append it to the history."""
        rec = {"event": "latched", "stand": self.key, "cause": trip.cause,
               "values": {k: float(v) for k, v in trip.values.items()}, "log": str(log_path),
               "utc": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(rec, allow_nan=True), encoding="utf-8")
        tmp.replace(self.path)
        self._history(rec)

    def check(self) -> None:
        """Raise :class:`LatchedError` while latched."""
        rec = self.get()
        if rec is not None:
            raise LatchedError(f"the {self.key} stand is latched by a safe stop: {rec.get('cause')} "
                               f"({rec.get('utc')}, log {rec.get('log')}); check the stand, then "
                               f"`rig reset --ack \"what you checked\"` (latch file {self.path})")

    def clear(self, ack: str) -> dict | None:
        """Clear the latch with the operator's acknowledgement; return what was latched (None: nothing)."""
        rec = self.get()
        if rec is None:
            return None
        self._history({"event": "acknowledged", "stand": self.key, "cause": rec.get("cause"), "ack": ack,
                       "user": getpass.getuser(), "host": socket.gethostname(),
                       "utc": datetime.now(timezone.utc).isoformat(timespec="seconds")})
        self.path.unlink(missing_ok=True)
        return rec

    def _history(self, rec: dict) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        with open(self.dir / "latch_history.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(rec, allow_nan=True) + "\n")
            f.flush()
            os.fsync(f.fileno())


def wait_speeds(m, safe_w: float) -> tuple[bool, dict[str, float]]:
    """Whether every flywheel speed in ``m`` is below ``safe_w`` [rad/s], and the speeds."""
    names = [n for n in ("em/speed", "kes1/speed", "kes2/speed", "kes/speed") if n in m.table.index]
    speeds = {n: float(m[n]) for n in names}
    return all(abs(v) < safe_w for v in speeds.values()), speeds
