"""Exact augmentation (`deeplo.training.augment`): each transformed pair is the pair a transformed sensor
would have recorded."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeplo.config.training import Augmentation
from deeplo.geometry.se3 import pose_from_euler
from deeplo.io.formats.kitti import read_scan
from deeplo.training.augment import augment
from deeplo.training.losses import unsupervised_terms
from tests.helpers.maps import KITTI, frame_of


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
