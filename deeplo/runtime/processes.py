"""Work side by side on the cores, in spawned processes."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor


def side_by_side(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` spawned processes (fresh interpreters: no fork of this one's threads) for work that
    runs side by side on the cores; each job must be a function its process can import."""
    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
