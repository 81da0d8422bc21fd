"""The engine under every study: one trial protocol, one executor, rows written as they finish.

A trial (:class:`Trial`) is one simulation and its verdict, as a row: a
:class:`Worker` runs it, scenario → simulate → judge → row, and never raises
(an exception becomes the row's ``error``, beside the trial's ``failed()``
entries). An :class:`Executor` hands trials to workers, on local processes
(one pool, kept between batches; one worker: this process) or on a Dask
cluster, and yields each row as it finishes; :func:`append_row` writes it to
disk at once, so an interrupted study loses no finished trial.

A worker serves one process: :func:`run_trial` runs every trial the process
is handed through the same :class:`Worker`, which may keep what it built
between trials.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import logging
import multiprocessing
import os
import tempfile
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Protocol

from cotransport.blas import single_blas_thread
from cotransport.diagrams.run import RunResult, simulate
from cotransport.diagrams.scenario import Scenario

EXECUTORS = ("local", "dask")


class Trial(Protocol):
    """One run of a study, a campaign or a search, as a row (picklable: it
    travels to the worker). Each step writes what it learns into the row; a
    step that raises leaves what the earlier ones wrote."""

    duration_s: float | None  # how long to simulate (None: the scenario's simulation.duration_s)

    def row(self) -> dict:
        """The row's identity, known before anything runs."""

    def scenario(self, row: dict, scratch: Path) -> Scenario:
        """The scenario to simulate. ``scratch``: a folder of the trial's own,
        removed after it (for a profile its human replays, say)."""

    def judge(self, row: dict, scenario: Scenario, result: RunResult) -> None:
        """The run's verdict, into the row."""

    def failed(self) -> dict:
        """The entries of a row whose trial raised (the engine adds ``error``)."""


class Worker:
    """Runs the trials handed to one process, one after another. It keeps
    nothing between them yet: it is where one built diagram per process would
    live (reset its context and set the next scenario's parameters instead of
    building a diagram per trial), behind :meth:`simulate`."""

    def run(self, trial: Trial) -> dict:
        """The trial's row, with ``wall_time_s``; never raises."""
        logging.getLogger("drake").setLevel(logging.WARNING)
        start = time.perf_counter()
        row = trial.row()
        try:
            with tempfile.TemporaryDirectory(prefix="cotransport_trial_") as scratch:
                scenario = trial.scenario(row, Path(scratch))
                trial.judge(row, scenario, self.simulate(scenario, trial.duration_s))
        except Exception as e:  # recorded, never dropped
            row.update(trial.failed(), error=f"{type(e).__name__}: {e}")
        row["wall_time_s"] = time.perf_counter() - start
        return row

    def simulate(self, scenario: Scenario, duration_s: float | None) -> RunResult:
        return simulate(scenario, duration_s=duration_s)


@functools.cache
def process_worker() -> Worker:
    """This process's worker (made on first use)."""
    return Worker()


def run_trial(trial: Trial) -> dict:
    """The trial's row, run by this process's worker; never raises."""
    return process_worker().run(trial)


def check_executor(kind: str) -> None:
    """ValueError naming the option if ``kind`` is no executor."""
    if kind not in EXECUTORS:
        raise ValueError(f"--executor: must be {' or '.join(EXECUTORS)}, got {kind!r}")


class Executor:
    """Where trials run. ``kind`` "local": ``workers`` processes (None: one per
    core; 1: this process), or "dask": ``client``, else one connected to
    ``scheduler``, else a local cluster of ``workers`` processes. The pool or
    the client is made on first use and kept until :meth:`close`."""

    def __init__(self, kind: str = "local", workers: int | None = None, scheduler: str | None = None, client=None):
        check_executor(kind)
        self.kind = "dask" if client is not None else kind
        self.workers, self.scheduler = workers, scheduler
        self._client, self._own_client, self._pool = client, False, None

    def run(self, trials: Iterable[Trial]) -> Iterator[dict]:
        """Each trial's row (:func:`run_trial`), in the order they finish.
        Leaving the loop early cancels the trials not yet started."""
        trials = list(trials)
        if not trials:
            return
        if self.kind == "dask":
            yield from self._run_dask(trials)
        elif self.workers == 1:
            for trial in trials:
                yield run_trial(trial)
        else:
            futures = [self._local_pool().submit(run_trial, trial) for trial in trials]
            try:
                for future in as_completed(futures):
                    yield future.result()
            finally:
                for future in futures:
                    future.cancel()

    def _local_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            single_blas_thread()  # spawned workers start with this environment
            self._pool = ProcessPoolExecutor(max_workers=self.workers or os.cpu_count(),
                                             mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def _run_dask(self, trials: list) -> Iterator[dict]:
        from dask.distributed import Client, as_completed as dask_completed  # optional: the [dask] extra
        if self._client is None:
            single_blas_thread()
            self._client = Client(self.scheduler) if self.scheduler else \
                Client(processes=True, n_workers=self.workers or os.cpu_count(), threads_per_worker=1)
            self._own_client = True
        futures = [self._client.submit(run_trial, trial, pure=False) for trial in trials]
        try:
            for future in dask_completed(futures):
                yield future.result()
        finally:
            self._client.cancel(futures)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._own_client:
            self._client.close()
            self._client, self._own_client = None, False

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def executor_for(executor: str | Executor = "local", workers: int | None = None, scheduler: str | None = None,
                 client=None) -> Iterator[Executor]:
    """``executor`` itself if it is an :class:`Executor` (whoever made it
    closes it), else one made from these options and closed at the end."""
    if isinstance(executor, Executor):
        yield executor
        return
    with Executor(executor, workers, scheduler, client) as made:
        yield made


def append_row(path: Path, row: dict, columns) -> None:
    """Append one row to a CSV (the header first), synced to disk at once, so
    that an interrupted run loses no finished trial."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in columns})
        f.flush()
        os.fsync(f.fileno())


def read_rows(path: Path) -> list:
    """A results CSV's rows (none if it does not exist yet)."""
    if not Path(path).exists():
        return []
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))
