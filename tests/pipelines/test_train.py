"""`pipe train`: the run folder, data specs, the catalog's splits, torchrun."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from deeplo.io.store import MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.network.checkpoint import load_checkpoint
from pipelines.train import command, parse_data
from tests.helpers import changed_catalog
from tests.helpers.training import SMALL

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_pipe_train_writes_the_run_folder(pairs_store, tmp_path):
    out = tmp_path / "run"
    args = ["--data", f"{pairs_store}:00", "--val", f"{pairs_store}:held", "--out", str(out), "--mode", "sup",
            "--epochs", "2", "--batch-size", "8", "--loader-workers", "0", "--device", "cpu", "--width", "8",
            "--seed", "3"]  # fmt: skip
    result = CliRunner().invoke(command, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert {"config.json", "metrics.jsonl", "last.pt", "best.pt"} <= {p.name for p in out.iterdir()}
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["betas"] == [0.9, 0.99] and resolved["weight_decay"] == 1e-5 and resolved["lr_gamma"] == 0.5
    assert resolved["seed"] == 3 and resolved["model"]["wrap"] is True and resolved["amp"] is False  # fp32 by default
    assert resolved["val"] == [[pairs_store, "held"]]
    epochs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if "val_t_err" in line]
    assert len(epochs) == 2 and "val_r_err" in epochs[0] and epochs[0]["val_pairs"] == 3
    checkpoint = load_checkpoint(out / "last.pt")
    assert checkpoint["step"] == 4 and checkpoint["architecture"] == resolved["model"]
    assert checkpoint["projection"] == SMALL.as_dict() and checkpoint["normals"] == NormalParams().as_dict()
    assert checkpoint["fingerprint"] == [
        {
            "url": pairs_store,
            "group": "00",
            "projection": SMALL.as_dict(),
            "normals": NormalParams().as_dict(),
            "codec": MapCodec(name="lossless").as_dict(),
        }
    ]


def test_data_specs_name_groups_or_the_whole_store(pairs_store):
    assert parse_data(f"{pairs_store}:00") == [(pairs_store, "00")]
    assert parse_data(pairs_store) == [(pairs_store, g) for g in ("00", "held", "nanmap", "nogt")]
    assert parse_data(pairs_store, "00,held") == [(pairs_store, "00"), (pairs_store, "held")]
    assert parse_data("s3://bucket/kitti.zarr:00,01") == [
        ("s3://bucket/kitti.zarr", "00"),
        ("s3://bucket/kitti.zarr", "01"),
    ]


def test_torchrun_with_two_cpu_processes(pairs_store, tmp_path):
    out = tmp_path / "ddp"
    args = ["--data", f"{pairs_store}:00", "--val", f"{pairs_store}:held", "--out", str(out), "--device", "cpu",
            "--loader-workers", "0", "--batch-size", "2", "--max-steps", "3", "--width", "8",
            "--log-every", "1"]  # fmt: skip
    run = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         "-m", "pipelines.train", *args],
        capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    assert load_checkpoint(out / "last.pt")["step"] == 3
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3]  # rank 0 alone logs


def test_pipe_train_takes_catalog_splits_and_never_validates_on_test_or_train(pairs_store, tmp_path, monkeypatch):
    from pipelines.cli import main

    def point_at_the_store(catalog):
        catalog["kitti"]["store"]["url"] = pairs_store
        catalog["kitti"]["sequences"] = ["00", "held", "nanmap", "nogt"]
        catalog["kitti"]["splits"] = {"train": ["00"], "test": ["held"]}

    path = changed_catalog(point_at_the_store, tmp_path, "catalog.yaml")
    monkeypatch.setitem(main.commands, "train", command)
    out = tmp_path / "run"
    args = [
        "--catalog",
        str(path),
        "train",
        "--out",
        str(out),
        "--max-steps",
        "1",
        "--loader-workers",
        "0",
        "--width",
        "8",
    ]
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    resolved = json.loads((out / "config.json").read_text())
    assert resolved["train"] == [[pairs_store, "00"]] and resolved["val"] == []  # no validation unless --val
    assert (out / "last.pt").is_file() and not (out / "best.pt").exists()
    missing = CliRunner().invoke(main, [*args[:3], "--split", "nope", *args[3:]])
    assert missing.exit_code != 0 and "no split 'nope'" in missing.output
    refusals = {
        f"{pairs_store}:held": f"--val {pairs_store}:held is in the catalog's kitti test split",
        f"file://{pairs_store}/:held": "held is in the catalog's kitti test split",  # the same store, spelled otherwise
        f"{pairs_store}:00,nogt": f"--val {pairs_store}:00 is also a training group",
    }
    for spec, message in refusals.items():
        refused = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "refused"), "--val", spec])
        assert refused.exit_code == 1 and message in refused.output, refused.output
        assert "Traceback" not in refused.output and not (tmp_path / "refused").exists()
