"""Submap benchmark on generated RobotCar-format traversals: submaps/s with 1 and 2 workers, peak
memory against traversal length, bytes per submap.

    python benchmarks/submaps.py [--lengths 200,400,800] [--workers 1,2]

Each traversal is built by `pipe build-oxford-submaps` (the repository catalog: 80 m submaps) in a
subprocess, on a fresh local cluster per run, so that the peak RSS of the stage's process (the
client: INS, plan, scheduling) and of each worker (assembly, projection, writing) belong to that
run alone. Memory that stays flat as the traversal grows is what streaming promises.

Rates on a shared machine depend on what else runs, so the CPU time the workers spend per submap
is reported too: ``cores / that`` bounds the rate on otherwise idle cores.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from distributed import Client, LocalCluster

from deeplo.synth.robotcar import write_robotcar_traversal

REPO = Path(__file__).resolve().parents[1]
NAME = "2014-05-14-13-50-20"
TARGET_RATE, TARGET_PEAK_MB = 50.0, 2000.0


def peak_rss_mb() -> float:
    """This process's peak resident memory (run on the workers)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def cpu_seconds() -> float:
    """This process's user + system CPU time (run on the workers)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def build(root: Path, store: Path, workers: int) -> dict[str, float]:
    """Run the stage on a fresh cluster: its rate, bytes per submap, share inside, wall time, peak memories
    and the workers' CPU seconds."""
    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        worker_cpu = -sum(client.run(cpu_seconds).values())
        command = [
            sys.executable,
            "-m",
            "pipelines.cli",
            "--catalog",
            str(REPO / "data_catalog.yaml"),
            "build-oxford-submaps",
            "--root",
            str(root),
            "--sequences",
            NAME,
            "--out",
            str(store),
            "--scheduler",
            cluster.scheduler_address,
            "--overwrite",
        ]
        started = time.perf_counter()
        process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        output = process.stdout.read()
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - started
        worker_peaks = client.run(peak_rss_mb).values()
        worker_cpu += sum(client.run(cpu_seconds).values())
    match = re.search(
        r"(\d+) submaps in [\d.]+ s \(([\d.]+) submaps/s\).*, ([\d.]+) MB/submap, ([\d.]+)% of points", output
    )
    if status or not match:
        raise RuntimeError(f"stage failed:\n{output}")
    return {
        "submaps": int(match.group(1)),
        "rate": float(match.group(2)),
        "mb": float(match.group(3)),
        "inside": float(match.group(4)),
        "wall": wall,
        "client_mb": usage.ru_maxrss / 1024,
        "worker_mb": max(worker_peaks),
        "worker_cpu": worker_cpu,
    }


def run() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", default="200,400,800", help="traversal lengths in metres (comma-separated)")
    parser.add_argument("--workers", default="1,2", help="worker counts, timed on the longest traversal")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    lengths = sorted(float(x) for x in args.lengths.split(","))
    worker_counts = sorted(int(x) for x in args.workers.split(","))
    print(
        f"{os.cpu_count()} CPU cores; traversals of {', '.join(f'{x:g}' for x in lengths)} m; "
        f"workers {', '.join(map(str, worker_counts))}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        results = {}
        for length in lengths:
            started = time.perf_counter()
            traversal = write_robotcar_traversal(work / f"raw-{length:g}", NAME, seed=args.seed, length_m=length)
            generated = time.perf_counter() - started
            for workers in worker_counts if length == lengths[-1] else worker_counts[:1]:
                r = results[length, workers] = build(
                    traversal.path.parent, work / f"s-{length:g}-{workers}.zarr", workers
                )
                print(
                    f"{length:6.0f} m ({len(traversal.scan_times)} scans, generated in {generated:.1f} s), {workers} "
                    "worker(s): "
                    f"{r['submaps']} submaps at {r['rate']:.1f} submaps/s ({r['wall']:.1f} s with start-up), "
                    f"{r['mb']:.3f} MB/submap, {r['inside']:.1f}% inside the FOV, worker CPU "
                    f"{1e3 * r['worker_cpu'] / r['submaps']:.1f} ms/submap; peak RSS: stage process "
                    f"{r['client_mb']:.0f} MB, worker {r['worker_mb']:.0f} MB"
                )
    first, last = lengths[0], lengths[-1]
    base = results[first, worker_counts[0]]
    grown = results[last, worker_counts[0]]
    print(
        f"peak memory from {first:g} m to {last:g} m: worker {base['worker_mb']:.0f} -> {grown['worker_mb']:.0f} MB, "
        f"stage process {base['client_mb']:.0f} -> {grown['client_mb']:.0f} MB"
    )
    rates = {w: results[last, w]["rate"] for w in worker_counts}
    if len(rates) > 1:
        print(
            f"speed-up {worker_counts[0]} -> {worker_counts[-1]} workers: "
            f"{rates[worker_counts[-1]] / rates[worker_counts[0]]:.2f}x"
        )
    peak = max(max(r["worker_mb"], r["client_mb"]) for r in results.values())
    cpu = sum(r["worker_cpu"] for r in results.values()) / sum(r["submaps"] for r in results.values())
    print(
        f"target >= {TARGET_RATE:.0f} submaps/s with 2 workers: {rates.get(2, float('nan')):.1f} submaps/s measured "
        f"(load average now {os.getloadavg()[0]:.1f}); at {1e3 * cpu:.1f} worker CPU ms/submap, 2 idle cores "
        f"allow up to {2 / cpu:.0f} submaps/s; target peak < {TARGET_PEAK_MB:.0f} MB: largest peak {peak:.0f} MB"
    )


if __name__ == "__main__":
    run()
