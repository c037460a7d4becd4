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
_RETRIES: list[tuple[str, str]] = []
_RETRY_PROPERTY = "host_stall_retry"


def pytest_configure(config):
    _RETRIES.clear()
    _WALL_CLOCK_RAN.clear()
    config.addinivalue_line("markers", "offline: an integration test that runs nothing against the wall clock "
                                       "(stepped clock, rig simulate, input checks, log tools)")
    config.addinivalue_line("markers", "wall_clock: an integration test not marked offline (set in "
                                       "tests/integration/conftest.py): run it with nothing else beside it")


@pytest.fixture
def host_stall_retry(request):
    """``note(why)``: a test runs its wire run again because the log shows the host stalled it; every such
    retry is counted and listed in the session's summary (so a full run says how many it needed).  A retry
    travels in the test's report (``user_properties``), so that pytest-xdist's workers report theirs too."""
    def note(why: str) -> None:
        request.node.user_properties.append((_RETRY_PROPERTY, why))
    return note


#: whether the session ran a wall-clock integration test (then the summary says how many retries, 0 too)
_WALL_CLOCK_RAN: list[bool] = []


def pytest_runtest_logreport(report):
    if report.when == "teardown":            # the test's last report: it carries every retry noted
        _RETRIES.extend((report.nodeid, why) for key, why in report.user_properties if key == _RETRY_PROPERTY)
        if "wall_clock" in report.keywords:
            _WALL_CLOCK_RAN.append(True)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not _RETRIES and not _WALL_CLOCK_RAN:
        return
    terminalreporter.write_line(f"wire runs retried after a host stall: {len(_RETRIES)}")
    for nodeid, why in _RETRIES:
        terminalreporter.write_line(f"  {nodeid}: {why}")
