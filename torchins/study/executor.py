"""Executors: how the independent cells of a study are run.

An executor has one method, `map(fn, tasks, progress=None)`, yielding `(task, fn(task))` as cells finish, in
any order. `fn` is a `torchins.study.pipeline.CellRunner`: a picklable callable of a small picklable
`CellTask` that writes its own cell into the output folder, so any engine that can call a function on another
process or machine works, provided the workers see the same output folder and data files (a shared file
system) and have torchins installed.

- `SerialExecutor()` (default): cells one after the other in this process; a per-cell progress callback
  feeds the runner's ETA.
- `FuturesExecutor(pool, as_completed)`: anything with `pool.submit(fn, task) -> future` and an
  `as_completed(futures)` iterator, e.g. `concurrent.futures.ProcessPoolExecutor(max_workers=4)` (its
  `as_completed` is the default).

Scaling out with Dask distributed uses the same adapter; torchins does not depend on Dask:

    from distributed import Client, LocalCluster, as_completed
    client = Client(LocalCluster(n_workers=8, threads_per_worker=1))   # or Client("tcp://scheduler:8786"),
                                                                       # or Client(dask_jobqueue.SLURMCluster(...))
    run_study(scenario, "out/study", executor=FuturesExecutor(client, as_completed))

Give each worker one thread (cells are already batched over replicates; with Dask also
``client.run(torchins.threads.worker_init)``, one intra-op thread per worker process) and, on GPUs, one GPU per
worker.
A killed worker loses only its running cell; rerunning the study skips every finished cell.
"""
from __future__ import annotations

__all__ = ["FuturesExecutor", "SerialExecutor", "exit_with_parent", "process_pool"]

import os
import threading
import time
from typing import Callable, Iterable, Iterator

from ..threads import worker_init


def exit_with_parent(parent_pid: int, period_s: float = 1.0) -> None:
    """Pool-worker initializer: end this worker when the process that started it is gone (killed, even with
    SIGKILL), instead of computing the remaining cells for nobody. `parent_pid` is the starter's `os.getpid()`."""

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, name="torchins-exit-with-parent", daemon=True).start()


def pool_worker_init(parent_pid: int) -> None:
    """Initializer of `process_pool`'s workers: one intra-op thread each (`torchins.threads.worker_init`: the
    workers are the parallelism) and `exit_with_parent`."""
    worker_init()
    exit_with_parent(parent_pid)


def process_pool(workers: int):
    """A spawn-based process pool of `workers` whose workers run one intra-op thread each and exit with this
    process (see `pool_worker_init`). spawn, not fork: forking a process whose torch thread pool is running can
    deadlock the child."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=pool_worker_init, initargs=(os.getpid(),))


class SerialExecutor:
    """Run cells one by one in this process."""

    def map(self, fn: Callable, tasks: Iterable, progress: Callable | None = None) -> Iterator:
        for task in tasks:
            if progress is not None:
                yield task, fn(task, progress=lambda done, total, t=task: progress(t, done / total))
            else:
                yield task, fn(task)


class FuturesExecutor:
    """Run cells on a pool with the `concurrent.futures` interface (a process pool, a Dask client, ...)."""

    def __init__(self, pool: object, as_completed: Callable | None = None) -> None:
        if not hasattr(pool, "submit"):
            raise TypeError(f"FuturesExecutor: pool = {pool!r}: expected an object with submit(fn, *args)")
        if as_completed is None:
            from concurrent.futures import as_completed
        self.pool, self.as_completed = pool, as_completed

    def map(self, fn: Callable, tasks: Iterable, progress: Callable | None = None) -> Iterator:
        futures = {self.pool.submit(fn, task): task for task in tasks}
        for fut in self.as_completed(list(futures)):
            yield futures[fut], fut.result()
