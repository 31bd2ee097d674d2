"""What the fault suite (tests/pipelines/faults) shares: `pipe` in-process and in a process of its own, the one
line a fault ends with, the stages it runs, and the lock file of a writer."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import click
from click.testing import CliRunner

from pipelines.cli import main
from tests.helpers import REPO


def pipe(*args) -> click.testing.Result:
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def ingest(catalog: Path, root: Path, store: Path, scheduler: str, *extra):
    return pipe(
        "--catalog",
        catalog,
        "ingest-kitti",
        "--root",
        root,
        "--sequences",
        "00",
        "--out",
        store,
        "--scheduler",
        scheduler,
        *extra,
    )


def last_line(result) -> str:
    return result.output.strip().splitlines()[-1]


def gone_pid() -> int:
    """The pid of a process that has ended."""
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def write_lock(path: Path, pid: int, host: str | None = None, started: float | None = None) -> None:
    path.write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(), "started": started or time.time()}))


def train(*args):
    return pipe("train", "--loader-workers", 0, "--device", "cpu", "--width", 8, "--batch-size", 4, *args)


def cli_process(*args, env: dict | None = None, **options) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pipelines.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        **options,
        env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
    )


def infer(store: Path, out: Path):
    return pipe("infer", "--baseline", "identity", "--data", f"{store}:00", "--out", out)
