"""Run independent jobs on local processes, recording each result as it comes."""

from __future__ import annotations

import csv
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path


def append_row(path: Path, row: dict, columns) -> None:
    """Append one result row to a CSV (the header first), synced to disk at
    once, so that an interrupted run loses no finished job."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
        f.flush()
        os.fsync(f.fileno())


def single_blas_thread() -> None:
    """One BLAS thread per job process: numpy's OpenBLAS spins a thread per
    core in every process, and two processes on two cores ran 3x slower.
    Spawned (not forked) workers start with this environment."""
    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")


def run_local(function, jobs: list, workers: int | None, record) -> None:
    """``record(function(*job))`` for every job, in the order they finish."""
    single_blas_thread()
    if workers == 1:
        for job in jobs:
            record(function(*job))
        return
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count(),
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(function, *job) for job in jobs]
        for future in as_completed(futures):
            record(future.result())


def run_dask(function, jobs: list, record, scheduler: str | None = None, workers: int | None = None,
             client=None) -> None:
    """``record(function(*job))`` for every job on a Dask cluster, in the order
    they finish: ``client`` if given, else one connected to ``scheduler``, else
    a local cluster of ``workers`` processes (closed at the end)."""
    single_blas_thread()
    from dask.distributed import Client, as_completed
    own = client is None
    if own:
        client = Client(scheduler) if scheduler else Client(processes=True, n_workers=workers or os.cpu_count(),
                                                            threads_per_worker=1)
    try:
        futures = [client.submit(function, *job, pure=False) for job in jobs]
        for future in as_completed(futures):
            record(future.result())
    finally:
        if own and not scheduler:
            client.close()
