"""`pipe ingest-scans`: a store of scans read through KISS-ICP's dataloaders."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.io.store import PARAMETER_KEYS, open_group
from deeplo.synth.kitti import write_kitti_sequence
from tests.helpers.cli import pipe

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def test_ingest_scans_writes_the_store_ingest_kitti_writes_and_train_runs_on_it(tmp_path):
    pytest.importorskip("kiss_icp.datasets", reason="kiss-icp (the kiss extra) is not installed")
    root = tmp_path / "dataset"
    write_kitti_sequence(root, "00", n_frames=6, seed=3)
    url, reference = str(tmp_path / "scans.zarr"), str(tmp_path / "kitti.zarr")
    result = pipe(
        "ingest-scans", "--dataloader", "kitti", "--root", root, "--sequences", "00", "--out", url, "--dask-workers", 1
    )
    assert result.exit_code == 0, result.output
    assert (
        pipe("ingest-kitti", "--root", root, "--sequences", "00", "--out", reference, "--dask-workers", 1).exit_code
        == 0
    )
    ours, theirs = open_group(url, "00"), open_group(reference, "00")
    assert {k: v for k, v in ours.attrs.items() if k in PARAMETER_KEYS} == {
        k: v for k, v in theirs.attrs.items() if k in PARAMETER_KEYS
    }
    np.testing.assert_allclose(ours["pose"][:], theirs["pose"][:], atol=1e-6)  # the dataloader's ground truth
    np.testing.assert_allclose(ours["timestamp"][:], theirs["timestamp"][:])
    assert ours["done"][:].all() and ours.attrs["dataloader"] == "kitti"
    # the maps are those of the dataloader's scans (KISS-ICP corrects KITTI's elevation by 0.2 deg): close, not equal
    assert 0 < np.median(np.abs(ours["vertex"][2] - theirs["vertex"][2])) < 0.05
    run = tmp_path / "run"
    result = pipe(
        "train",
        "--data",
        f"{url}:00",
        "--mode",
        "sup",
        "--max-steps",
        1,
        "--batch-size",
        2,
        "--loader-workers",
        0,
        "--device",
        "cpu",
        "--out",
        run,
    )
    assert result.exit_code == 0, result.output
    assert (run / "last.pt").is_file()
    folder = tmp_path / "generic"  # no ground truth: NaN poses; a bad dataloader name is one line
    folder.mkdir()
    result = pipe("ingest-scans", "--dataloader", "generic", "--root", folder, "--out", url, "--dask-workers", 1)
    assert result.exit_code == 1 and result.output.count("\n") == 1 and str(folder) in result.output
