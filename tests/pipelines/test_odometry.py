"""`pipe odometry`: the files it writes, what it imports, its options and defaults, bad input, KISS-ICP's
dataloaders."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from deeplo import Odometry
from deeplo.evaluate.trajectory_io import read_kitti_poses, read_tum_poses
from deeplo.io.formats import kitti
from deeplo.odometry.odometry import DEFAULT_LOCAL_MAP, DEFAULT_REFINE
from deeplo.odometry.refine import RefineParams
from tests.helpers.cli import pipe
from tests.helpers.odometry import kitti_copy

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def test_cli_writes_what_register_frame_returns_in_files_the_readers_and_evo_take(real_kitti_root, tmp_path):
    result = pipe("odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert "odometry: 6 frames in" in result.output and " Hz" in result.output
    sequence = kitti.open_sequence(real_kitti_root, "00")
    odometry = Odometry()
    returned = np.array(
        [
            odometry.register_frame(kitti.correct_elevation(kitti.read_scan(p).points), t)  # the default
            for p, t in zip(sequence.scan_paths, sequence.timestamps, strict=True)
        ]
    )
    np.testing.assert_array_equal(returned, odometry.poses)
    expected = kitti.velo_to_cam(odometry.poses, sequence.velo_to_cam)  # camera 0, as the devkit wants
    lines = (tmp_path / "00.txt").read_text().splitlines()
    assert len(lines) == 6 and all(len(line.split()) == 12 for line in lines)
    poses, _ = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "00.frames.txt", dtype=np.int64), sequence.scan_indices)
    times, tum = read_tum_poses(tmp_path / "00.tum")
    np.testing.assert_allclose(times, sequence.timestamps, atol=1e-9)
    np.testing.assert_allclose(tum, expected, atol=1e-9)
    # the motion is that of the car: about 0.8 m forward a frame (camera z) at the start of KITTI 00
    assert 0.3 < np.linalg.norm(poses[-1][:3, 3]) / 5 < 1.5
    evo = pytest.importorskip("evo.tools.file_interface", reason="evo (optional test dependency) is not installed")
    np.testing.assert_allclose(
        np.array(evo.read_kitti_poses_file(str(tmp_path / "00.txt")).poses_se3), expected, atol=1e-12
    )
    np.testing.assert_allclose(evo.read_tum_trajectory_file(str(tmp_path / "00.tum")).timestamps, times)


def test_cli_without_a_checkpoint_never_imports_torch(real_kitti_root, tmp_path):
    code = (
        "import sys; from pipelines.cli import main; main(sys.argv[1:], standalone_mode=False); "
        "print('torch' in sys.modules)"
    )
    result = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "odometry",
            "--root",
            str(real_kitti_root),
            "--sequences",
            "00",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout.strip().splitlines()[-1] == "False" and (tmp_path / "00.txt").is_file()


def test_cli_plane_weight_is_the_apis(real_kitti_root, tmp_path):
    result = pipe("odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path, "--plane-weight", 0)
    assert result.exit_code == 0 and "(local map of 5, plane weight 0)" in result.output, result.output
    sequence = kitti.open_sequence(real_kitti_root, "00")
    scans = [kitti.correct_elevation(kitti.read_scan(path).points) for path in sequence.scan_paths]
    unweighted, weighted = Odometry(plane_weight=0.0), Odometry()
    for scan in scans:
        unweighted.register_frame(scan), weighted.register_frame(scan)
    poses, _ = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(poses, kitti.velo_to_cam(unweighted.poses, sequence.velo_to_cam), atol=1e-12)
    assert np.abs(weighted.poses - unweighted.poses).max() > 1e-4


def test_bad_input_is_one_line_naming_the_file(real_kitti_root, tmp_path):
    root = kitti_copy(real_kitti_root, tmp_path / "dataset")
    velodyne = root / "sequences" / "00" / "velodyne"
    (velodyne / "000003.bin").unlink()
    (velodyne / "000003.bin").mkdir()  # passes the size check, cannot be read: found only mid-stream
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert (
        result.exit_code == 1
        and result.output.strip().splitlines()[-1]
        == f"Error: {velodyne / '000003.bin'}: cannot be read (Is a directory)"
    )
    assert not (tmp_path / "out" / "00.txt").exists()
    (velodyne / "000003.bin").rmdir()
    (velodyne / "000003.bin").write_bytes(b"\0" * 17)
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 1 and f"Error: {velodyne / '000003.bin'}: size 17 bytes" in result.output
    for scan in velodyne.iterdir():
        scan.unlink()
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 1 and result.output.strip() == f"Error: {velodyne}: no .bin scans"
    assert "Traceback" not in result.output


def test_refine_and_local_map_defaults_are_the_libraries():
    help_text = " ".join(pipe("odometry", "--help").output.split())
    assert (
        "iterations of test-time refinement per scan, at most (0: the network's output as it is). Default: "
        f"{DEFAULT_REFINE}." in help_text
    )
    assert f"(1: the previous scan alone). Default: {DEFAULT_LOCAL_MAP}." in help_text
    assert f"unweighted mean). Default: {RefineParams.plane_weight}." in help_text


def test_dataloader_without_the_kiss_extra_says_what_to_install(real_kitti_root, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "kiss_icp.datasets", None)  # as if kiss-icp were not installed
    result = pipe(
        "odometry", "--dataloader", "kitti", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path
    )
    assert result.exit_code == 1 and result.output.strip() == (
        "Error: --dataloader reads scans through KISS-ICP's dataloaders: pip install 'deeplo[kiss]'"
    )


def test_dataloader_reads_through_kiss_icp(real_kitti_root, tmp_path):
    pytest.importorskip("kiss_icp.datasets", reason="kiss-icp (the kiss extra) is not installed")
    result = pipe(
        "odometry", "--dataloader", "kitti", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path / "kiss"
    )
    assert result.exit_code == 0, result.output
    through_kiss, _ = read_kitti_poses(
        tmp_path / "kiss" / "00.txt"
    )  # camera 0 too (the dataloader's apply_calibration)
    for correction, tolerance in ((True, 1e-3), (False, 0.1)):  # KISS-ICP corrects KITTI's elevation by 0.205 deg
        options = ["--kitti-correction" if correction else "--no-kitti-correction"]
        assert (
            pipe(
                "odometry", "--root", real_kitti_root, "--sequences", "00", "--out", tmp_path / "ours", *options
            ).exit_code
            == 0
        )
        ours, _ = read_kitti_poses(tmp_path / "ours" / "00.txt")
        assert np.abs(through_kiss[:, :3, 3] - ours[:, :3, 3]).max() < tolerance
    folder = tmp_path / "generic"
    folder.mkdir()
    for scan in sorted((real_kitti_root / "sequences" / "00" / "velodyne").iterdir())[:3]:
        shutil.copy(scan, folder / scan.name)
    result = pipe("odometry", "--dataloader", "generic", "--root", folder, "--out", tmp_path / "generic_out")
    assert result.exit_code == 0, result.output
    assert len((tmp_path / "generic_out" / "generic.txt").read_text().splitlines()) == 3
    assert not (tmp_path / "generic_out" / "generic.tum").exists()  # a folder of scans has no timestamps
    result = pipe("odometry", "--dataloader", "nope", "--root", folder, "--out", tmp_path / "x")
    assert result.exit_code == 1 and "unknown dataloader 'nope'" in result.output
