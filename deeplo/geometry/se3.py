"""SE(3) helpers and the one Euler convention used across deeplo.

Poses are 4x4 float64 homogeneous matrices ``T_world_sensor``. The relative
motion of a frame pair is ``T_t_t1 = inv(T_t) @ T_t1`` (maps points of frame
t+1 into frame t).

Euler angles are ``(roll, pitch, yaw)`` with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``
(scipy's extrinsic ``"xyz"``), the convention of the Oxford RobotCar SDK. The
supervised loss uses the same convention, in degrees.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

EULER_SEQUENCE = "xyz"  # extrinsic x, then y, then z: R = Rz @ Ry @ Rx


def make_pose(rotation: np.ndarray | Rotation, translation: np.ndarray) -> np.ndarray:
    """Build 4x4 pose(s) from rotation matrices (or a scipy Rotation) and translations."""
    if isinstance(rotation, Rotation):
        rotation = rotation.as_matrix()
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    pose = np.zeros(rotation.shape[:-2] + (4, 4))
    pose[..., :3, :3] = rotation
    pose[..., :3, 3] = translation
    pose[..., 3, 3] = 1.0
    return pose


def pose_from_euler(xyz: np.ndarray, rpy: np.ndarray, degrees: bool = False) -> np.ndarray:
    """Pose(s) from translation ``xyz`` and ``(roll, pitch, yaw)`` in deeplo's convention."""
    return make_pose(Rotation.from_euler(EULER_SEQUENCE, rpy, degrees=degrees), xyz)


def euler_from_pose(pose: np.ndarray, degrees: bool = False) -> np.ndarray:
    """``(roll, pitch, yaw)`` of pose(s) or rotation matrices in deeplo's convention."""
    rotation = np.asarray(pose)[..., :3, :3]
    return Rotation.from_matrix(rotation).as_euler(EULER_SEQUENCE, degrees=degrees)


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of rigid pose(s), using the transpose of the rotation."""
    rotation = pose[..., :3, :3]
    inverse = np.zeros_like(pose)
    inverse[..., :3, :3] = np.swapaxes(rotation, -1, -2)
    inverse[..., :3, 3] = -np.einsum("...ji,...j->...i", rotation, pose[..., :3, 3])
    inverse[..., 3, 3] = 1.0
    return inverse


def relative(pose_t: np.ndarray, pose_t1: np.ndarray) -> np.ndarray:
    """Relative motion ``inv(T_t) @ T_t1`` mapping points of frame t+1 into frame t."""
    return invert(pose_t) @ pose_t1


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to an (N, 3) point array."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def twist_exp(xi: np.ndarray) -> np.ndarray:
    """The 4x4 ``exp(xi)`` of a twist ``xi = (rho, phi)`` (Rodrigues; SE(3)'s left Jacobian on ``rho``)."""
    rho, phi = xi[:3], xi[3:]
    angle = float(np.linalg.norm(phi))
    skew = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if angle < 1e-9:
        a, b, c = 1.0, 0.5, 1.0 / 6.0
    else:
        a, b, c = np.sin(angle) / angle, (1 - np.cos(angle)) / angle**2, (angle - np.sin(angle)) / angle**3
    pose = np.eye(4)
    pose[:3, :3] = np.eye(3) + a * skew + b * skew @ skew
    pose[:3, 3] = (np.eye(3) + b * skew + c * skew @ skew) @ rho
    return pose
