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


class TrialRunner:
    """Runs (scenario file, configuration) jobs on local processes (one pool,
    kept between batches) or Dask, and appends each finished one to the
    results.csv its job names."""

    def __init__(self, workers=None, executor="local", scheduler=None, client=None, progress=False):
        self.workers, self.executor, self.scheduler, self.client = workers, executor, scheduler, client
        self.progress = progress
        self._pool = None
        self._own_client = False
        self._scenes = {}  # (seed, distribution, options) -> the drawn scenes, without their humans

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._own_client:
            if not self.scheduler:
                self.client.close()
            self.client, self._own_client = None, False

    def _dask_client(self):
        if self.client is None:
            single_blas_thread()
            from dask.distributed import Client
            self.client = Client(self.scheduler) if self.scheduler else \
                Client(processes=True, n_workers=self.workers or os.cpu_count(), threads_per_worker=1)
            self._own_client = True
        return self.client

    def scenes(self, seed: int, trials: int, scenes: str, options: dict | None = None) -> list:
        """The first ``trials`` scenes of a seed, without their humans (drawn
        once per seed and distribution: a study of n trials has the first n)."""
        from cotransport.studies.random_scenarios import draw_scenarios
        key = (seed, scenes, tuple(sorted((options or {}).items())))
        have = self._scenes.get(key, [])
        if len(have) < trials:
            have, _, _ = draw_scenarios(trials, seed, scenes=scenes, options=options)
            self._scenes[key] = have
        return have[:trials]

    def run(self, jobs: list, label: str) -> None:
        """jobs: (results_csv, columns, scenario_file, configuration, duration_s, fields, scenario):
        the scenario the file holds, in memory (or None: the worker reads the file)."""
        if not jobs:
            return
        bar = None
        if self.progress:
            from tqdm import tqdm
            bar = tqdm(total=len(jobs), unit="trial", desc=label, leave=False)
        where = {(str(f), c): (results, columns) for results, columns, f, c, *_ in jobs}

        def record(row):
            row.pop("summary", None)
            results, columns = where[(row["scenario_file"], row["policy"])]
            append_row(results, row, columns)
            if bar is not None:
                bar.update(1)

        from cotransport.studies.study import run_trial
        calls = [(str(f), c, d, False, None, tuple(fields), scenario) for _, _, f, c, d, fields, scenario in jobs]
        try:
            if self.executor == "dask" or self.client is not None:
                run_dask(run_trial, calls, record, client=self._dask_client())
            elif self.workers == 1:
                run_local(run_trial, calls, 1, record)
            else:
                self._run_pool(calls, record)
        finally:
            if bar is not None:
                bar.close()

    def _run_pool(self, calls, record) -> None:
        if self._pool is None:
            single_blas_thread()
            self._pool = ProcessPoolExecutor(max_workers=self.workers or os.cpu_count(),
                                             mp_context=multiprocessing.get_context("spawn"))
        from cotransport.studies.study import run_trial
        for future in as_completed([self._pool.submit(run_trial, *call) for call in calls]):
            record(future.result())
