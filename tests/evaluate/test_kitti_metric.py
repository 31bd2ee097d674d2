"""The KITTI devkit metric (`deeplo.evaluate.kitti_metric`): known answers, skipped frames, pooling, and
kitti-odom-eval's published numbers (tests/data)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deeplo.evaluate.kitti_metric import SegmentErrors, segment_errors
from deeplo.evaluate.report import evaluate_sequence
from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.geometry.se3 import make_pose
from tests.helpers import reference_data
from tests.helpers.evaluate import smooth_trajectory


def square_loop() -> np.ndarray:
    """Exactly representable poses: 0.5 m steps along sides of 250 m, exact 90-degree turns."""
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 deg about y
    poses, position, rotation = [], np.zeros(3), np.eye(3)
    for _ in range(4):
        for _ in range(500):
            poses.append(make_pose(rotation, position))
            position = position + rotation @ np.array([0.0, 0.0, 0.5])
        rotation = rotation @ turn
    return np.array(poses)


def test_devkit_metric_of_trajectory_against_itself_is_zero():
    gt = square_loop()  # exactly representable: every error is exactly 0
    errors = segment_errors(gt, gt)
    assert len(errors) > 500 and set(errors.length) == {100.0 * k for k in range(1, 9)}
    assert np.all(errors.translation == 0.0) and np.all(errors.rotation == 0.0)
    assert errors.t_rel == 0.0 and errors.r_rel == 0.0
    smooth = segment_errors(smooth_trajectory(), smooth_trajectory())  # general poses: round-off only
    assert smooth.t_rel < 1e-10 and smooth.r_rel < 1e-5


def test_devkit_metric_of_constant_scale_error():
    """Positions scaled by (1+e) along a straight drive: t_rel = e*100 %, r_rel = 0.

    The devkit's segment ends at the first frame *beyond* the length, so the measured ratio
    exceeds e by at most one step (1/16 m) per 100 m.
    """
    e = 1.0 / 64.0  # exact in binary, as are the 1/16 m steps
    gt = make_pose(np.eye(3)[None].repeat(16 * 1000, axis=0), np.outer(np.arange(16 * 1000) / 16.0, [0, 0, 1]))
    pred = gt.copy()
    pred[:, :3, 3] *= 1.0 + e
    errors = segment_errors(gt, pred)
    assert errors.t_rel == pytest.approx(e * 100.0, rel=1e-3)
    assert errors.r_rel == 0.0


def test_devkit_skipped_frames_keep_segments_with_both_ends():
    gt = smooth_trajectory()
    full = segment_errors(gt, gt)
    frames = np.setdiff1d(np.arange(len(gt)), np.arange(0, 300))
    part = segment_errors(gt, gt[frames], frames)
    assert len(part) == np.count_nonzero(full.first_frame >= 300)
    np.testing.assert_array_equal(part.first_frame, full.first_frame[full.first_frame >= 300])
    with pytest.raises(ValueError, match="do not map"):
        segment_errors(gt, gt[:10], frames=np.arange(10) + len(gt) - 5)


def test_overall_pools_segments():
    a = SegmentErrors(np.array([0, 10]), np.array([100.0, 100.0]), np.array([0.01, 0.03]), np.zeros(2))
    b = SegmentErrors(np.array([0]), np.array([200.0]), np.array([0.05]), np.zeros(1))
    pooled = SegmentErrors.concatenate([a, b])
    assert pooled.t_rel == pytest.approx(3.0)  # (1 + 3 + 5) / 3, not mean(2, 5)
    assert {k: len(v) for k, v in pooled.by_length().items()} == {100.0: 2, 200.0: 1}


@pytest.mark.parametrize(
    ("sequence", "t_rel", "r_rel", "ate_rmse", "rpe_m"),
    [
        ("09", 2.884112511407129, 0.24905618674615418, 8.38661922878607, 0.34341307706920193),
        ("10", 3.297839536933298, 0.3045899519453301, 6.630158107185018, 0.04735256371856307),
    ],
)
def test_kitti_odom_eval_example_0_sim3(sequence, t_rel, r_rel, ate_rmse, rpe_m):
    """kitti-odom-eval's README numbers for ``--align 7dof`` (skipped frames, frame-index files).

    The published figures may predate the toolbox's last changes (3 significant digits would pass); these agree to
    better than 1e-5.
    """
    data = reference_data("kitti-odom-eval")
    gt, _ = read_kitti_poses(data / "gt_poses" / f"{sequence}.txt")
    pred, frames = read_kitti_poses(data / "result" / "example_0" / f"{sequence}.txt")
    assert frames[0] > 0
    result = evaluate_sequence(gt, pred, frames, alignment="sim3").to_dict()
    assert result["t_rel"] == pytest.approx(t_rel, rel=1e-5)
    assert result["r_rel"] == pytest.approx(r_rel, rel=1e-5)
    assert result["ate"]["rmse"] == pytest.approx(ate_rmse, rel=1e-5)
    assert result["rpe"]["translation"]["mean"] == pytest.approx(rpe_m, rel=1e-5)
    json.dumps(result)
