"""INS pose interpolation (`deeplo.geometry.interpolation`) against analytic trajectories: exact at the
samples, yaw across +-pi, gaps, times outside and bad statuses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import pose_from_euler
from tests.helpers.robotcar import T0, circle, ins_samples, straight


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    relative = np.swapaxes(a[:, :3, :3], 1, 2) @ b[:, :3, :3]
    return np.degrees(Rotation.from_matrix(relative).magnitude())


def test_interpolation_matches_analytic_circle():
    times, poses = ins_samples(circle, 40.0)  # more than a full turn: yaw crosses +-pi
    queries = np.sort(np.random.default_rng(0).integers(times[0], times[-1], 5000))
    result = PoseInterpolator(times, poses)(queries)
    truth = pose_from_euler(*circle((queries - T0) / 1e6))
    assert result.valid.all() and result.poses.shape == (5000, 4, 4)
    assert np.linalg.norm(result.poses[:, :3, 3] - truth[:, :3, 3], axis=1).max() < 1e-3
    assert rotation_error_deg(result.poses, truth).max() < 0.01


def test_interpolation_exact_at_samples_and_inputs_unchanged():
    times, poses = ins_samples(circle, 10.0)
    status = np.array(["INS_SOLUTION_GOOD"] * len(times))
    inputs = times.copy(), poses.copy(), status.copy()
    interpolator = PoseInterpolator(times, poses, status)
    requested = [int(t) for t in times[::7]] + [int(times[-1])]
    requested_copy = list(requested)
    result = interpolator(requested)
    assert requested == requested_copy
    for array, copy in zip((times, poses, status), inputs, strict=True):
        np.testing.assert_array_equal(array, copy)
    expected = np.concatenate([poses[::7], poses[-1:]])
    np.testing.assert_array_equal(result.poses[:, :3, 3], expected[:, :3, 3])
    np.testing.assert_allclose(result.poses[:, :3, :3], expected[:, :3, :3], atol=1e-12)


def test_invalid_times_outside_gap_and_bad_status():
    times, poses = ins_samples(straight, 10.0)  # 50 Hz: 20 ms apart
    keep = np.ones(len(times), dtype=bool)
    keep[100:110] = False  # a 220 ms gap between rows 99 and 110
    status = np.array(["INS_SOLUTION_GOOD"] * keep.sum(), dtype=object)
    status[300] = "INS_BAD_GPS_AGREEMENT"
    good_row = times[keep][299]
    interpolator = PoseInterpolator(times[keep], poses[keep], status, max_gap_us=100_000)
    queries = np.array(
        [
            times[0] - 1,
            times[-1] + 1,
            times[105],
            times[99],
            times[110],
            good_row,
            good_row + 5_000,
            good_row + 25_000,
            times[50] + 10_000,
        ]
    )
    result = interpolator(queries)
    np.testing.assert_array_equal(result.outside, [1, 1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(result.gap, [0, 0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(result.bad_status, [0, 0, 0, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(result.valid, [0, 0, 0, 1, 1, 1, 0, 0, 1])
    assert result.counts == {"valid": 4, "outside": 2, "gap": 1, "bad_status": 2}
    assert result.poses.shape == (4, 4, 4) and np.isfinite(result.poses).all()
    nan_query = interpolator(np.array([np.nan, float(times[50])]))
    np.testing.assert_array_equal(nan_query.valid, [False, True])
    assert np.isfinite(nan_query.poses).all()
    lenient = PoseInterpolator(
        times[keep],
        poses[keep],
        status,
        max_gap_us=300_000,
        good_statuses={"INS_SOLUTION_GOOD", "INS_BAD_GPS_AGREEMENT"},
    )
    assert lenient(queries).counts["valid"] == 7
