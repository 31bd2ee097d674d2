"""One number of CPU threads for every pool of a process: torch's (intra- and inter-op), numba's, OpenMP's and BLAS's.

On cores that other processes keep busy, a pool as wide as the machine waits for threads that do not run, and
OpenMP's workers (torch's) spin at every barrier while they wait, taking the cores from the thread they wait for.
`default_threads` is the cores left free, `use_threads` sizes the pools to a number and makes OpenMP's waiting threads
sleep.
"""

from __future__ import annotations

import os
import sys

POOL_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")  # read as each library loads


def allowed_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


def default_threads() -> int:
    """The allowed cores less those the other processes keep busy (the machine's 1-minute load average, rounded
    down), at least one."""
    free = (os.cpu_count() or 1) - int(os.getloadavg()[0])
    return max(1, min(allowed_cores(), free))


def use_threads(threads: int) -> None:
    """Size every pool to ``threads``: those of the libraries loaded already, and (their environment variables) those
    loaded later; OpenMP's threads sleep while they wait rather than spin (``OMP_WAIT_POLICY=PASSIVE`` unless set)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.update(dict.fromkeys(POOL_VARIABLES, str(threads)))
    if "torch" in sys.modules:
        _torch_threads(threads)
    if "numba" in sys.modules:  # its variable must then stay as numba read it: numba re-reads it at each compile
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    else:
        os.environ["NUMBA_NUM_THREADS"] = str(threads)


def _torch_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)  # deeplo forks no inter-op work; possible once, before any parallel work
    except RuntimeError:
        pass
