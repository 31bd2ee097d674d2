"""Rotations (`deeplo.geometry.rotations`): deeplo's Euler and quaternion conventions against scipy, the
inverse of a rigid pose."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from deeplo.geometry.rotations import (
    euler_to_matrix,
    invert_poses,
    matrix_to_euler,
    matrix_to_quaternion,
    pose_matrix,
    quaternion_to_matrix,
)
from deeplo.geometry.se3 import make_pose, pose_from_euler


def test_euler_conversion_matches_scipy_and_round_trips():
    rotations = Rotation.random(500, random_state=1)
    rpy = rotations.as_euler("xyz")  # deeplo's convention: R = Rz(yaw) Ry(pitch) Rx(roll)
    matrices = torch.from_numpy(rotations.as_matrix())
    np.testing.assert_allclose(euler_to_matrix(torch.from_numpy(rpy)).numpy(), rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrix_to_euler(matrices).numpy(), rpy, atol=1e-9)
    np.testing.assert_allclose(matrix_to_euler(euler_to_matrix(torch.from_numpy(rpy))).numpy(), rpy, atol=1e-9)
    np.testing.assert_allclose(pose_from_euler(np.zeros(3), rpy)[:, :3, :3], rotations.as_matrix(), atol=1e-12)


def test_quaternions_are_scalar_first_and_match_scipy():
    rotations = Rotation.random(500, random_state=2)
    q = torch.from_numpy(rotations.as_quat(scalar_first=True))
    np.testing.assert_allclose(quaternion_to_matrix(q).numpy(), rotations.as_matrix(), atol=1e-12)
    back = matrix_to_quaternion(torch.from_numpy(rotations.as_matrix())).numpy()
    assert (back[:, 0] >= 0).all()
    np.testing.assert_allclose(np.abs((back * q.numpy()).sum(1)), 1.0, atol=1e-12)  # same rotation, up to sign
    t = torch.randn(500, 3, dtype=torch.float64)
    np.testing.assert_allclose(pose_matrix(t, q).numpy(), make_pose(rotations, t.numpy()), atol=1e-12)


def test_inverse_of_a_rigid_pose():
    pose = torch.from_numpy(pose_from_euler([[1.0, -2.0, 0.5]], [[0.1, -0.3, 1.2]]))
    torch.testing.assert_close(invert_poses(pose) @ pose, torch.eye(4, dtype=pose.dtype)[None])
