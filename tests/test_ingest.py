"""`pipe ingest-kitti` end to end: content, resume, workers, schedulers, bad input, the catalog."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from distributed import Client, LocalCluster

from deeplo.io import store as store_module
from deeplo.io.catalog import CatalogError, layout as catalog_layout, load_catalog
from deeplo.io.formats import kitti
from deeplo.io.ingest.kitti import kitti_block as ingest_block
from deeplo.io.store import FrameTable, open_group, open_store, read_layout
from deeplo.maps.scan import scan_maps
from deeplo.synth.kitti import write_kitti_sequence
from pipelines.cli import main
from pipelines.options import parse_sequences
from tests.helpers import REPO_CATALOG, changed_catalog


def make_catalog(tmp_path: Path, **store_changes) -> Path:
    return changed_catalog(lambda data: data["kitti"]["store"].update(store_changes), tmp_path, "catalog.yaml")


def ingest(catalog: Path, root: Path, store: Path | str, *extra: str, sequences: str = "00"):
    args = [
        "--catalog",
        str(catalog),
        "ingest-kitti",
        "--root",
        str(root),
        "--sequences",
        sequences,
        "--out",
        str(store),
        *extra,
    ]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def tree_digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def generated_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti") / "dataset"
    write_kitti_sequence(root, "00", n_frames=20, seed=3)
    return root


@pytest.fixture(scope="module")
def small_shards(tmp_path_factory) -> Path:
    return make_catalog(tmp_path_factory.mktemp("catalog"), frames_per_block=4)


@pytest.fixture(scope="module")
def one_worker_store(generated_root, small_shards, tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("store") / "kitti.zarr"
    result = ingest(small_shards, generated_root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    return store


def read_group(store: Path, group: str = "00") -> dict[str, np.ndarray]:
    target = open_group(str(store), group)
    return {name: target[name][:] for name in ("vertex", "normal", "pose", "timestamp", "source_index", "done")}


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


def copy_dataset(root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "dataset"
    shutil.copytree(root, copy)
    return copy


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


def test_sequence_lists_parse_and_bad_ones_are_refused():
    assert parse_sequences("00,02-04") == ["00", "02", "03", "04"]
    assert parse_sequences("9-11") == ["9", "10", "11"]
    result = CliRunner().invoke(main, ["--catalog", str(REPO_CATALOG), "ingest-kitti", "--sequences", "00,x3"])
    assert result.exit_code == 2 and "'x3' is not a sequence number" in result.output


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["kitti"].update(colour="red"), "unknown key 'kitti.colour'"),
        (
            lambda d: d["kitti"]["projection"].update(res_h="half"),
            "kitti.projection.res_h must be a number, got 'half'",
        ),
        (lambda d: d["kitti"]["store"].pop("url"), "missing key 'kitti.store.url'"),
        (lambda d: d["kitti"]["projection"].update(width=700), "disagree with the field of view"),
        (lambda d: d["kitti"]["splits"].update(test=["42"]), "unknown entries ['42']"),
    ],
)
def test_catalog_is_validated_on_load(change, message, tmp_path):
    path = changed_catalog(change, tmp_path)
    with pytest.raises(CatalogError, match="bad.yaml") as error:
        load_catalog(path)
    assert message in str(error.value)
    result = CliRunner().invoke(main, ["--catalog", str(path), "ingest-kitti"])
    assert result.exit_code != 0 and message in result.output


# --- changed inputs, odd scans, unwritable outputs --------------------------------------------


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


def test_points_beyond_the_codec_and_huge_coordinates_are_dropped_and_counted_without_warnings(
    generated_root, tmp_path
):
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


# --- the fault suite: kill -9, then the rerun gives the same bytes -------------------------------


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
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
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
