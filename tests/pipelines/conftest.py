"""`pipe ingest-kitti`'s data: a generated 20-scan KITTI sequence, a catalog of 4-frame blocks and the store
one Dask worker builds from them (tests/pipelines/faults and tests/pipelines/oxford add their own)."""

from __future__ import annotations

from pathlib import Path

import pytest

from deeplo.synth.kitti import write_kitti_sequence
from tests.helpers.ingest import ingest, make_catalog


@pytest.fixture(scope="package")
def generated_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti") / "dataset"
    write_kitti_sequence(root, "00", n_frames=20, seed=3)
    return root


@pytest.fixture(scope="package")
def small_shards(tmp_path_factory) -> Path:
    return make_catalog(tmp_path_factory.mktemp("catalog"), frames_per_block=4)


@pytest.fixture(scope="package")
def one_worker_store(generated_root, small_shards, tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("store") / "kitti.zarr"
    result = ingest(small_shards, generated_root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    return store
