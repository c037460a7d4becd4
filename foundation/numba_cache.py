"""Numba's on-disk cache, keyed by the project's sources.

numba's ``cache=True`` checks only the source file of the function it loads:
a kernel that calls (or inlines) a function from another module is loaded
from the cache even after that other module changed.  After an edit or an
upgrade, the stale machine code then runs with new data layouts, which gives
wrong numbers or corrupts memory (seen here: "double free or corruption"
after the ROS2 scratch buffer changed shape).

:func:`configure` therefore points numba at a cache directory named after a
hash of every Python source of the seven packages (``rig-<sha256[:16]>``
under ``$NUMBA_CACHE_DIR``, or under ``$XDG_CACHE_HOME/rig/numba``, default
``~/.cache/rig/numba``, when that is not set; if that cannot be created,
numba's own default stays).  Any change of the sources gives a fresh
directory, so nothing stale is ever loaded; unchanged sources reuse their
cache.  It runs from every
package's ``__init__``, before the first ``@njit(cache=True)`` is decorated,
costs about a millisecond, and exports the directory so child processes use
the same one.  Directories of other source versions are left in place (other
checkouts may share the base); ``make clean`` removes the repository's.
"""
from __future__ import annotations

import functools
import hashlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("foundation", "models", "realtime", "rig", "sim_hw", "drivers", "stands")
PREFIX = "rig-"


@functools.lru_cache(maxsize=1)
def source_key() -> str:
    """sha256 over the relative paths and bytes of every ``.py`` file of :data:`PACKAGES`, 16 hex digits."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(b"\0")
            h.update(f.read_bytes())
            h.update(b"\0")
    return h.hexdigest()[:16]


def configure() -> str:
    """Point numba (and child processes) at the cache directory of these sources; returns it ("" if none)."""
    key = PREFIX + source_key()
    current = os.environ.get("NUMBA_CACHE_DIR", "")
    if Path(current).name == key:
        target = current
    else:
        if current:
            base = Path(current)
        else:
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rig" / "numba"
            try:
                base.mkdir(parents=True, exist_ok=True)
            except OSError:              # nowhere to write: numba's own choice (and its limits)
                return ""
        target = str(base / key)
        os.environ["NUMBA_CACHE_DIR"] = target
    cfg = sys.modules.get("numba.core.config")
    if cfg is not None:                      # numba imported already: it read the variable then
        cfg.CACHE_DIR = target
    return target
