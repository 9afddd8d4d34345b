"""Where work runs: here, on a process pool whose workers die with the run, or on Dask.

:func:`parallel_map` is the one way the packages spread independent items (regions at many
speeds, first-loss scans of a bound, closed-loop runs, energy-map rows) over an executor.
:func:`process_pool` makes the pool every command uses (spawned workers that ask the
kernel to end them with their parent, :mod:`vehstab.core.proc`); :func:`shut_down_after`
ends it when a block ends (at once on an error, Ctrl-C or SIGTERM).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["parallel_map", "process_pool", "stop_executor", "shut_down_after",
           "is_dask_client", "WORKERS_RANGE"]

#: Allowed number of worker processes.
WORKERS_RANGE = (1, 64)


def is_dask_client(executor: Any) -> bool:
    """Is ``executor`` a Dask ``Client`` (told by its scheduler and ``gather``)?"""
    return hasattr(executor, "gather") and hasattr(executor, "scheduler")


def parallel_map(fn: Callable[[Any], Any], items: Sequence[Any], executor: Any = None,
                 progress: bool = False, desc: str = "") -> list[Any]:
    """``[fn(x) for x in items]`` serially (``executor=None``), on a
    ``concurrent.futures`` executor, or on a Dask ``Client``; results in input order. On a
    process pool each item first checks that the process waiting for it still runs."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc=desc, unit="item", leave=False)
    out: list[Any] = [None] * len(items)
    try:
        if executor is None:
            for i, x in enumerate(items):
                out[i] = fn(x)
                if bar is not None:
                    bar.update(1)
            return out
        if is_dask_client(executor):
            from dask.distributed import as_completed

            futs = executor.map(fn, list(items), pure=False)
            index = {f.key: i for i, f in enumerate(futs)}
            for f in as_completed(futs):
                out[index[f.key]] = f.result()
                if bar is not None:
                    bar.update(1)
            return out
        from concurrent.futures import as_completed as cf_completed

        from vehstab.core.proc import guarded

        futs = {executor.submit(guarded, fn, x): i for i, x in enumerate(items)}
        for f in cf_completed(futs):
            out[futs[f]] = f.result()
            if bar is not None:
                bar.update(1)
        return out
    finally:
        if bar is not None:
            bar.close()


def process_pool(workers: int, serial: bool = False, option: str = "--workers") -> Any:
    """A process pool of ``workers`` spawned processes (no state inherited; each dies with
    this process, however it ends), or None to run here (``serial`` or one worker).
    ``workers`` outside :data:`WORKERS_RANGE` is a ``ValueError`` naming ``option``."""
    lo, hi = WORKERS_RANGE
    if isinstance(workers, bool) or not isinstance(workers, int) or not lo <= workers <= hi:
        raise ValueError(f"{option} {workers} is outside the allowed range [{lo}, {hi}]")
    if serial or workers == 1:
        return None
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    from vehstab.core.proc import worker_init

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=worker_init, initargs=(os.getpid(),))


def stop_executor(ex: Any, interrupted: bool) -> None:
    """Shut a pool down: after normal work wait for it; on an error or Ctrl-C cancel what
    is queued and end the workers now (a pool's shutdown would otherwise finish every
    running task first). A Dask client is closed: our connection only (its ``shutdown()``
    would end the user's scheduler and workers)."""
    if ex is None:
        return
    if is_dask_client(ex):
        ex.close()
        return
    if not interrupted:
        ex.shutdown()
        return
    procs = list(getattr(ex, "_processes", {}).values())  # no public API before 3.14
    ex.shutdown(wait=False, cancel_futures=True)
    for pr in procs:
        if pr.is_alive():
            pr.terminate()
    for pr in procs:
        pr.join(timeout=2)


@contextlib.contextmanager
def shut_down_after(ex: Any) -> Iterator[Any]:
    """``with shut_down_after(pool) as ex:`` the pool ``ex`` (or None) is shut down when the
    block ends: waited for after normal work, stopped at once (:func:`stop_executor`) on an
    error, Ctrl-C or SIGTERM, closed if a Dask client."""
    try:
        yield ex
    except BaseException:
        stop_executor(ex, interrupted=True)
        raise
    stop_executor(ex, interrupted=False)
