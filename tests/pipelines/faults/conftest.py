"""The fault suite's data: a generated 12-scan KITTI sequence, a catalog of small maps, one Dask cluster for the
in-process ingests and the store they write; copies of the dataset and of the store to damage."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from distributed import LocalCluster

from deeplo.synth.kitti import write_kitti_sequence
from tests.helpers import changed_catalog
from tests.helpers.faults import ingest


@pytest.fixture(scope="package")
def kitti_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti") / "dataset"
    write_kitti_sequence(root, "00", n_frames=12, seed=11)
    return root


def small_maps(data: dict) -> None:
    """Blocks of 4 frames and 13 x 180 maps (2 deg pixels): stores and training steps that take little time."""
    data["kitti"]["store"]["frames_per_block"] = 4
    data["kitti"]["projection"].update(res_h=2.0, res_v=2.0, width=180, height=13)


@pytest.fixture(scope="package")
def catalog(tmp_path_factory) -> Path:
    return changed_catalog(small_maps, tmp_path_factory.mktemp("c"), "catalog.yaml")


@pytest.fixture(scope="package")
def scheduler():
    """One local cluster for the in-process ingests (a cluster of their own costs seconds each)."""
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


@pytest.fixture(scope="package")
def done_store(kitti_root, catalog, scheduler, tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("store") / "kitti.zarr"
    result = ingest(catalog, kitti_root, store, scheduler)
    assert result.exit_code == 0, result.output
    return store


@pytest.fixture
def root(kitti_root, tmp_path) -> Path:
    """A copy of the generated KITTI dataset folder, to damage."""
    copy = tmp_path / "dataset"
    shutil.copytree(kitti_root, copy)
    return copy


@pytest.fixture
def store(done_store, tmp_path) -> Path:
    """A copy of the complete store, to damage."""
    copy = tmp_path / "kitti.zarr"
    shutil.copytree(done_store, copy)
    return copy
