"""`pipe ingest-kitti` end to end: content, codecs, workers, schedulers, store URLs, resume, other parameters."""

from __future__ import annotations

import shutil

import numpy as np
from distributed import LocalCluster

from deeplo.io.formats import kitti
from deeplo.io.store import open_group, open_store, read_layout
from deeplo.maps.scan import scan_maps
from deeplo.synth.kitti import write_kitti_sequence
from tests.helpers import REPO_CATALOG
from tests.helpers.ingest import ingest, read_group


def test_real_frames_are_stored_with_poses_times_and_indices(real_kitti_root, tmp_path):
    store = tmp_path / "real.zarr"
    result = ingest(REPO_CATALOG, real_kitti_root, store, "--dask-workers", "1", "--codec", "lossless")
    assert result.exit_code == 0, result.output
    assert "6 frames" in result.output and "outside the vertical FOV" in result.output
    stored = read_group(store)
    np.testing.assert_array_equal(stored["source_index"], np.arange(6))
    assert stored["done"].all()
    sequence = kitti.open_sequence(real_kitti_root, "00")
    tr = sequence.velo_to_cam
    # back to the camera frame, the stored Velodyne poses are the lines of poses/00.txt
    poses_cam = kitti.read_poses(real_kitti_root / "poses/00.txt")[0][:6]
    np.testing.assert_allclose(tr @ stored["pose"] @ np.linalg.inv(tr), poses_cam, atol=1e-12)
    times = kitti.read_times(real_kitti_root / "sequences/00/times.txt")[:6]
    np.testing.assert_array_equal(stored["timestamp"], times)
    # lossless: the stored maps are exactly what the library computes from the raw scan
    layout = read_layout(open_group(str(store), "00"))
    vertex, normal = scan_maps(kitti.read_scan(sequence.scan_paths[4]).points, layout.projection, layout.normals)
    np.testing.assert_array_equal(stored["vertex"][4], vertex)
    np.testing.assert_array_equal(stored["normal"][4], normal)
    attrs = open_group(str(store), "00").attrs
    assert attrs["projection"]["width"] == 720 and attrs["normals"]["range_gate"] == 0.5
    np.testing.assert_array_equal(attrs["velo_to_cam"], tr)
    assert len(attrs["calibration"]["P0"]) == 12


def test_quantized_codec_keeps_vertices_within_2mm_and_normals_within_0_1_deg(real_kitti_root, tmp_path):
    store = tmp_path / "quantized.zarr"
    assert ingest(REPO_CATALOG, real_kitti_root, store, "--dask-workers", "1").exit_code == 0
    stored = read_group(store)
    sequence = kitti.open_sequence(real_kitti_root, "00")
    layout = read_layout(open_group(str(store), "00"))
    vertex, normal = scan_maps(kitti.read_scan(sequence.scan_paths[2]).points, layout.projection, layout.normals)
    assert np.abs(stored["vertex"][2] - vertex).max() <= 0.002
    valid = np.linalg.norm(normal, axis=0) > 0
    assert stored["normal"].dtype == np.float16
    decoded, exact = stored["normal"][2][:, valid].astype(np.float64).T, normal[:, valid].astype(np.float64).T
    angle = np.arctan2(np.linalg.norm(np.cross(decoded, exact), axis=1), np.einsum("ij,ij->i", decoded, exact))
    assert np.degrees(angle).max() < 0.1
    assert ((np.linalg.norm(stored["vertex"][2], axis=0) > 0) == (np.linalg.norm(vertex, axis=0) > 0)).all()


def test_generated_poses_read_back_in_the_velodyne_frame(generated_root, one_worker_store):
    stored = read_group(one_worker_store)
    expected = write_kitti_sequence(generated_root.parent / "again", "00", n_frames=20, seed=3)
    np.testing.assert_allclose(stored["pose"], expected, atol=1e-9)


def test_two_workers_write_the_same_store_as_one(generated_root, small_shards, one_worker_store, tmp_path):
    store = tmp_path / "two.zarr"
    assert ingest(small_shards, generated_root, store, "--dask-workers", "2").exit_code == 0
    one, two = read_group(one_worker_store), read_group(store)
    for name in one:
        np.testing.assert_array_equal(one[name], two[name], err_msg=name)


def test_store_urls_are_accepted(generated_root, small_shards, one_worker_store, tmp_path):
    url = f"file://{tmp_path / 'url.zarr'}"
    assert ingest(small_shards, generated_root, url, "--dask-workers", "1").exit_code == 0
    np.testing.assert_array_equal(open_group(url, "00")["normal"][:], read_group(one_worker_store)["normal"])


def test_an_existing_scheduler_is_used_by_address(generated_root, small_shards, one_worker_store, tmp_path):
    store = tmp_path / "remote.zarr"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        result = ingest(small_shards, generated_root, store, "--scheduler", cluster.scheduler_address)
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(read_group(store)["vertex"], read_group(one_worker_store)["vertex"])


def test_interrupted_ingest_resumes_and_a_finished_one_rewrites_nothing(
    generated_root, small_shards, one_worker_store, tmp_path
):
    store = tmp_path / "resumed.zarr"
    shutil.copytree(one_worker_store, store)
    target = open_store(str(store), mode="r+", consolidated=False)["00"]
    # as if killed after the first two of five blocks: later blocks missing or half written
    target["done"][8:] = False
    target["vertex"][8:12] = 0.0
    target["normal"][12:20] = 0.0
    result = ingest(small_shards, generated_root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    assert "12 to do" in result.output
    expected, resumed = read_group(one_worker_store), read_group(store)
    for name in expected:
        np.testing.assert_array_equal(resumed[name], expected[name], err_msg=name)
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file() and "c" in p.parts}
    result = ingest(small_shards, generated_root, store, "--dask-workers", "1")
    assert "already done, nothing rewritten" in result.output
    assert before == {p: p.stat().st_mtime_ns for p in before}


def test_other_parameters_are_refused_unless_overwrite(generated_root, one_worker_store, tmp_path):
    store = tmp_path / "mismatch.zarr"
    shutil.copytree(one_worker_store, store)
    result = ingest(REPO_CATALOG, generated_root, store, "--dask-workers", "1")  # 32 frames a block, not 4
    assert result.exit_code != 0 and "frames_per_block" in result.output and "--overwrite" in result.output
    assert ingest(REPO_CATALOG, generated_root, store, "--dask-workers", "1", "--overwrite").exit_code == 0
    assert open_group(str(store), "00").attrs["frames_per_block"] == 32
