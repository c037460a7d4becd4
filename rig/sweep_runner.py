"""Evaluate a function over a 2-D parameter grid, in parallel.

:func:`run_grid` computes ``cell_fn(row_value, col_value)`` for every cell
of ``rows x cols`` -- e.g. the energy-recovery map of seed 000, Fig. 5b,
over deceleration ``|a|`` and ``v_max`` -- and returns the results as a list
of rows.  Where it runs:

* ``scheduler=None``: local processes, ``concurrent.futures.ProcessPoolExecutor``
  with the *spawn* start method (no fork of a process that may hold threads,
  sockets or a numba cache lock), ``workers`` processes (default
  ``os.cpu_count()``, never more than there are rows).  ``workers=1`` runs
  the cells in this process, in order -- handy under a debugger.
* ``scheduler="tcp://host:8786"`` (any address with ``://``): an existing
  Dask cluster, through ``dask.distributed.Client(address)``.  The workers
  must be able to import ``cell_fn``'s module (the same checkout and
  environment on every machine).
* ``scheduler="local-dask"``: a Dask ``LocalCluster`` started for this call
  (``workers`` worker processes, one thread each; scheduler, nannies,
  workers and the dashboard all bound to 127.0.0.1 -- the dashboard cannot
  be switched off, so it takes a free loopback port) and closed afterwards.

Every process started here (pool workers, Dask nannies and workers) gets
``RERUN_DISABLE_ANALYTICS=1`` and ``CI=1`` in its environment
(:func:`drivers.wire_io_process.disable_usage_analytics`, set in this
process before the first one starts).

One task evaluates one whole row, so a grid of R x C cells costs R round
trips, not R*C.  ``cell_fn`` must be a module-level function (it is pickled
by reference); its arguments and result must pickle.  A lambda or a nested
function is refused before anything starts.

If a cell raises, the remaining tasks are cancelled and :class:`SweepCellError`
is raised with the cell's indices and values; the cell's own exception is
its ``__cause__`` when it could be pickled back, and its traceback text is
in the message either way.

Progress is a rich bar on stderr when ``progress`` is true and stderr is a
terminal (the same rule as ``rig simulate``); otherwise nothing is printed.

Dask is optional: only the two Dask modes import it (tested with dask and
distributed 2026.11.0; the API used -- ``Client``, ``LocalCluster``,
``as_completed``, ``Future.cancel`` -- is the one of every release since
2024.1).
"""
from __future__ import annotations

import multiprocessing
import os
import pickle
import sys
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import ExitStack, contextmanager
from typing import Any, Callable, Iterator, Sequence

from foundation.errors import ConfigError, DriverError, RigError

__all__ = ["run_grid", "SweepCellError", "LOCAL_DASK"]

#: ``scheduler=`` value that starts a private Dask LocalCluster.
LOCAL_DASK = "local-dask"


class SweepCellError(RigError):
    """A grid cell raised; the message names its indices and values.

    Attributes:
        row_index, col_index: 0-based position of the cell.
        row_value, col_value: The arguments it was called with (their repr).
        error: ``"ExceptionType: message"`` of the cell's exception.
        remote_traceback: The traceback text from the worker.
    """

    exit_code = 1

    def __init__(self, row_index: int, col_index: int, row_value: str, col_value: str,
                 error: str, remote_traceback: str = "") -> None:
        self.row_index, self.col_index = row_index, col_index
        self.row_value, self.col_value = row_value, col_value
        self.error, self.remote_traceback = error, remote_traceback
        text = (f"sweep cell [row {row_index}, col {col_index}] "
                f"(row={row_value}, col={col_value}) failed: {error}")
        if remote_traceback:
            text += "\n--- traceback in the worker ---\n" + remote_traceback.rstrip()
        super().__init__(text)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.row_index, self.col_index, self.row_value, self.col_value,
                             self.error, self.remote_traceback))


# --------------------------------------------------------------------------- the task

def _run_row(cell_fn: Callable[[Any, Any], Any], row_index: int, row_value: Any,
             cols: Sequence[Any]) -> tuple[str, Any]:
    """Evaluate one row.  Returns ``("ok", [results])`` or ``("err", details)``.

    Errors are returned, not raised, so that the coordinates and the
    traceback survive whatever the executor does with exceptions.
    """
    out = []
    for j, col_value in enumerate(cols):
        try:
            out.append(cell_fn(row_value, col_value))
        except Exception as exc:  # noqa: BLE001 - reported with coordinates
            try:
                original = pickle.dumps(exc)
            except Exception:  # noqa: BLE001 - unpicklable exception: text only
                original = None
            return "err", (row_index, j, repr(row_value), repr(col_value),
                           f"{type(exc).__name__}: {exc}", traceback.format_exc(), original)
    return "ok", out


def _unpack(row_index: int, payload: tuple[str, Any]) -> list[Any]:
    status, value = payload
    if status == "ok":
        return value
    i, j, rv, cv, text, tb, original = value
    err = SweepCellError(i, j, rv, cv, text, tb)
    cause = None
    if original is not None:
        try:
            cause = pickle.loads(original)
        except Exception:  # noqa: BLE001 - the class may not import here
            cause = None
    raise err from cause


# --------------------------------------------------------------------------- progress

@contextmanager
def _progress_bar(enabled: bool, total_cells: int, label: str) -> Iterator[Callable[[int], None]]:
    """Yield ``advance(n_cells)``; a rich bar on stderr if enabled and a terminal."""
    if not (enabled and sys.stderr.isatty()):
        yield lambda n: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("cells"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=Console(stderr=True), transient=False) as bar:
        task = bar.add_task("sweep", total=total_cells)
        yield lambda n: bar.advance(task, n)


# --------------------------------------------------------------------------- backends

def _run_inline(cell_fn, rows, cols, advance) -> list[list[Any]]:
    results = []
    for i, r in enumerate(rows):
        results.append(_unpack(i, _run_row(cell_fn, i, r, cols)))
        advance(len(cols))
    return results


def _run_processes(cell_fn, rows, cols, workers, advance) -> list[list[Any]]:
    results: list[list[Any] | None] = [None] * len(rows)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending: dict[Future, int] = {
            pool.submit(_run_row, cell_fn, i, r, cols): i for i, r in enumerate(rows)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    results[i] = _unpack(i, fut.result())
                    advance(len(cols))
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
    return results  # type: ignore[return-value]


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError("<args>", None, "scheduler",
                          "a Dask scheduler was given but dask.distributed is not installed",
                          'install it with: pip install "dask[distributed]>=2024.1"') from None
    return distributed


def _run_dask(cell_fn, rows, cols, scheduler: str, workers: int, advance) -> list[list[Any]]:
    distributed = _import_distributed()
    with ExitStack() as stack:
        if scheduler == LOCAL_DASK:
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=workers, processes=True, threads_per_worker=1, host="127.0.0.1",
                dashboard_address="127.0.0.1:0"))   # None does not disable it (dask/distributed#8136): a free loopback port
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(scheduler, timeout="10s"))
            except (OSError, TimeoutError) as exc:
                raise DriverError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        futures = [client.submit(_run_row, cell_fn, i, r, cols, pure=False)
                   for i, r in enumerate(rows)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[list[Any] | None] = [None] * len(rows)
        try:
            for fut in distributed.as_completed(futures):
                i = index[fut.key]
                results[i] = _unpack(i, fut.result())
                advance(len(cols))
        except BaseException:
            client.cancel(futures)
            raise
    return results  # type: ignore[return-value]


# --------------------------------------------------------------------------- the entry point

def run_grid(
    cell_fn: Callable[[Any, Any], Any],
    rows: Sequence[Any],
    cols: Sequence[Any],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> list[list[Any]]:
    """Evaluate ``cell_fn(row_value, col_value)`` over the grid ``rows x cols``.

    Args:
        cell_fn: A module-level function of two arguments (picklable by
            reference); its result must pickle.
        rows: Row values (one task per row).
        cols: Column values.
        workers: Local processes, or LocalCluster workers for
            ``"local-dask"``; default ``os.cpu_count()``.  Ignored for a
            scheduler address (the cluster has its own workers).
        scheduler: ``None`` (local processes), ``"local-dask"``, or a Dask
            scheduler address such as ``"tcp://127.0.0.1:8786"``.
        progress: Show a rich progress bar on stderr if it is a terminal.

    Returns:
        ``results[i][j] == cell_fn(rows[i], cols[j])``.

    Raises:
        SweepCellError: A cell raised (the first one noticed; the others are
            cancelled).
        ConfigError: ``cell_fn`` cannot be pickled, bad ``workers`` or
            ``scheduler``, Dask requested but not installed (exit code 2).
        DriverError: The Dask scheduler cannot be reached (exit code 3).
    """
    rows, cols = list(rows), list(cols)
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError("<args>", None, "workers", f"must be an integer >= 1 (got {workers!r})")
    if scheduler is not None and scheduler != LOCAL_DASK and "://" not in str(scheduler):
        raise ConfigError("<args>", None, "scheduler",
                          f"expected '{LOCAL_DASK}' or an address like 'tcp://127.0.0.1:8786' "
                          f"(got {scheduler!r})")
    if not rows:
        return []
    if not cols:
        return [[] for _ in rows]
    n_workers = workers or os.cpu_count() or 1
    local_inline = scheduler is None and n_workers == 1
    if not local_inline:
        try:
            pickle.dumps(cell_fn)
        except Exception as exc:  # noqa: BLE001 - any pickling failure means the same
            raise ConfigError("<args>", None, "cell_fn",
                              f"{getattr(cell_fn, '__qualname__', cell_fn)!r} cannot be sent to "
                              f"worker processes ({type(exc).__name__}: {exc})",
                              "use a function defined at module level (not a lambda or a "
                              "nested function); bind parameters with functools.partial") from None
    if not local_inline:
        from foundation.analytics import disable_usage_analytics

        disable_usage_analytics()       # inherited by every worker process
    label = "sweep" if scheduler is None else f"sweep @ {scheduler}"
    with _progress_bar(progress, len(rows) * len(cols), label) as advance:
        if local_inline:
            return _run_inline(cell_fn, rows, cols, advance)
        if scheduler is None:
            return _run_processes(cell_fn, rows, cols, min(n_workers, len(rows)), advance)
        return _run_dask(cell_fn, rows, cols, scheduler, min(n_workers, len(rows)), advance)
