"""Test-wide isolation: the safe-stop latches of ``rig run`` (rig/safe_stop.py) go to a temporary state
directory, per test, so a test that trips a stand does not latch it for the next one (or for the user)."""
from __future__ import annotations

import os
import tempfile

import pytest

os.environ["RIG_STATE_DIR"] = tempfile.mkdtemp(prefix="rig-test-state-")   # module-scoped fixtures too


@pytest.fixture(autouse=True)
def _isolated_latches(tmp_path, monkeypatch):
    monkeypatch.setenv("RIG_STATE_DIR", str(tmp_path / "rig-state"))


# ------------------------------------------------------------------ retries after a host stall
#: (test id, why) of every wire run a test ran again because the host stalled it (reported at the end)
_RETRIES = pytest.StashKey[list]()


def pytest_configure(config):
    config.stash[_RETRIES] = []


@pytest.fixture
def host_stall_retry(request):
    """``note(why)``: a test runs its wire run again because the log shows the host stalled it; every such
    retry is counted and listed in the session's summary (so a full run says how many it needed)."""
    def note(why: str) -> None:
        request.config.stash[_RETRIES].append((request.node.nodeid, why))
    return note


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    retries = config.stash.get(_RETRIES, [])
    if not retries and not any("integration" in str(a) for a in config.args):
        return
    terminalreporter.write_line(f"wire runs retried after a host stall: {len(retries)}")
    for nodeid, why in retries:
        terminalreporter.write_line(f"  {nodeid}: {why}")
