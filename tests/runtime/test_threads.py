"""One thread count for every pool: the free cores by default, ``--threads`` on the compute stages."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from deeplo.runtime import threads


@pytest.mark.parametrize(
    ("cores", "allowed", "load", "expected"),
    [(2, 2, 0.3, 2), (2, 2, 1.2, 1), (2, 2, 7.9, 1), (16, 4, 2.0, 4), (16, 16, 9.5, 7)],
)
def test_default_threads_are_the_allowed_cores_others_leave_free(monkeypatch, cores, allowed, load, expected):
    monkeypatch.setattr(os, "cpu_count", lambda: cores)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(allowed)))
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    assert threads.default_threads() == expected


@pytest.mark.parametrize("numba_first", [False, True])
def test_use_threads_sizes_torch_numba_and_openmp_and_waits_passively(numba_first):
    """Before or after numba loads; a compile afterwards (numba re-reads its variables then) keeps the count."""
    code = (
        "import os; os.environ.pop('OMP_WAIT_POLICY', None); "
        + ("import numba; " if numba_first else "")
        + "from deeplo.runtime.threads import use_threads; use_threads(1); "
        "import numba, torch; numba.njit(lambda: 1)(); "
        "print(torch.get_num_threads(), numba.get_num_threads(), os.environ['OMP_WAIT_POLICY'])"
    )
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={key: value for key, value in os.environ.items() if not key.endswith("_NUM_THREADS")},
    )
    assert done.stdout.split() == ["1", "1", "PASSIVE"]


@pytest.mark.parametrize("stage", ["odometry", "infer", "train"])
def test_the_compute_stages_take_threads(stage):
    from pipelines.cli import main

    result = CliRunner().invoke(main, [stage, "--help"])
    assert result.exit_code == 0 and "--threads" in result.output and "free cores" in " ".join(result.output.split())
