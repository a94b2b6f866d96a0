"""Work that fans out (placement searches, validation suites, Monte Carlo studies) runs
through Dask (`dask.distributed`): a local cluster by default, a scheduler address to run the
same study on a cluster, or serially in this process (workers=0) for debugging and tests.

Results come back in the order of the inputs, so a study with a fixed seed gives the same
result serially, on one worker and on N: each task must take its own seed as an argument
and depend on nothing else of the process it runs in.
"""
from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator, Sequence


@contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None) -> Iterator[object | None]:
    """A Dask client for the study, closed on exit: `scheduler` (an address such as
    tcp://host:8786) connects to a running cluster; else `workers` (>= 1; default: the
    machine's cores) starts a local cluster of single-threaded worker processes; workers=0
    yields None, meaning: run in this process."""
    if scheduler:
        from distributed import Client
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    n = (os.cpu_count() or 1) if workers is None else int(workers)
    if n <= 0:
        yield None
        return
    from distributed import Client, LocalCluster
    # processes, one thread each: the work is numpy/MuJoCo/C under the GIL's control
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as lc, Client(lc) as client:
        yield client


def n_workers(client) -> int:
    """How many workers a client has (1 for in-process work)."""
    if client is None:
        return 1
    return max(1, len(client.scheduler_info().get("workers", {})))


def fan_out(fn: Callable, items: Sequence | Iterable, *, client=None,
            progress: Callable[[int], object] | None = None) -> list:
    """[fn(item) for item in items], on the client's workers when there is one; results in
    input order.  progress(1) is called as each result arrives."""
    items = list(items)
    if client is None:
        out = []
        for it in items:
            out.append(fn(it))
            if progress is not None:
                progress(1)
        return out
    from distributed import as_completed
    futures = client.map(fn, items, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    out: list = [None] * len(items)
    for fut in as_completed(futures):
        out[index[fut.key]] = fut.result()
        if progress is not None:
            progress(1)
    return out


def on_every_worker(client, fn: Callable, *args) -> list:
    """fn(*args) once on every worker of the client (in this process when there is none):
    to build per-process state, e.g. a study's model, before the timed work starts."""
    if client is None:
        return [fn(*args)]
    return list(client.run(fn, *args).values())
