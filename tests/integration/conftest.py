"""The integration tests in two kinds: ``offline`` and ``wall_clock``.

A test marked ``offline`` runs nothing against the wall clock: stepped-clock runs, ``rig simulate``,
input checks, the log tools.  Every other integration test gets the marker ``wall_clock`` here: it
runs the emulator or a run on the wall clock, whose deadlines a busy host makes it miss.

``make test`` runs the offline ones on two processes beside the unit tests (``-m "not wall_clock"``),
each offline module in one xdist group so that its module fixtures are built once, and then the
wall-clock ones one at a time with nothing else of the test run beside them (``-m wall_clock``).
``pytest tests/integration`` runs both kinds, in order, serially.
"""
from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config, items):
    for item in items:                      # the session's items: the unit tests' too, when run together
        if HERE not in item.path.resolve().parents:
            continue
        if item.get_closest_marker("offline"):
            item.add_marker(pytest.mark.xdist_group(f"offline:{item.module.__name__}"))
        else:
            item.add_marker(pytest.mark.wall_clock)
