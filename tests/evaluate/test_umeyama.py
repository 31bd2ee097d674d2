"""Alignment (`deeplo.evaluate.umeyama`): Umeyama's Sim(3), the alignment methods, degenerate alignments
refused."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deeplo.evaluate.ate_rpe import ate
from deeplo.evaluate.umeyama import align_trajectory, umeyama
from deeplo.geometry.se3 import make_pose, pose_from_euler
from tests.helpers.evaluate import smooth_trajectory


def test_umeyama_recovers_sim3():
    points = np.random.default_rng(1).normal(scale=20.0, size=(200, 3))
    rotation = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    translation, scale = np.array([5.0, -3.0, 12.0]), 1.7
    target = scale * points @ rotation.T + translation

    transform, found_scale = umeyama(points, target, with_scale=True)
    assert found_scale == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(transform, make_pose(rotation, translation), atol=1e-10)

    rigid, one = umeyama(points, target / scale)  # SE(3): same rotation, no scale
    assert one == 1.0
    np.testing.assert_allclose(rigid[:3, :3], rotation, atol=1e-10)


def test_align_trajectory_methods():
    gt = smooth_trajectory(300)
    offset = pose_from_euler([10.0, -4.0, 2.0], [0.1, 0.2, -0.5])
    pred = offset @ gt
    pred[:, :3, 3] *= 0.9
    for method in ("none", "se3", "sim3"):
        aligned, _, scale = align_trajectory(pred, gt, method)
        assert (scale != 1.0) == (method == "sim3")
    np.testing.assert_allclose(align_trajectory(pred, gt, "sim3")[0], gt, atol=1e-9)
    assert ate(gt, offset @ gt, "se3") == pytest.approx(0.0, abs=1e-9)
    assert ate(gt, offset @ gt, "none") > 1.0
    with pytest.raises(ValueError, match="unknown alignment"):
        align_trajectory(pred, gt, "7dof")


def test_degenerate_alignments_are_refused():
    truth = smooth_trajectory(50)
    still = np.tile(np.eye(4), (50, 1, 1))
    with pytest.raises(ValueError, match="cannot align sim3: the prediction has 1 distinct position"):
        align_trajectory(still, truth, "sim3")
    two = still.copy()
    two[25:, 0, 3] = 1.0
    with pytest.raises(ValueError, match="cannot align se3: the ground truth has 2 distinct position"):
        align_trajectory(truth, two, "se3")
    aligned, _, _ = align_trajectory(
        still, truth, "se3"
    )  # a prediction standing still (the identity baseline) is placed
    np.testing.assert_allclose(aligned[:, :3, 3], np.broadcast_to(truth[:, :3, 3].mean(axis=0), (50, 3)), atol=1e-9)
