"""Ingest on a separately started `distributed` cluster: `dask scheduler` and `dask worker` as their own processes.

    python benchmarks/cluster.py [--scans 200,1000] [--workers 2] [--shared-data ../shared/data]

Starts a scheduler and ``--workers`` single-threaded worker processes on this machine (as a cluster
of other machines would run them), runs `pipe ingest-kitti --scheduler tcp://...` as a client
against it for a short and a long sequence of real scans (repeated), prints the marginal rate, and
stops the cluster. The workers read the raw scans and write the store at the same paths the client
names: on a real cluster both must be on storage every worker sees (or the store an s3:// URL).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from ingest import REAL, REPO, load, repeated_sequence  # benchmarks/ingest.py, next to this file  # noqa: E402


def start_cluster(folder: Path, workers: int, env: dict[str, str]) -> tuple[str, list[subprocess.Popen]]:
    """A scheduler and ``workers`` worker processes; returns its address and the processes."""
    scheduler_file = folder / "scheduler.json"
    logs = folder / "cluster.log"
    with logs.open("w") as log:
        scheduler = subprocess.Popen(
            ["dask", "scheduler", "--port", "0", "--no-dashboard", "--scheduler-file", str(scheduler_file)],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        processes = [scheduler]
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file():
            if time.monotonic() > deadline or scheduler.poll() is not None:
                raise RuntimeError(f"the scheduler did not start: {logs.read_text()[-2000:]}")
            time.sleep(0.2)
        processes += [
            subprocess.Popen(
                [
                    "dask",
                    "worker",
                    "--scheduler-file",
                    str(scheduler_file),
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--name",
                    f"worker-{i}",
                ],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            for i in range(workers)
        ]
    from distributed import Client

    with Client(scheduler_file=str(scheduler_file), timeout=60) as client:
        client.wait_for_workers(workers, timeout=120)
        return client.scheduler.address, processes


def stop_cluster(processes: list[subprocess.Popen]) -> None:
    for process in reversed(processes):  # workers first, then the scheduler
        process.terminate()
    for process in processes:
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()


def ingest_seconds(address: str, root: Path, url: str, env: dict[str, str]) -> float:
    """Wall seconds of `pipe ingest-kitti --scheduler ADDRESS` (a client process)."""
    command = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "ingest-kitti",
        "--root",
        str(root),
        "--sequences",
        "00",
        "--out",
        url,
        "--scheduler",
        address,
        "--overwrite",
    ]
    started = time.perf_counter()
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True)
    if result.returncode:
        raise RuntimeError(result.stdout + result.stderr)
    print("   ", result.stdout.strip().splitlines()[-1])
    return time.perf_counter() - started


def run() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", default="200,1000", help="Scans of the short and the long run.")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shared-data", type=Path, default=REPO.parent / "shared" / "data")
    args = parser.parse_args()
    if not all((args.shared_data / name).is_dir() for name in REAL):
        raise SystemExit(f"{args.shared_data}: real KITTI frames {', '.join(REAL)} not found (pass --shared-data)")
    short, long = (int(n) for n in args.scans.split(","))
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # the workers import deeplo to run the tasks
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        roots = {n: repeated_sequence(args.shared_data, work / f"dataset-{n}", n) for n in (short, long)}
        started = time.perf_counter()
        address, processes = start_cluster(work, args.workers, env)
        print(
            f"cluster: scheduler {address}, {args.workers} single-threaded workers, up in "
            f"{time.perf_counter() - started:.1f} s"
        )
        try:
            seconds = {n: ingest_seconds(address, roots[n], str(work / f"store-{n}.zarr"), env) for n in (short, long)}
        finally:
            stop_cluster(processes)
    rate = (long - short) / (seconds[long] - seconds[short])
    print(
        f"ingest on the cluster: {short} scans {seconds[short]:.1f} s, {long} scans {seconds[long]:.1f} s "
        f"(client start-up included): marginal {rate:.0f} scans/s ({load()}); cluster stopped"
    )


if __name__ == "__main__":
    run()
