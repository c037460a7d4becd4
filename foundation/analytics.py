"""Usage analytics of the libraries the project starts: off, in this process and every child.

rerun-sdk 0.46 turns its usage analytics off when ``CI`` is set; it does not
read ``RERUN_DISABLE_ANALYTICS`` (kept: the project's documented name for the
switch).  :func:`disable_usage_analytics` is called by ``rig`` at start, by the
logger before it imports rerun, and before the project starts any process
(:mod:`drivers.wire_io_process`, :mod:`sim_hw.launcher`, the sweep's workers),
so every child inherits it.  A variable already set is left as it is.
"""
from __future__ import annotations

import os
from typing import Any

__all__ = ["ANALYTICS_OFF_ENV", "disable_usage_analytics"]

ANALYTICS_OFF_ENV = {"RERUN_DISABLE_ANALYTICS": "1", "CI": "1"}


def disable_usage_analytics(environ: Any = None) -> None:
    """Set :data:`ANALYTICS_OFF_ENV` in ``environ`` (default ``os.environ``) where not set already."""
    env = os.environ if environ is None else environ
    for key, value in ANALYTICS_OFF_ENV.items():
        env.setdefault(key, value)
