"""The vehicle path (`deeplo.synth.trajectory`)."""

from __future__ import annotations

import numpy as np

from deeplo.geometry.se3 import euler_from_pose
from deeplo.synth.trajectory import SENSOR_HEIGHT, vehicle_path


def test_vehicle_path():
    poses = vehicle_path(300, seed=3)
    assert poses.shape == (300, 4, 4)
    np.testing.assert_array_equal(poses, vehicle_path(300, seed=3))
    assert not np.allclose(poses, vehicle_path(300, seed=4))
    speed = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) * 10.0
    assert speed[:4].max() < 0.5 and 3.0 <= speed[60:].min() and speed.max() <= 12.0
    rpy = np.degrees(euler_from_pose(poses))
    assert np.abs(rpy[:, :2]).max() < 2.0
    yaw = np.radians(np.unwrap(rpy[:, 2], period=360))
    assert np.degrees(np.ptp(yaw)) > 30.0  # at least one real turn
    lateral_acceleration = speed[1:] * np.abs(np.diff(yaw, 2)) * 10.0
    assert lateral_acceleration.max() < 3.0
    np.testing.assert_allclose(poses[:, 2, 3], SENSOR_HEIGHT, atol=0.05)
