"""Trajectory files of a store's groups (`deeplo.evaluate.trajectories`): camera and Velodyne frames, frame
numbers, read by evo as they are."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deeplo.evaluate.trajectories import group_poses, read_trajectory, write_trajectory
from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.io.formats.kitti import velo_to_cam
from deeplo.synth.kitti import velo_to_cam0
from tests.helpers.cli import run
from tests.helpers.evaluate import pose_store


def test_writer_camera_velodyne_round_trip(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"00": 50})
    group = group_poses(url, "00")
    poses = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    paths = write_trajectory(tmp_path / "out", group, poses)
    written, frames = read_kitti_poses(paths["txt"])
    np.testing.assert_array_equal(frames, np.arange(50))
    np.testing.assert_allclose(written, velo_to_cam(poses, velo_to_cam0()), atol=1e-12)
    back, rows = read_trajectory(paths["txt"], group)
    np.testing.assert_allclose(back, poses, atol=1e-12)
    np.testing.assert_array_equal(np.load(paths["npy"]), poses)
    tum = np.loadtxt(paths["tum"])
    np.testing.assert_allclose(tum[:, 0], group.timestamp)
    np.testing.assert_allclose(tum[:, 1:4], written[:, :3, 3], atol=1e-12)


def test_writer_sensor_frame_and_frame_numbers(tmp_path):
    index, name = np.arange(0, 600, 2), "2014-05-14-13-50-20"  # RobotCar submaps: every few scans
    url = pose_store(tmp_path / "oxford.zarr", {name: 300}, kitti=False, source_index=index)
    group = group_poses(url, name)
    assert group.plane == "xy"
    paths = write_trajectory(tmp_path / "out", group, group.ground_truth)
    assert {len(line.split()) for line in paths["txt"].read_text().splitlines()} == {12}
    np.testing.assert_array_equal(np.loadtxt(paths["frames"], dtype=np.int64), index)
    written, frames = read_kitti_poses(paths["txt"])
    np.testing.assert_array_equal(frames, index)  # from the sidecar <name>.frames.txt
    np.testing.assert_allclose(written, group.ground_truth, atol=1e-12)
    assert np.array_equal(read_trajectory(paths["txt"], group)[1], np.arange(300))
    run("evaluate", "--pred", tmp_path / "out", "--data", url, "--sequences", name, "--out", tmp_path / "eval")
    numbers = json.loads((tmp_path / "eval" / "metrics.json").read_text())["methods"]["out"]["sequences"][name]
    assert numbers["frames"] == 300 and numbers["segments"] > 0
    assert numbers["t_rel"] == pytest.approx(0.0, abs=1e-9)


def test_evo_reads_the_trajectory_files_as_they_are(tmp_path):
    file_interface = pytest.importorskip(
        "evo.tools.file_interface", reason="evo (optional test dependency) not installed"
    )
    url = pose_store(tmp_path / "kitti.zarr", {"00": 50}, source_index=np.arange(11, 61))  # a partial KITTI sequence
    group = group_poses(url, "00")
    poses = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    poses[[0, 7]] = np.nan  # rows a method has no pose for
    poses = np.linalg.inv(poses[1]) @ poses
    paths = write_trajectory(tmp_path / "out", group, poses)
    posed = np.setdiff1d(np.arange(50), [0, 7])
    kitti = file_interface.read_kitti_poses_file(str(paths["txt"]))
    np.testing.assert_allclose(np.array(kitti.poses_se3), group.to_output(poses[posed]), atol=1e-12)
    tum = file_interface.read_tum_trajectory_file(str(paths["tum"]))
    np.testing.assert_allclose(tum.timestamps, group.timestamp[posed], atol=1e-9)
    np.testing.assert_allclose(tum.positions_xyz, group.to_output(poses[posed])[:, :3, 3], atol=1e-12)
    back, rows = read_trajectory(paths["txt"], group)
    np.testing.assert_array_equal(rows, posed)
    np.testing.assert_allclose(back, poses[posed], atol=1e-12)
