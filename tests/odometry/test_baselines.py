"""The baselines (`deeplo.odometry.baselines`): identity, constant velocity, StereoVO in the robot frame,
KISS-ICP as its own pipeline gives it."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.evaluate.trajectories import GroupPoses, group_poses
from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.geometry.se3 import euler_from_pose, relative
from deeplo.io.formats import kitti, robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT
from deeplo.odometry.baselines import constant_velocity, identity, kiss_icp_available, run_baseline
from tests.helpers import shared_dataset
from tests.helpers.cli import run
from tests.helpers.evaluate import pose_store


def test_baselines(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"00": 200})
    group = group_poses(url, "00")
    np.testing.assert_array_equal(identity(group), np.tile(np.eye(4), (200, 1, 1)))
    poses = constant_velocity(group)
    motions = relative(poses[:-1], poses[1:])
    np.testing.assert_allclose(motions, np.repeat(motions[:1], 199, axis=0), atol=1e-9)
    mean_step = np.linalg.norm(group.relative_ground_truth()[:, :3, 3].mean(axis=0))
    assert np.linalg.norm(motions[0, :3, 3]) == pytest.approx(mean_step)
    with pytest.raises(ValueError, match="unknown baseline"):
        run_baseline("zero", group)


def test_stereo_vo_is_the_vo_in_the_robot_frame_and_never_extrapolated(tmp_path):
    name = "2014-05-14-13-50-20"
    url = pose_store(tmp_path / "oxford.zarr", {name: 100}, kitti=False)  # robot-frame poses, 10 Hz
    group = group_poses(url, name)
    stereo = group.ground_truth[20:71] @ T_VEHICLE_ROBOT  # the stereo camera (vehicle) frame, over rows 20..70 only
    motion = relative(stereo[:-1], stereo[1:])
    times = np.rint(group.timestamp[20:71] * 1e6).astype(np.int64)
    robotcar.write_vo(
        tmp_path / "raw" / name / "vo" / "vo.csv",
        robotcar.VoData(times[1:], times[:-1], motion[:, :3, 3], euler_from_pose(motion)),
    )
    result = run(
        "infer",
        "--baseline",
        "stereo-vo",
        "--data",
        url,
        "--sequences",
        name,
        "--out",
        tmp_path / "vo",
        "--root",
        tmp_path / "raw",
    )
    assert "49 frames outside its data, left out" in result.output
    poses = np.load(tmp_path / "vo" / f"{name}.npy")
    assert np.isnan(poses[:20]).all() and np.isnan(poses[71:]).all()
    expected = np.linalg.inv(group.ground_truth[20]) @ group.ground_truth[20:71]
    np.testing.assert_allclose(poses[20:71], expected, atol=1e-9)
    written, frames = read_kitti_poses(tmp_path / "vo" / f"{name}.txt")
    np.testing.assert_array_equal(frames, np.arange(20, 71))
    assert len(np.loadtxt(tmp_path / "vo" / f"{name}.tum")) == 51


@pytest.mark.skipif(not kiss_icp_available(), reason="the optional kiss-icp package is not installed")
def test_kiss_icp_baseline_gives_kiss_icp_pipelines_poses_on_real_kitti():
    from kiss_icp.datasets.kitti import KITTIOdometryDataset
    from kiss_icp.pipeline import OdometryPipeline

    root = shared_dataset("kitti-odometry-seq00-frames000011-000060")  # 50 real scans, frames 11-60
    sequence = kitti.open_sequence(root, "00")
    group = GroupPoses(
        "00",
        sequence.poses_velo,
        sequence.timestamps,
        sequence.scan_indices,
        sequence.velo_to_cam,
        str(root / "sequences" / "00"),
    )
    ours = run_baseline("kiss-icp", group)
    theirs = OdometryPipeline(KITTIOdometryDataset(root, "00"))  # what kiss_icp_pipeline --dataloader kitti runs
    theirs._run_pipeline()  # the registration loop of run(), without its result files
    assert theirs.config.data.deskew and theirs.config.mapping.voxel_size == 1.0  # its defaults, ours too
    np.testing.assert_allclose(ours, theirs.poses, atol=1e-9)
    motion = relative(ours[:-1], ours[1:])
    truth = relative(group.ground_truth[:-1], group.ground_truth[1:])
    assert np.linalg.norm(motion[:, :3, 3] - truth[:, :3, 3], axis=1).mean() < 0.03  # measured 2.64 cm
