"""The grid sweep runner (rig.sweep_runner): local processes, Dask, errors.

The cell functions are at module level so the spawned workers can import
them.  No test asserts timing: the sleeping cell only makes the parallel
paths overlap work, its result is checked like any other.
"""
import functools
import os
import sys
import time
from pathlib import Path

import pytest

from foundation.errors import ConfigError
from rig.sweep_runner import LOCAL_DASK, SweepCellError, run_grid

# The workers (spawned processes, Dask worker processes) import this module by
# its name under pytest's importlib mode ("tests.unit.rig.test_sweep_runner");
# that needs the checkout root on sys.path, which spawned children inherit.
_ROOT = str(Path(__file__).resolve().parents[3])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

ROWS = [0, 1, 2, 3]
COLS = [0, 1, 2]
EXPECTED = [[r * 10 + c for c in COLS] for r in ROWS]


def linear_cell(row, col):
    return row * 10 + col


def slow_cell(row, col):
    time.sleep(0.05)
    return row * 10 + col, os.getpid()


def failing_cell(row, col):
    if (row, col) == (2, 1):
        raise ValueError(f"bad cell {row}/{col}")
    return row * 10 + col


class Unpicklable(Exception):
    def __init__(self, a, b):  # pickling re-calls __init__ with one arg: fails on load
        super().__init__(f"{a}-{b}")


def unpicklable_failing_cell(row, col):
    raise Unpicklable(row, col)


def scaled_cell(row, col, *, scale):
    return scale * (row * 10 + col)


@pytest.fixture(scope="module")
def dask_address():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0")
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def test_inline_single_worker():
    assert run_grid(linear_cell, ROWS, COLS, workers=1, progress=False) == EXPECTED


def test_local_processes_give_the_grid_in_order():
    assert run_grid(linear_cell, ROWS, COLS, workers=2, progress=False) == EXPECTED


def test_local_processes_with_a_slow_cell_run_in_worker_processes():
    res = run_grid(slow_cell, ROWS, COLS, workers=2, progress=False)
    assert [[v for v, _ in row] for row in res] == EXPECTED
    pids = {pid for row in res for _, pid in row}
    assert os.getpid() not in pids
    # one task per row: every cell of a row ran in the same process
    assert all(len({pid for _, pid in row}) == 1 for row in res)


def test_partial_binds_parameters():
    res = run_grid(functools.partial(scaled_cell, scale=2), ROWS, COLS, workers=2, progress=False)
    assert res == [[2 * v for v in row] for row in EXPECTED]


def test_local_dask_equals_local_processes():
    pytest.importorskip("distributed")
    res = run_grid(slow_cell, ROWS, COLS, workers=2, scheduler=LOCAL_DASK, progress=False)
    assert [[v for v, _ in row] for row in res] == EXPECTED
    assert os.getpid() not in {pid for row in res for _, pid in row}


def test_dask_address_equals_local_processes(dask_address):
    assert dask_address.startswith("tcp://127.0.0.1:")
    local = run_grid(linear_cell, ROWS, COLS, workers=2, progress=False)
    remote = run_grid(linear_cell, ROWS, COLS, scheduler=dask_address, progress=False)
    assert remote == local == EXPECTED
    res = run_grid(slow_cell, ROWS, COLS, scheduler=dask_address, progress=False)
    assert [[v for v, _ in row] for row in res] == EXPECTED


@pytest.mark.parametrize("mode", ["inline", "processes"])
def test_cell_error_names_its_coordinates(mode):
    workers = 1 if mode == "inline" else 2
    with pytest.raises(SweepCellError) as err:
        run_grid(failing_cell, ROWS, COLS, workers=workers, progress=False)
    e = err.value
    assert (e.row_index, e.col_index) == (2, 1)
    assert str(e).startswith("sweep cell [row 2, col 1] (row=2, col=1) failed: "
                             "ValueError: bad cell 2/1")
    assert "failing_cell" in e.remote_traceback
    assert isinstance(e.__cause__, ValueError)
    assert e.exit_code == 1


def test_cell_error_on_dask_names_its_coordinates(dask_address):
    with pytest.raises(SweepCellError, match=r"\[row 2, col 1\] \(row=2, col=1\)") as err:
        run_grid(failing_cell, ROWS, COLS, scheduler=dask_address, progress=False)
    assert isinstance(err.value.__cause__, ValueError)


def test_unpicklable_cell_exception_still_reports_text():
    with pytest.raises(SweepCellError, match=r"\[row 0, col 0\].*Unpicklable: 0-0") as err:
        run_grid(unpicklable_failing_cell, [0], [0], workers=2, progress=False)
    assert err.value.__cause__ is None


def test_lambda_is_refused_before_starting():
    with pytest.raises(ConfigError, match="cell_fn.*cannot be sent to worker processes"):
        run_grid(lambda r, c: r, ROWS, COLS, workers=2, progress=False)


@pytest.mark.parametrize("kwargs, field", [
    (dict(workers=0), "workers"), (dict(scheduler="localhost:8786"), "scheduler")])
def test_bad_arguments_are_config_errors(kwargs, field):
    with pytest.raises(ConfigError) as err:
        run_grid(linear_cell, ROWS, COLS, progress=False, **kwargs)
    assert err.value.field == field and err.value.exit_code == 2


def test_empty_grids_need_no_workers():
    assert run_grid(linear_cell, [], COLS, progress=False) == []
    assert run_grid(linear_cell, ROWS, [], progress=False) == [[], [], [], []]


def test_sweep_cell_error_pickles():
    import pickle
    e = SweepCellError(1, 2, "1.0", "40", "ValueError: x", "tb")
    back = pickle.loads(pickle.dumps(e))
    assert str(back) == str(e) and (back.row_index, back.col_index) == (1, 2)
