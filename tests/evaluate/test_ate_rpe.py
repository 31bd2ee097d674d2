"""ATE and RPE (`deeplo.evaluate.ate_rpe`): relative-error pairs, and evo's published APE (tests/data)."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.evaluate.ate_rpe import error_stats, position_errors, relative_errors
from deeplo.evaluate.trajectory_io import read_kitti_poses
from tests.helpers import reference_data
from tests.helpers.evaluate import smooth_trajectory


def test_relative_errors_pairs():
    gt = smooth_trajectory(200)
    frames = np.r_[0:50, 60:200]
    consecutive = relative_errors(gt[frames], gt[frames], frames=frames)
    assert len(consecutive.first) == len(frames) - 2  # the pair across the gap is dropped
    assert np.all(frames[consecutive.last] - frames[consecutive.first] == 1)
    by_distance = relative_errors(gt, gt, delta=10.0, unit="m")
    steps = np.linalg.norm(gt[by_distance.last, :3, 3] - gt[by_distance.first, :3, 3], axis=1)
    assert np.all((steps > 9.0) & (steps < 11.5))
    pred = gt.copy()
    pred[:, :3, 3] *= 1.1
    assert error_stats(relative_errors(gt, pred).translation)["mean"] == pytest.approx(0.1, rel=0.02)
    assert error_stats(relative_errors(gt, pred).rotation)["max"] < 1e-6


@pytest.mark.parametrize(
    ("name", "rmse", "mean"),
    [("ORB", 1.3034497145650266, 1.1569971285389768), ("SPTAM", 3.738487907582613, 3.4909766330848684)],
)
def test_evo_ape_se3(name, rmse, mean):
    data = reference_data("evo-kitti00-trajectories")
    gt, _ = read_kitti_poses(data / "KITTI_00_gt.txt")
    pred, _ = read_kitti_poses(data / f"KITTI_00_{name}.txt")
    stats = error_stats(position_errors(gt, pred, "se3"))
    assert stats["rmse"] == pytest.approx(rmse, rel=1e-6)
    assert stats["mean"] == pytest.approx(mean, rel=1e-6)
