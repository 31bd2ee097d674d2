"""The fault suite's kill -9: of training, then --resume gives the same weights and log; of the ingest or one of
its Dask workers, then the rerun (or the ingest itself) gives the same bytes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from distributed import Client, LocalCluster

from deeplo.io.store import open_store
from deeplo.network.checkpoint import load_checkpoint
from tests.helpers import REPO, tree_digest
from tests.helpers.ingest import ingest

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def train_process(url: str, out: Path, *extra: str) -> subprocess.Popen:
    args = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "train",
        "--data",
        f"{url}:00",
        "--out",
        str(out),
        "--mode",
        "sup",
        "--epochs",
        "12",
        "--batch-size",
        "4",
        "--loader-workers",
        "0",
        "--device",
        "cpu",
        "--width",
        "8",
        "--log-every",
        "1",
        "--seed",
        "5",
        "--threads",
        "1",  # one thread count in every run: the same sums, so the same weights
        *extra,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.Popen(args, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)


def logged(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_kill_9_of_training_then_resume_gives_the_same_weights_and_log(pairs_store, tmp_path):
    reference = train_process(pairs_store, tmp_path / "once")
    assert reference.wait(timeout=300) == 0, reference.stderr.read().decode()[-2000:]
    run = tmp_path / "killed"
    process = train_process(pairs_store, run)
    deadline = time.monotonic() + 300
    while not ((run / "last.pt").is_file() and any(r.get("epoch", 0) >= 1 and "loss" in r for r in logged(run))):
        assert process.poll() is None and time.monotonic() < deadline, "training ended before it could be killed"
        time.sleep(0.01)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert load_checkpoint(run / "last.pt")["step"] < 48
    resumed = train_process(pairs_store, run, "--resume")
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read().decode()[-2000:]
    once, twice = (torch.load(path / "last.pt", weights_only=True) for path in (tmp_path / "once", run))
    assert twice["step"] == once["step"] == 48
    for key in ("model", "loss_weights"):
        for name, value in once[key].items():
            assert torch.equal(value, twice[key][name]), f"{key}.{name}"
    for index, state in once["optimizer"]["state"].items():
        for name, value in state.items():
            assert torch.equal(value, twice["optimizer"]["state"][index][name]), f"optimizer {index}.{name}"
    steps = [(r["step"], "loss" in r) for r in logged(run)]
    assert steps == [(r["step"], "loss" in r) for r in logged(tmp_path / "once")]  # no step logged twice


def ingest_process(catalog: Path, root: Path, store: Path, *extra: str) -> subprocess.Popen:
    """`pipe ingest-kitti` in its own process group (so kill -9 reaches its scheduler and workers too)."""
    args = [
        sys.executable,
        "-m",
        "pipelines.cli",
        "--catalog",
        str(catalog),
        "ingest-kitti",
        "--root",
        str(root),
        "--sequences",
        "00",
        "--out",
        str(store),
        *extra,
    ]
    return subprocess.Popen(
        args,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def wait_for(condition, process: subprocess.Popen, seconds: float = 120) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert process.poll() is None, f"the ingest ended (exit {process.returncode}) before it could be interrupted"
        assert time.monotonic() < deadline, "timed out waiting for the ingest"
        time.sleep(0.02)


def test_kill_9_of_the_ingest_then_the_rerun_gives_the_same_bytes(
    generated_root, small_shards, one_worker_store, tmp_path
):
    store = tmp_path / "killed.zarr"
    process = ingest_process(small_shards, generated_root, store, "--dask-workers", "1")
    wait_for(lambda: (store / "00/done/c/1").is_file(), process)  # two of five blocks marked done
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert not open_store(str(store), consolidated=False)["00"]["done"][:].all()
    result = ingest(small_shards, generated_root, store, "--dask-workers", "1")
    assert result.exit_code == 0 and "to do" in result.output, result.output
    assert tree_digest(store) == tree_digest(one_worker_store)


def test_kill_9_of_one_dask_worker_and_the_ingest_still_writes_the_same_bytes(
    generated_root, small_shards, one_worker_store, tmp_path
):
    store = tmp_path / "worker_killed.zarr"
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        process = ingest_process(small_shards, generated_root, store, "--scheduler", cluster.scheduler_address)
        wait_for(lambda: (store / "00/done/c/0").is_file(), process)
        victim = next(iter(client.run(os.getpid).values()))
        os.kill(victim, signal.SIGKILL)
        assert process.wait(timeout=180) == 0
    assert tree_digest(store) == tree_digest(one_worker_store)
