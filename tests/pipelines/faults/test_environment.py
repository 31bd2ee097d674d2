"""The environment's faults are one line: a device that is not here, an unreachable scheduler, an object
store that does not answer or refuses the credentials."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
import torch

from pipelines import cluster
from tests.helpers import free_port
from tests.helpers.faults import ingest, last_line, pipe


@pytest.mark.skipif(torch.cuda.device_count() > 7, reason="this machine has a GPU cuda:7")
def test_a_device_that_is_not_here_is_one_line_before_a_run_folder_is_made(store, tmp_path):
    result = pipe("train", "--data", f"{store}:00", "--out", tmp_path / "run", "--device", "cuda:7")
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "device cuda:7: " in result.output and not (tmp_path / "run").exists()


def test_an_unreachable_scheduler_is_one_line_naming_it(catalog, kitti_root, tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "SCHEDULER_TIMEOUT", 1.0, raising=False)
    result = ingest(catalog, kitti_root, tmp_path / "s.zarr", "tcp://127.0.0.1:1")
    assert result.exit_code == 1 and last_line(result).startswith(
        "Error: --scheduler tcp://127.0.0.1:1: no Dask scheduler answers there within 1 s"
    )


def test_an_object_store_that_does_not_answer_is_one_line(catalog, kitti_root, tmp_path, monkeypatch):
    pytest.importorskip("s3fs", reason="the s3 extra (s3fs) is not installed")
    monkeypatch.setenv("FSSPEC_S3", "{}")
    for key in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.setenv(key, "testing")
    storage = json.dumps({"endpoint_url": "http://127.0.0.1:1", "config_kwargs": {"retries": {"max_attempts": 1}}})
    for command in (
        ["verify", "--data", "s3://bucket/k.zarr"],
        [
            "--catalog",
            catalog,
            "ingest-kitti",
            "--root",
            kitti_root,
            "--sequences",
            "00",
            "--out",
            "s3://bucket/k.zarr",
        ],
    ):
        result = pipe(*command, "--storage-options", storage)
        assert result.exit_code == 1 and "Traceback" not in result.output, result.output
        assert last_line(result).startswith("Error: s3://bucket/k.zarr: the object store does not answer (")


def test_an_object_store_that_refuses_the_credentials_is_one_line(tmp_path, monkeypatch):
    pytest.importorskip("moto.server", reason="moto[server] is not installed")
    pytest.importorskip("s3fs", reason="the s3 extra (s3fs) is not installed")  # s3:// paths need s3fs

    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "INITIAL_NO_AUTH_ACTION_COUNT": "0"},
    )  # moto checks credentials
    try:
        monkeypatch.setenv("FSSPEC_S3", "{}")
        storage = json.dumps(
            {
                "endpoint_url": f"http://127.0.0.1:{port}",
                "key": "wrong",
                "secret": "wrong",
                "config_kwargs": {"retries": {"max_attempts": 1}},
            }
        )
        deadline = time.monotonic() + 30
        while (
            (result := pipe("verify", "--data", "s3://bucket/k.zarr", "--storage-options", storage))
            and "does not answer" in result.output
            and time.monotonic() < deadline
        ):
            time.sleep(0.5)  # the server is still starting
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert result.exit_code == 1 and last_line(result).startswith(
        "Error: s3://bucket/k.zarr: the object store refuses access ("
    ), result.output
