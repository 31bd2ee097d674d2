"""The ground under each frame (`deeplo.geometry.ground`) and the tilt it gives the alignment."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.config.model import ModelConfig
from deeplo.geometry.ground import ground_planes, levelling
from deeplo.geometry.rotations import matrix_to_euler, yaw_matrix
from deeplo.geometry.se3 import euler_from_pose
from deeplo.io.formats.kitti_subset import link_frames
from deeplo.maps.scan import scan_maps
from deeplo.network.alignment import MotionAlignment
from deeplo.network.model import DeepLO
from deeplo.training.data import FramePairs
from pipelines.cli import main
from tests.helpers import shared_dataset


@pytest.fixture(scope="module")
def street_frames(street_scans) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """The two street scans as (1, 6, H, W) frames and their motion (0.8 m; roll 0.3, pitch -0.2, yaw 1.5 deg)."""
    points_t, points_t1, truth = street_scans
    frame_t, frame_t1 = (
        torch.from_numpy(np.concatenate(scan_maps(points[:, :3])))[None] for points in (points_t, points_t1)
    )
    return frame_t, frame_t1, truth


def test_ground_planes_find_the_road_under_the_sensor(street_frames):
    frame_t, _, _ = street_frames
    normal, found = ground_planes(frame_t)
    assert bool(found[0])
    assert float(normal[0, 2]) > np.cos(np.radians(0.01))  # level to a hundredth of a degree


def test_levelling_reads_the_roll_and_pitch_of_the_motion(street_frames):
    frame_t, frame_t1, truth = street_frames
    (normal_t, found_t), (normal_t1, found_t1) = ground_planes(frame_t), ground_planes(frame_t1)
    found = found_t & found_t1
    turn = yaw_matrix(torch.tensor([np.radians(1.5)], dtype=normal_t.dtype))[:, :3, :3]
    rotation = levelling(normal_t, normal_t1, turn, found) @ turn
    roll_pitch = np.degrees(matrix_to_euler(rotation.double())[0, :2].numpy())
    np.testing.assert_allclose(roll_pitch, np.degrees(euler_from_pose(truth)[:2]), atol=0.01)  # 0.3, -0.2 deg


def test_without_ground_nothing_is_levelled(street_frames):
    frame_t, frame_t1, _ = street_frames
    upside_down = frame_t * torch.tensor([1.0, 1.0, -1.0, 1.0, 1.0, -1.0])[None, :, None, None]  # the road now overhead
    (normal_t, found_t), (normal_t1, found_t1) = ground_planes(upside_down), ground_planes(frame_t1)
    assert not bool(found_t[0]) and bool(found_t1[0])
    turn = yaw_matrix(torch.tensor([0.02]))[:, :3, :3]
    torch.testing.assert_close(levelling(normal_t, normal_t1, turn, found_t & found_t1), torch.eye(3)[None])


def test_grounds_tilted_further_apart_than_a_vehicle_tilts_are_not_levelled():
    normal_t = torch.tensor([[0.0, 0.0, 1.0]])
    normal_t1 = torch.tensor([[np.sin(np.radians(5.0)), 0.0, np.cos(np.radians(5.0))]], dtype=torch.float32)
    small = torch.tensor([[np.sin(np.radians(1.0)), 0.0, np.cos(np.radians(1.0))]], dtype=torch.float32)
    found = torch.tensor([True])
    torch.testing.assert_close(levelling(normal_t, normal_t1, torch.eye(3)[None], found), torch.eye(3)[None])
    tilt = levelling(normal_t, small, torch.eye(3)[None], found)
    torch.testing.assert_close(tilt[0] @ small[0], normal_t[0], atol=1e-6, rtol=0)  # the 1 deg tilt is taken out


def test_the_levelled_alignment_reads_the_whole_rotation_of_the_motion(street_frames):
    """With ``align_level`` the alignment alone reads roll and pitch from the road and yaw and x from the far scene
    (y is the chord's, the rest the network's); without it roll and pitch stay zero."""
    frame_t, frame_t1, truth = street_frames
    config = ModelConfig(
        align=True, align_far=20.0, align_motion=3.0, align_columns=12, align_forward=True, align_level=True
    )
    for level in (True, False):
        with torch.no_grad():
            t, q = MotionAlignment(ModelConfig(**{**config.as_dict(), "align_level": level}))(frame_t, frame_t1)
        angles = Rotation.from_quat(q[0].double().numpy(), scalar_first=True).as_euler("xyz", degrees=True)
        expected = np.degrees(euler_from_pose(truth))
        if level:
            np.testing.assert_allclose(angles, expected, atol=0.03)
            assert abs(float(t[0, 0]) - truth[0, 3]) < 0.02  # 1.3 cm
        else:
            assert np.abs(angles[:2]).max() < 1e-6


def test_levelling_takes_out_most_of_the_tilt_between_real_kitti_scans(tmp_path):
    """Real frames 41-60 of KITTI 00 (the real-scan tests' scored frames; the ground's settings were chosen on
    11-40): a real road is not one plane, but levelling still takes out most of the roll and pitch (measured: RMS
    0.123 / 0.131 deg of the true motion -> 0.049 / 0.025 deg of error)."""
    root = link_frames(
        [shared_dataset("kitti-odometry-seq00-frames000011-000060")], "00", range(41, 61), tmp_path / "scored"
    )
    url = str(tmp_path / "scored.zarr")
    result = CliRunner().invoke(
        main, ["ingest-kitti", "--root", str(root), "--sequences", "00", "--out", url, "--dask-workers", "1"]
    )
    assert result.exit_code == 0, result.output
    pairs = FramePairs([(url, "00")])
    batch, truth = pairs.batch(list(range(len(pairs)))), torch.from_numpy(pairs.poses.astype(np.float64))
    (normal_t, found_t), (normal_t1, found_t1) = ground_planes(batch["frame_t"]), ground_planes(batch["frame_t1"])
    assert bool((found_t & found_t1).all())
    true = matrix_to_euler(truth[:, :3, :3])
    turn = yaw_matrix(true[:, 2])[:, :3, :3]  # the true yaw: the tilt alone is measured
    levelled = matrix_to_euler(levelling(normal_t.double(), normal_t1.double(), turn, found_t & found_t1) @ turn)
    error, motion = (levelled - true)[:, :2].square().mean(0).sqrt(), true[:, :2].square().mean(0).sqrt()
    assert (error < 0.5 * motion).all(), (np.degrees(error.numpy()), np.degrees(motion.numpy()))


def test_with_levelling_the_network_turns_the_pair_about_the_vertical_alone(street_frames):
    """The network's roll and pitch (here 1 and 0.5 deg from its rotation head's bias) are dropped where the ground
    gives them: the pose's roll and pitch are the levelled alignment's, its yaw the alignment's and the network's 0.2
    deg."""
    frame_t, frame_t1, _ = street_frames
    config = ModelConfig(
        width=8,
        feature=32,
        hidden=16,
        align=True,
        align_far=20.0,
        align_motion=3.0,
        align_columns=12,
        align_forward=True,
        align_level=True,
    )
    network_turn = Rotation.from_euler("xyz", [1.0, 0.5, 0.2], degrees=True).as_quat(scalar_first=True)
    angles = {}
    for level in (True, False):
        model = DeepLO(ModelConfig(**{**config.as_dict(), "align_level": level})).eval()
        torch.nn.init.zeros_(model.pose_net.rotation.weight)
        with torch.no_grad():
            model.pose_net.rotation.bias.copy_(torch.from_numpy(network_turn))
            _, q = model(frame_t, frame_t1)
            _, q_alone = MotionAlignment(model.config)(frame_t, frame_t1)
        angles[level] = [
            Rotation.from_quat(x[0].double().numpy(), scalar_first=True).as_euler("xyz", degrees=True)
            for x in (q, q_alone)
        ]
    pose, alone = angles[True]
    np.testing.assert_allclose(pose[:2], alone[:2], atol=1e-4)
    assert abs(pose[2] - alone[2] - 0.2) < 0.005  # the twist of those Euler angles: 0.2 deg less roll x pitch / 2
    pose, alone = angles[False]
    np.testing.assert_allclose(
        pose[:2], [1.0, 0.5], atol=0.05
    )  # without levelling: the network's (composed with the turn)
