"""Where a study's tasks run: in-process, on local worker processes, or on a Dask cluster.

One function, :func:`run_tasks`, maps a picklable function over argument tuples and hands each
result to a callback as soon as it is done (in completion order), so the caller can save it at
once: an interrupted run keeps everything finished before the interruption.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from vehicle.config import ConfigError

#: Seconds a Dask scheduler has to answer the check before any work (:func:`check_scheduler`).
SCHEDULER_TIMEOUT_S = 10.0


def default_workers() -> int:
    """Local worker processes by default: the number of CPU cores (at most 8)."""
    return max(1, min(os.cpu_count() or 1, 8))


def check_scheduler(address: str, timeout_s: float | None = None,
                    option: str = "--scheduler") -> int:
    """Connect to the Dask scheduler at ``address`` once, before any work, and count its threads.

    Dask's own connect waits 30 s and then raises a timeout deep inside the run; this fails in
    ``timeout_s`` with one line naming the address.

    Parameters
    ----------
    address : str
        Scheduler address (``tcp://host:8786``).
    timeout_s : float, optional
        Most seconds to wait for it [s] (default :data:`SCHEDULER_TIMEOUT_S`).
    option : str
        The option named in the error.

    Returns
    -------
    int
        Worker threads registered with it (0 if none yet).

    Raises
    ------
    vehicle.config.ConfigError
        Not an address, or nothing answers there within ``timeout_s``.
    """
    from distributed import Client

    timeout_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
    try:
        with Client(address, set_as_default=False, timeout=f"{timeout_s}s") as client:
            return sum(client.nthreads().values())
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{option}: no Dask scheduler answers at {address!r} within "
                          f"{timeout_s:g} s ({why}); expected the address of a running "
                          "scheduler, e.g. tcp://host:8786") from None


def run_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple],
    on_done: Callable[[int, Any], None],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
) -> None:
    """Run ``fn(*tasks[i])`` for every ``i``; call ``on_done(i, result)`` as each finishes.

    Parameters
    ----------
    fn : callable
        A module-level (picklable) function; exceptions it raises propagate (the study's task
        function catches an estimator's own failures and returns them as results).
    tasks : sequence of tuple
        Positional arguments of each call.
    on_done : callable
        Called in this process, in completion order.
    workers : int, optional
        Local processes (default :func:`default_workers`); 1 runs in this process, in order.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``, or a ``LocalCluster``'s
        ``scheduler_address``); the tasks then run on its workers and ``workers`` is ignored.
    """
    if not tasks:
        return
    if scheduler is not None:
        _run_dask(fn, tasks, on_done, scheduler)
        return
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    if workers == 1 or len(tasks) == 1 or mp.current_process().daemon:
        for i, args in enumerate(tasks):
            on_done(i, fn(*args))
        return
    # fork where the platform has it (workers inherit the imported estimators and compiled
    # models, and a user's script needs no __main__ guard); elsewhere spawn.
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                             mp_context=mp.get_context(method)) as ex:
        futures = {ex.submit(fn, *args): i for i, args in enumerate(tasks)}
        try:
            for fut in as_completed(futures):
                on_done(futures[fut], fut.result())
        except BaseException:
            for fut in futures:  # on Ctrl-C or an error: do not start what is still queued
                fut.cancel()
            raise


def _run_dask(fn: Callable[..., Any], tasks: Sequence[tuple],
              on_done: Callable[[int, Any], None], address: str) -> None:
    from distributed import Client
    from distributed import as_completed as dask_completed

    run = uuid.uuid4().hex[:12]
    with Client(address, set_as_default=False) as client:
        # Unique keys: every task is run (the cache decides what is already done, not Dask).
        futures = [client.submit(fn, *args, pure=False, key=f"study-{run}-{i}")
                   for i, args in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in dask_completed(futures, loop=client.loop):
                on_done(index[fut.key], fut.result())
        finally:
            client.cancel([f for f in futures if not f.done()])
