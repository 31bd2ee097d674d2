"""Exact augmentation: each transformed pair is the pair a transformed sensor would have recorded."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeplo.config.model import ModelConfig
from deeplo.evaluate.kitti_metric import rotation_error
from deeplo.geometry.rotations import invert, pose_matrix, yaw_matrix
from deeplo.geometry.se3 import pose_from_euler
from deeplo.io.formats.kitti import read_scan
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project
from deeplo.maps.transform import mirror_frames, roll_columns, rotate_frames, scale_frames
from deeplo.network.mirror import MirrorAverage
from deeplo.network.model import DeepLO
from deeplo.training.augment import Augmentation, augment
from deeplo.training.losses import unsupervised_terms

KITTI = ProjectionParams()


def frame_of(points: np.ndarray) -> torch.Tensor:
    vertex, _ = project(points, KITTI)
    return torch.from_numpy(np.concatenate([vertex, compute_normals(vertex, NormalParams())]))[None]


@pytest.fixture(scope="module")
def real_points(real_kitti_root) -> np.ndarray:
    return read_scan(real_kitti_root / "sequences" / "00" / "velodyne" / "000000.bin").points[:, :3].astype(np.float64)


def agreement(a: torch.Tensor, b: torch.Tensor, tolerance: float = 1e-3) -> float:
    """Share of pixels whose six channels agree within ``tolerance``."""
    return float(((a - b).abs().amax(dim=1) < tolerance).float().mean())


def test_rolled_and_rotated_map_is_the_projection_of_the_turned_scan(real_points):
    shift = torch.tensor([37])
    turn = yaw_matrix(-shift.double() * np.radians(KITTI.res_h))[0].numpy()
    expected = frame_of(real_points @ turn[:3, :3].T)
    augmented = rotate_frames(
        roll_columns(frame_of(real_points), shift), yaw_matrix(-shift.double() * np.radians(0.5))[:, :3, :3]
    )
    assert agreement(augmented, expected) > 0.995  # the rest: points on a pixel border, rounded the other way


def test_mirrored_map_is_the_projection_of_the_mirrored_scan(real_points):
    expected = frame_of(real_points * [1.0, -1.0, 1.0])
    assert agreement(mirror_frames(frame_of(real_points)), expected) > 0.995


def test_scaled_vertex_map_is_the_projection_of_the_scaled_scan(real_points):
    """Every point keeps its pixel. The normals stay the surfaces' own; the estimator on the scaled scan
    would differ where its fixed 0.5 m range gate takes other neighbours."""
    scaled = scale_frames(frame_of(real_points), torch.tensor([1.2], dtype=torch.float64))
    assert agreement(scaled[:, :3], frame_of(real_points * 1.2)[:, :3]) > 0.999


def test_scale_scales_the_translation_with_the_vertices_and_keeps_the_rotation():
    pose = torch.from_numpy(pose_from_euler(np.random.default_rng(0).normal(size=(64, 3)), np.ones((64, 3)))).float()
    frames = torch.rand(64, 6, 4, 8) + 0.5
    batch = {"frame_t": frames, "frame_t1": frames.clone(), "pose": pose}
    out = augment(batch, KITTI, Augmentation(scale=0.25), torch.Generator().manual_seed(3))
    factor = out["frame_t"][:, 0, 0, 0] / frames[:, 0, 0, 0]
    scaled = (factor - 1).abs() > 1e-6
    assert 10 < int(scaled.sum()) < 54 and factor.min() >= 1 / 1.25 - 1e-6 and factor.max() <= 1.25 + 1e-6
    torch.testing.assert_close(out["frame_t"][:, :3], frames[:, :3] * factor[:, None, None, None])
    torch.testing.assert_close(out["frame_t1"], out["frame_t"])
    assert torch.equal(out["frame_t"][:, 3:], frames[:, 3:])
    torch.testing.assert_close(out["pose"][:, :3, 3], pose[:, :3, 3] * factor[:, None])
    assert torch.equal(out["pose"][:, :3, :3], pose[:, :3, :3])


def test_rolling_moves_column_c_to_c_plus_shift_and_wraps():
    image = torch.arange(10.0).reshape(1, 1, 1, 10).repeat(2, 1, 1, 1)
    rolled = roll_columns(image, torch.tensor([3, -1]))
    assert rolled[0, 0, 0].tolist() == [7, 8, 9, 0, 1, 2, 3, 4, 5, 6]
    assert rolled[1, 0, 0].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 0]


@pytest.mark.parametrize(
    "augmentation", [Augmentation(mirror=True, yaw_deg=180.0), Augmentation(turn_deg=10.0)], ids=["mirror+yaw", "turn"]
)
def test_augmented_ground_truth_is_the_motion_between_the_augmented_frames(real_kitti_root, augmentation):
    """The ICP loss of the augmented pair at its augmented pose equals the original's at the true pose."""
    folder = real_kitti_root / "sequences" / "00" / "velodyne"
    points = read_scan(folder / "000000.bin").points[:, :3]
    truth = pose_from_euler([0.9, 0.1, 0.0], [0.0, 0.0, 2.0], degrees=True)  # frame t+1 seen from a moved sensor
    moved = (points - truth[:3, 3]) @ truth[:3, :3]  # the same scene in frame t+1: inv(T) p
    batch = {
        "frame_t": frame_of(points).repeat(8, 1, 1, 1),
        "frame_t1": frame_of(moved).repeat(8, 1, 1, 1),
        "pose": torch.from_numpy(truth).float()[None].repeat(8, 1, 1),
        "has_gt": torch.ones(8, dtype=torch.bool),
    }

    def icp(b: dict) -> torch.Tensor:
        return unsupervised_terms(b["frame_t"][:, :3], b["frame_t"][:, 3:], b["frame_t1"][:, :3], b["pose"], KITTI)[
            "icp"
        ]

    augmented = augment(batch, KITTI, augmentation, torch.Generator().manual_seed(0))
    assert not torch.equal(augmented["pose"], batch["pose"])
    np.testing.assert_allclose(icp(augmented).numpy(), icp(batch).numpy(), rtol=0.05)
    wrong = {**augmented, "pose": batch["pose"]}  # the original pose no longer fits the turned frames
    assert (icp(wrong) > 1.5 * icp(batch)).sum() >= 4


def test_turn_changes_the_yaw_motion_alone():
    """Only the second frame turns: the translation stays, the yaw changes by the turn, in whole pixels."""
    pose = torch.from_numpy(pose_from_euler(np.random.default_rng(0).normal(size=(64, 3)), np.zeros((64, 3)))).float()
    batch = {"frame_t": torch.randn(64, 6, 4, 720), "frame_t1": torch.randn(64, 6, 4, 720), "pose": pose}
    out = augment(batch, KITTI, Augmentation(turn_deg=3.0), torch.Generator().manual_seed(2))
    assert torch.equal(out["frame_t"], batch["frame_t"])
    torch.testing.assert_close(out["pose"][:, :3, 3], pose[:, :3, 3])
    yaw = torch.rad2deg(torch.atan2(out["pose"][:, 1, 0], out["pose"][:, 0, 0]))
    assert yaw.abs().max() <= 3.0 + 1e-4 and len(torch.unique(torch.round(yaw * 2))) == 13  # -6..6 half degrees


def test_reverse_swaps_frames_and_inverts_the_pose():
    frames = torch.randn(64, 6, 4, 8), torch.randn(64, 6, 4, 8)
    pose = torch.from_numpy(pose_from_euler(np.random.default_rng(0).normal(size=(64, 3)), np.zeros((64, 3)))).float()
    batch = {"frame_t": frames[0], "frame_t1": frames[1], "pose": pose, "index": torch.arange(64)}
    out = augment(batch, KITTI, Augmentation(reverse=True), torch.Generator().manual_seed(1))
    swapped = (out["frame_t"] == frames[1]).flatten(1).all(1)
    assert 10 < int(swapped.sum()) < 54
    assert torch.equal(out["frame_t1"][swapped], frames[0][swapped])
    torch.testing.assert_close(
        out["pose"][swapped] @ pose[swapped], torch.eye(4).expand(int(swapped.sum()), 4, 4), atol=1e-5, rtol=0
    )
    assert torch.equal(out["pose"][~swapped], pose[~swapped]) and torch.equal(out["index"], batch["index"])


def test_pairs_without_ground_truth_stay_without():
    batch = {
        "frame_t": torch.zeros(4, 6, 52, 720),
        "frame_t1": torch.zeros(4, 6, 52, 720),
        "pose": torch.full((4, 4, 4), float("nan")),
    }
    assert torch.isnan(
        augment(batch, KITTI, Augmentation(True, True, 180.0, 5.0), torch.Generator().manual_seed(0))["pose"]
    ).all()


def test_inverse_of_a_rigid_pose():
    pose = torch.from_numpy(pose_from_euler([[1.0, -2.0, 0.5]], [[0.1, -0.3, 1.2]]))
    torch.testing.assert_close(invert(pose) @ pose, torch.eye(4, dtype=pose.dtype)[None])


def mirrored(pose: torch.Tensor) -> torch.Tensor:
    m = torch.diag(torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=pose.dtype))
    return m @ pose @ m


def test_mirror_average_is_mirror_equivariant_and_averages_the_two_predictions():
    torch.manual_seed(0)
    network = DeepLO(ModelConfig(width=8, blocks=(1, 1), feature=32, hidden=16, match_columns=2)).double().eval()
    averaged = MirrorAverage(network)
    frames = torch.randn(3, 6, 16, 64, dtype=torch.float64), torch.randn(3, 6, 16, 64, dtype=torch.float64)
    with torch.no_grad():
        pose = pose_matrix(*averaged(*frames))
        pose_of_mirror = pose_matrix(*averaged(*(mirror_frames(f) for f in frames)))
        plain, plain_of_mirror = (
            pose_matrix(*network(*frames)),
            pose_matrix(*network(*(mirror_frames(f) for f in frames))),
        )
    torch.testing.assert_close(pose_of_mirror, mirrored(pose), atol=1e-9, rtol=0)  # equivariant by construction
    assert (plain_of_mirror - mirrored(plain)).abs().max() > 1e-6  # which the untrained network is not
    torch.testing.assert_close(pose[:, :3, 3], (plain[:, :3, 3] + mirrored(plain_of_mirror)[:, :3, 3]) / 2)
    rotations = (p[:, :3, :3].numpy() for p in (pose, plain, mirrored(plain_of_mirror)))
    average, first, second = rotations
    between = rotation_error(np.swapaxes(first, 1, 2) @ second)
    np.testing.assert_allclose(rotation_error(np.swapaxes(first, 1, 2) @ average), between / 2, rtol=1e-6)  # halfway


@pytest.mark.parametrize(
    "far, motion, forward",
    [(0.0, 0.0, False), (20.0, 0.0, False), (20.0, 3.0, False), (20.0, 3.0, True)],
    ids=["every pixel", "far ahead and behind", "far, moved by the best step", "and frame t moved by it"],
)
def test_an_aligning_network_turns_with_the_second_frame_exactly(real_kitti_root, far, motion, forward):
    """With ``align`` the network sees the pair with the best turn taken out: turning frame t+1 by k more columns
    turns the predicted pose by exactly that, whatever the weights; a scan and itself turned come out at the turn
    before any training. With ``align_motion`` the match moves the sensor along the chord of the turn, half its angle
    sideways, which frame t+1 turned alone is not: its rotation still turns with it to 2e-4 (0.01 deg)."""
    scans = [
        read_scan(real_kitti_root / "sequences" / "00" / "velodyne" / f"{i:06d}.bin").points[:, :3] for i in (0, 2)
    ]
    frame_t, frame_t1 = (
        frame_of(points.astype(np.float64)).double() for points in scans
    )  # the turn: a fraction of a column
    small = dict(width=8, feature=32, hidden=16)
    torch.manual_seed(0)
    aligning = (
        DeepLO(ModelConfig(**small, align=True, align_far=far, align_motion=motion, align_forward=forward))
        .double()
        .eval()
    )
    plain = DeepLO(ModelConfig(**small)).double().eval()
    shift = torch.tensor([-7])
    turn = yaw_matrix(-shift.double() * np.radians(KITTI.res_h))  # 3.5 deg

    def turned(frame: torch.Tensor) -> torch.Tensor:
        return rotate_frames(roll_columns(frame, shift), turn[:, :3, :3])

    with torch.no_grad():
        pose, pose_turned = (pose_matrix(*aligning(frame_t, f)) for f in (frame_t1, turned(frame_t1)))
        itself = [pose_matrix(*network(frame_t, turned(frame_t)))[0].numpy() for network in (aligning, plain)]
    if motion:  # an arc: the sensor moves along the chord of the turn, which frame t+1 turned alone is not
        torch.testing.assert_close(pose_turned[:, :3, :3], (pose @ turn.transpose(1, 2))[:, :3, :3], atol=2e-4, rtol=0)
    else:
        torch.testing.assert_close(pose_turned, pose @ turn.transpose(1, 2), atol=1e-9, rtol=0)
    expected = turn[0].transpose(0, 1).numpy()
    assert np.degrees(rotation_error(itself[0] @ np.linalg.inv(expected))) < 0.1
    assert np.degrees(rotation_error(itself[1] @ np.linalg.inv(expected))) > 3.4
