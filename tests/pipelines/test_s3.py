"""Object storage for real: ingest -> verify -> train (loader workers reading) -> infer against a local S3 server
(moto's server mode on 127.0.0.1, started and stopped here), with the same bytes as the same run on a local store."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import fsspec
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from deeplo.synth.kitti import write_kitti_sequence
from pipelines.cli import main
from tests.helpers import changed_catalog, free_port

s3fs = pytest.importorskip("s3fs", reason="the s3 extra (s3fs) is not installed")
pytest.importorskip("moto.server", reason="moto[server] is not installed")
pytest.importorskip("flask", reason="moto[server] is not installed")

BUCKET = "deeplo-test"
CREDENTIALS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}


@pytest.fixture(scope="module")
def s3_server():
    """A moto S3 server on 127.0.0.1 for this module (at most 30 s to come up), with one bucket."""
    port = free_port()
    endpoint = f"http://127.0.0.1:{port}"
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, **CREDENTIALS},
    )
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                urllib.request.urlopen(endpoint, timeout=1)
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    pytest.fail(f"moto server did not start on {endpoint}")
                time.sleep(0.2)
        s3fs.S3FileSystem(endpoint_url=endpoint, key="testing", secret="testing").mkdir(BUCKET)
        yield endpoint
    finally:
        server.terminate()
        server.wait(timeout=10)


def invoke(*args, storage: str | None = None):
    extra = ("--storage-options", storage) if storage else ()
    result = CliRunner().invoke(main, [*map(str, args), *extra], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def test_ingest_train_infer_on_s3_match_a_local_run(s3_server, tmp_path, monkeypatch):
    for key, value in CREDENTIALS.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("FSSPEC_S3", "{}")  # --storage-options sets both: restored after the test
    monkeypatch.setitem(fsspec.config.conf, "s3", {})
    storage = json.dumps({"endpoint_url": s3_server, "key": "testing", "secret": "testing"})
    root = tmp_path / "dataset"
    write_kitti_sequence(root, "00", n_frames=6, seed=2)
    catalog = changed_catalog(
        lambda data: data["kitti"]["store"].update(frames_per_block=2, sharded=True), tmp_path, "c.yaml"
    )
    stores = {"local": str(tmp_path / "kitti.zarr"), "s3": f"s3://{BUCKET}/kitti.zarr"}
    weights = {}
    for kind, url in stores.items():
        options = storage if kind == "s3" else None
        invoke(
            "--catalog",
            catalog,
            "ingest-kitti",
            "--root",
            root,
            "--sequences",
            "00",
            "--out",
            url,
            "--dask-workers",
            1,
            storage=options,
        )
        assert "intact" in invoke("verify", "--data", url, storage=options).output
        run = tmp_path / f"run_{kind}"
        invoke(
            "train",
            "--data",
            f"{url}:00",
            "--out",
            run,
            "--mode",
            "sup",
            "--max-steps",
            2,
            "--batch-size",
            2,
            "--loader-workers",
            1,
            "--device",
            "cpu",
            "--width",
            8,
            "--seed",
            3,
            "--threads",
            1,  # the default follows the load, and another thread count sums in another order
            storage=options,
        )
        weights[kind] = torch.load(run / "last.pt", weights_only=True)["model"]
        invoke(
            "infer",
            "--checkpoint",
            run / "last.pt",
            "--data",
            url,
            "--sequences",
            "00",
            "--out",
            tmp_path / f"pred_{kind}",
            "--device",
            "cpu",
            "--loader-workers",
            1,
            "--threads",
            1,
            storage=options,
        )

    fs = s3fs.S3FileSystem(endpoint_url=s3_server, key="testing", secret="testing")
    local = Path(stores["local"])
    files = sorted(p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file())
    assert any("/vertex/c/" in f for f in files)
    remote = sorted(key.removeprefix(f"{BUCKET}/kitti.zarr/") for key in fs.find(f"{BUCKET}/kitti.zarr"))
    assert remote == files
    for name in files:  # every array byte (chunks, shards, metadata) as in the local store
        assert fs.cat(f"{BUCKET}/kitti.zarr/{name}") == (local / name).read_bytes(), name
    for name, tensor in weights["local"].items():
        assert torch.equal(tensor, weights["s3"][name]), name
    np.testing.assert_array_equal(np.load(tmp_path / "pred_s3" / "00.npy"), np.load(tmp_path / "pred_local" / "00.npy"))
