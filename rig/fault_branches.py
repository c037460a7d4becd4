"""One run per moment of the fault campaign, branched into one process per fault at the moment.

Every case of a moment runs the same cyclogram, without a fault, up to the
moment; a scheduled fault touches nothing before its time (the schedule is
looked at when the stand reads: :meth:`sim_hw.stepped_stand.SteppedFaultStand.inject`).
So the run before the moment is run once: when the stand's run time reaches
the moment, :class:`BranchingStand` forks one child per further fault
(``os.fork``: the whole state -- stand, model, supervisor, cyclogram, clock --
is copied as it is), each branch schedules its own fault for that moment and
runs on; the first fault stays with the parent.  A branch sends its case back
through a pipe as JSON and ends with ``os._exit`` (it never returns into the
caller's code).  The result equals a fresh run of each case: a test runs both
(tests/integration/test_fault_campaign.py).

Only for runs without a log (a log process cannot be forked with its run) and
where ``os.fork`` exists; :func:`rig.fault_campaign.run_campaign` runs the cases
one by one otherwise.
"""
from __future__ import annotations

import json
import os
import traceback
from typing import Any, Callable

from sim_hw.stepped_stand import SteppedFaultStand

__all__ = ["BranchingStand", "FORK_AVAILABLE", "finish_branch", "collect_branches"]

FORK_AVAILABLE = hasattr(os, "fork")


class BranchingStand(SteppedFaultStand):
    """A stepped fault stand that branches at run time ``t_fault`` [s], one process per fault of ``faults``
    (``(label, kind, target, value)`` each); :attr:`branch` is the index of this process's fault."""

    def __init__(self, cfg, t_fault: float, faults: list[tuple]) -> None:
        super().__init__(cfg)
        self.t_branch = float(t_fault)
        self.branch_faults = list(faults)
        self.branch: int | None = None
        self.children: list[tuple[int, int, int]] = []     # (pid, read end of its pipe, fault index)
        self.result_fd: int | None = None

    def _read(self, t: float, period: float):
        if self.branch is None and t >= self.t_branch - 1e-9:
            self._fork()
        return super()._read(t, period)

    def _fork(self) -> None:
        self.branch = 0
        for i in range(1, len(self.branch_faults)):
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:                                    # the branch of fault i
                os.close(r)
                for _pid, fd, _i in self.children:
                    os.close(fd)
                self.children, self.branch, self.result_fd = [], i, w
                break
            os.close(w)
            self.children.append((pid, r, i))
        _label, kind, target, value = self.branch_faults[self.branch]
        self.inject(self.t_branch, kind, target, value)


def finish_branch(stand: BranchingStand, make_result: Callable[[], Any]) -> None:
    """In a forked branch: send ``make_result()`` (JSON-able) to the parent and end the process; in the
    parent (or when the run ended before the moment: no branches) return at once."""
    if stand.result_fd is None:
        return
    code = 0
    try:
        doc = {"ok": True, "result": make_result()}
    except BaseException:                                   # noqa: BLE001 - the parent reports it
        doc, code = {"ok": False, "error": traceback.format_exc()}, 1
    with os.fdopen(stand.result_fd, "w") as fh:
        fh.write(json.dumps(doc))
    os._exit(code)


def collect_branches(stand: BranchingStand) -> dict[int, Any]:
    """The parent's side: fault index -> the result each branch sent (waits for every child).

    Raises:
        RuntimeError: A branch failed or died without a result (its traceback or exit status).
    """
    out: dict[int, Any] = {}
    errors = []
    for pid, fd, i in stand.children:
        with os.fdopen(fd) as fh:
            text = fh.read()
        _pid, status = os.waitpid(pid, 0)
        try:
            doc = json.loads(text)
        except ValueError:
            errors.append(f"fault {stand.branch_faults[i][0]}: the branch (pid {pid}) died, wait status {status}")
            continue
        if doc["ok"]:
            out[i] = doc["result"]
        else:
            errors.append(f"fault {stand.branch_faults[i][0]}: {doc['error']}")
    stand.children = []
    if errors:
        raise RuntimeError("fault campaign branches failed:\n" + "\n".join(errors))
    return out
