"""Rotations and rigid poses on batched torch tensors.

Quaternions are scalar-first ``(w, x, y, z)``; Euler angles are ``(roll, pitch, yaw)`` with
``R = Rz(yaw) Ry(pitch) Rx(roll)``, scipy's extrinsic ``"xyz"``, the convention of `deeplo.geometry.se3`
(its numpy counterpart). Poses are (B, 4, 4) homogeneous matrices.
"""

from __future__ import annotations

import torch
from torch import Tensor


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) quaternions (w, x, y, z), normalised here, -> (..., 3, 3) rotation matrices."""
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def matrix_to_quaternion(matrix: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z) with w >= 0."""
    m = matrix
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Four algebraically equal solutions; each is well conditioned where its denominator is large.
    candidates = torch.stack(
        [
            torch.stack(
                [1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + 2 * m[..., 0, 0] - trace,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - trace,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - trace,
                ],
                -1,
            ),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4 components); candidate k has component k = 4 q_k^2 / (2 |q_k|)
    best = torch.diagonal(candidates, dim1=-2, dim2=-1).argmax(dim=-1)
    q = torch.take_along_dim(candidates, best[..., None, None], dim=-2).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def euler_to_matrix(rpy: Tensor) -> Tensor:
    """(..., 3) ``(roll, pitch, yaw)`` in radians -> (..., 3, 3) ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, cp, cy = torch.cos(rpy).unbind(-1)
    sr, sp, sy = torch.sin(rpy).unbind(-1)
    rows = (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def matrix_to_euler(matrix: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) ``(roll, pitch, yaw)`` in radians (scipy ``"xyz"``)."""
    m = matrix
    roll = torch.atan2(m[..., 2, 1], m[..., 2, 2])
    pitch = torch.atan2(-m[..., 2, 0], torch.hypot(m[..., 2, 1], m[..., 2, 2]))
    yaw = torch.atan2(m[..., 1, 0], m[..., 0, 0])
    return torch.stack([roll, pitch, yaw], dim=-1)


def pose_matrix(t: Tensor, q: Tensor) -> Tensor:
    """(B, 4, 4) relative pose ``T_t_t1`` from translation (B, 3) and quaternion (B, 4, wxyz)."""
    pose = torch.zeros(t.shape[:-1] + (4, 4), dtype=t.dtype, device=t.device)
    pose[..., :3, :3] = quaternion_to_matrix(q)
    pose[..., :3, 3] = t
    pose[..., 3, 3] = 1.0
    return pose


def invert_poses(pose: Tensor) -> Tensor:
    """Inverse of (B, 4, 4) rigid poses."""
    rotation = pose[:, :3, :3].transpose(1, 2)
    inverse = torch.zeros_like(pose)
    inverse[:, :3, :3] = rotation
    inverse[:, :3, 3] = -(rotation @ pose[:, :3, 3:]).squeeze(-1)
    inverse[:, 3, 3] = 1.0
    return inverse


def yaw_matrix(angle: Tensor) -> Tensor:
    """(B, 4, 4) rotations about z by ``angle`` (B,) radians."""
    c, s = torch.cos(angle), torch.sin(angle)
    turn = torch.eye(4, dtype=angle.dtype, device=angle.device).repeat(len(angle), 1, 1)
    turn[:, 0, 0], turn[:, 0, 1], turn[:, 1, 0], turn[:, 1, 1] = c, -s, s, c
    return turn


def twist_about_z(q: Tensor) -> Tensor:
    """Unit quaternions (B, 4, wxyz) of ``q``'s rotation about z alone: its twist in the swing-twist decomposition."""
    w, _, _, z = q.unbind(-1)
    twist = torch.stack([w, torch.zeros_like(w), torch.zeros_like(w), z], dim=-1)
    return twist / twist.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def then_rotate(q: Tensor, rotation: Tensor) -> Tensor:
    """Unit quaternions (B, 4, wxyz) of ``R(q) rotation``: ``rotation`` (B, 3, 3) applied first."""
    w, x, y, z = q.unbind(-1)
    a, b, c, d = matrix_to_quaternion(rotation.to(q.dtype)).unbind(-1)
    return torch.stack(
        [
            w * a - x * b - y * c - z * d,
            w * b + x * a + y * d - z * c,
            w * c - x * d + y * a + z * b,
            w * d + x * c - y * b + z * a,
        ],
        dim=-1,
    )
