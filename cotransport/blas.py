"""One BLAS thread per process: the command line's, and every worker a study starts."""

from __future__ import annotations

import os

_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_blas_thread() -> None:
    """Ask numpy's BLAS for one thread, in this process if numpy has not
    loaded yet and in every process started from it (spawned workers inherit
    the environment). The planner's matrices (129 x 129 at N = 20) are too
    small for OpenBLAS's threads: on a 2-core machine they cost more than they
    give (the MPC update's p50 3.2 ms with two, 2.4 ms with one, side by
    side), and two processes on two cores ran 3x slower. A variable the user
    set wins."""
    for variable in _VARIABLES:
        os.environ.setdefault(variable, "1")
