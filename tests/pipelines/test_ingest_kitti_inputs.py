"""`pipe ingest-kitti` on bad or odd input and unusable outputs: one clear line, the store untouched, odd
points and scans counted."""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from deeplo.io import store as store_module
from deeplo.io.catalog import layout as catalog_layout, load_catalog
from deeplo.io.formats import kitti
from deeplo.io.ingest.kitti import kitti_block as ingest_block
from deeplo.io.store import FrameTable, open_group, open_store
from tests.helpers import REPO_CATALOG, tree_digest
from tests.helpers.ingest import copy_dataset, ingest, read_group


def truncate_scan(root: Path) -> Path:
    path = root / "sequences/00/velodyne/000005.bin"
    path.write_bytes(path.read_bytes()[:-7])
    return path


def short_poses(root: Path) -> Path:
    path = root / "poses/00.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:10]) + "\n")
    return path


def bad_pose_line(root: Path) -> Path:
    path = root / "poses/00.txt"
    lines = path.read_text().splitlines()
    lines[3] = " ".join(lines[3].split()[:11])
    path.write_text("\n".join(lines) + "\n")
    return path


def calib_without_tr(root: Path) -> Path:
    path = root / "sequences/00/calib.txt"
    path.write_text("\n".join(line for line in path.read_text().splitlines() if not line.startswith("Tr")) + "\n")
    return path


def empty_velodyne(root: Path) -> Path:
    folder = root / "sequences/00/velodyne"
    for scan in folder.glob("*.bin"):
        scan.unlink()
    return folder


def missing_sequence(root: Path) -> Path:
    shutil.rmtree(root / "sequences/00")
    return root / "sequences/00"


@pytest.mark.parametrize(
    ("corrupt", "problem"),
    [
        (truncate_scan, "not a multiple of 16"),
        (short_poses, "lines, but scan"),
        (bad_pose_line, "expected 12 numbers"),
        (calib_without_tr, "no 'Tr'"),
        (empty_velodyne, "no .bin scans"),
        (missing_sequence, "sequence folder not found"),
    ],
)
def test_bad_input_is_one_clear_error_and_the_store_is_untouched(
    corrupt, problem, generated_root, small_shards, one_worker_store, tmp_path
):
    root = copy_dataset(generated_root, tmp_path)
    culprit = corrupt(root)
    store = tmp_path / "kept.zarr"
    shutil.copytree(one_worker_store, store)
    before = tree_digest(store)
    result = ingest(small_shards, root, store, "--dask-workers", "1", "--overwrite")
    assert result.exit_code != 0
    message = result.output.strip().splitlines()[-1]
    assert str(culprit) in message and problem in message
    assert tree_digest(store) == before


def test_non_finite_points_are_dropped_and_counted(generated_root, tmp_path):
    root = copy_dataset(generated_root, tmp_path)
    path = root / "sequences/00/velodyne/000002.bin"
    points = np.fromfile(path, np.float32).reshape(-1, 4)
    points[:5, 0] = np.nan
    points[5:7, 2] = np.inf
    points.tofile(path)
    scan = kitti.read_scan(path)
    assert scan.dropped_nonfinite == 7 and np.isfinite(scan.points).all()
    result = ingest(REPO_CATALOG, root, tmp_path / "s.zarr", "--dask-workers", "1")
    assert result.exit_code == 0 and "7 non-finite points dropped" in result.output


def test_changed_inputs_are_refused_naming_them_unless_overwrite(
    generated_root, small_shards, one_worker_store, tmp_path
):
    root = copy_dataset(generated_root, tmp_path)
    store = tmp_path / "built.zarr"
    assert ingest(small_shards, root, store, "--dask-workers", "1").exit_code == 0
    poses = root / "poses/00.txt"
    lines = poses.read_text().splitlines()
    lines[3] = " ".join(f"{float(v) + 0.5:.6e}" if i == 3 else v for i, v in enumerate(lines[3].split()))
    poses.write_text("\n".join(lines) + "\n")
    scan = root / "sequences/00/velodyne/000004.bin"
    scan.write_bytes(scan.read_bytes()[:-160])
    result = ingest(small_shards, root, store, "--dask-workers", "1")
    assert result.exit_code == 1
    assert result.output.strip().splitlines()[-1] == (
        f"Error: {store}/00: inputs changed since the group was built: poses/00.txt, "
        "sequences/00/velodyne (scan sizes or modification times); rerun with --overwrite to rebuild it"
    )
    result = ingest(small_shards, root, store, "--dask-workers", "1", "--overwrite")
    assert result.exit_code == 0, result.output
    np.testing.assert_allclose(read_group(store)["pose"][3], kitti.open_sequence(root, "00").poses_velo[3], atol=1e-12)
    assert "already done, nothing rewritten" in ingest(small_shards, root, store, "--dask-workers", "1").output


def test_empty_and_near_empty_scans_are_counted_and_flagged(generated_root, small_shards, tmp_path):
    root = copy_dataset(generated_root, tmp_path)
    (root / "sequences/00/velodyne/000003.bin").write_bytes(b"")
    np.array([[5.0, 1.0, -1.0, 0.5]], np.float32).tofile(root / "sequences/00/velodyne/000007.bin")
    store = tmp_path / "empty.zarr"
    result = ingest(small_shards, root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    assert "2 empty or near-empty frames (under 1% of pixels filled: 000003, 000007)" in result.output
    group = open_group(str(store), "00")
    np.testing.assert_array_equal(store_module.sparse_frames(group), [3, 7])
    assert group["occupied"][3] == 0 and group["occupied"][7] == 1 and group["occupied"][0] > 10_000
    assert "2 empty or near-empty frames" in ingest(small_shards, root, store, "--dask-workers", "1").output


def test_points_beyond_the_codec_or_huge_are_dropped_and_counted_without_warnings(generated_root, tmp_path):
    root = copy_dataset(generated_root, tmp_path)
    path = root / "sequences/00/velodyne/000002.bin"
    points = np.fromfile(path, np.float32).reshape(-1, 4)
    points[:3, :3] = [[150.0, 2.0, 1.0], [1e30, 0.0, 0.0], [3.0, -1e30, 1e30]]  # an Ouster's 150 m, and corrupt values
    points.tofile(path)
    layout = catalog_layout(load_catalog(REPO_CATALOG)["kitti"])
    sequence = kitti.open_sequence(root, "00")
    url = str(tmp_path / "far.zarr")
    frames = FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)
    store_module.prepare_group(url, "00", layout, frames, {})
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # numpy's overflow warnings
        counts = ingest_block("00", 0, 20, (url, [str(p) for p in sequence.scan_paths], layout))
    assert counts["beyond_range"] == 3 and counts["frames"] == 20
    vertex = open_store(url, consolidated=False)["00"]["vertex"][2]
    assert np.abs(vertex).max() < 128
    result = ingest(REPO_CATALOG, root, tmp_path / "cli.zarr", "--dask-workers", "1")
    assert result.exit_code == 0 and "3 points beyond the codec's +-128 m dropped" in result.output


def test_an_error_inside_a_dask_task_is_one_line_naming_the_scan(generated_root, small_shards, tmp_path):
    root = copy_dataset(generated_root, tmp_path)
    scan = root / "sequences/00/velodyne/000009.bin"
    scan.unlink()
    scan.mkdir()  # passes the size check (a folder's size is a multiple of 16) and fails on the worker
    result = ingest(small_shards, root, tmp_path / "s.zarr", "--dask-workers", "1")
    assert result.exit_code == 1 and "Traceback" not in result.output and "Compute Failed" not in result.output
    assert (
        result.output.strip().splitlines()[-1] == f"Error: {tmp_path / 's.zarr'}/00 frames 8-11: {scan}: Is a directory"
    )


def test_unusable_outputs_are_one_line(generated_root, small_shards, tmp_path):
    afile = tmp_path / "a_file"
    afile.write_text("x")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    cases = {
        afile: f"{afile}: is a file, not a store folder",
        afile / "kitti.zarr": f"{afile / 'kitti.zarr'}: cannot be created, {afile} is a file",
        mine: f"{mine}: a non-empty folder that is not a zarr store; give a new or empty folder",
    }
    for out, message in cases.items():
        result = ingest(small_shards, generated_root, out, "--dask-workers", "1")
        assert result.exit_code == 1 and result.output.strip().splitlines()[-1] == f"Error: {message}"
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_folder_is_one_line(generated_root, small_shards, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        result = ingest(small_shards, generated_root, locked / "kitti.zarr", "--dask-workers", "1")
    finally:
        locked.chmod(0o755)
    assert result.exit_code == 1
    assert (
        result.output.strip().splitlines()[-1]
        == f"Error: {locked / 'kitti.zarr'}: cannot be created, no permission to write in {locked}"
    )
