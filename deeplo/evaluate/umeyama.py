"""Alignment of a predicted trajectory to ground truth: Umeyama SE(3) / Sim(3), position and yaw, or none.

``frames`` is the number of first poses the alignment is estimated from (-1: all), as the
trajectory-evaluation tutorial's ``align_num_frames``. ``posyaw`` (4 DoF: yaw about z and a
translation) suits trajectories whose z axes are both along gravity; with one frame it aligns the
first poses, yaw from their orientations.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from deeplo.config.choices import ALIGNMENTS
from deeplo.geometry.se3 import make_pose

Alignment = Literal["none", "se3", "sim3", "posyaw"]


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """Least-squares ``target ~ s * R @ source + t`` for (N, 3) point sets (Umeyama, PAMI 1991).

    Returns the rigid 4x4 ``[R | t]`` and the scale ``s`` (1.0 unless ``with_scale``).
    """
    source, target = _point_sets(source, target)
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    source_centred, target_centred = source - source_mean, target - target_mean
    covariance = target_centred.T @ source_centred / len(source)
    u, singular, vt = np.linalg.svd(covariance)
    signs = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # reflection -> proper rotation
        signs[2] = -1.0
    rotation = (u * signs) @ vt
    variance = np.mean(np.sum(source_centred**2, axis=1))
    scale = float(singular @ signs / variance) if with_scale else 1.0
    return make_pose(rotation, target_mean - scale * rotation @ source_mean), scale


def yaw_umeyama(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares ``target ~ Rz(yaw) @ source + t`` for (N, 3) point sets; returns ``[Rz | t]``."""
    source, target = _point_sets(source, target)
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    rotation = rot_z(best_yaw((source - source_mean).T @ (target - target_mean)))
    return make_pose(rotation, target_mean - rotation @ source_mean)


def best_yaw(correlation: np.ndarray) -> float:
    """The yaw maximising ``trace(Rz(yaw) @ C)`` for a 3x3 ``C``."""
    c = correlation
    return float(np.arctan2(c[0, 1] - c[1, 0], c[0, 0] + c[1, 1]))


def rot_z(yaw: float) -> np.ndarray:
    """The 3x3 rotation by ``yaw`` (rad) about z."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    return np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])


def apply_alignment(poses: np.ndarray, transform: np.ndarray, scale: float) -> np.ndarray:
    """Scale the positions of poses (N, 4, 4) by ``scale``, then left-multiply by ``transform``.

    Rotations stay orthonormal, so the result is a valid pose trajectory.
    """
    scaled = np.array(poses, dtype=np.float64)
    scaled[:, :3, 3] *= scale
    return transform @ scaled


def align_trajectory(
    prediction: np.ndarray, reference: np.ndarray, method: Alignment = "se3", frames: int = -1
) -> tuple[np.ndarray, np.ndarray, float]:
    """Align predicted poses to reference poses (same rows) on the first ``frames`` of them (-1: all).

    Returns ``(aligned poses, transform, scale)``; ``method="none"`` returns the input unchanged.
    """
    if method not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {method!r}; use one of {', '.join(ALIGNMENTS)}")
    if method == "none":
        return np.array(prediction, dtype=np.float64), np.eye(4), 1.0
    n = len(prediction) if frames == -1 else frames
    if not 1 <= n <= len(prediction) or (method == "sim3" and n < 2):
        raise ValueError(
            f"cannot align {method} on {frames} of {len(prediction)} frames "
            f"(-1 for all, else 1..{len(prediction)}; sim3 needs 2 or more)"
        )
    source, target = prediction[:n], reference[:n]
    if n > 1:
        _check_spread(method, source[:, :3, 3], target[:, :3, 3])
    scale = 1.0
    if n == 1:  # the first poses: rotation (posyaw: its yaw) and translation
        source_rotation, target_rotation = source[0, :3, :3], target[0, :3, :3]
        rotation = (
            rot_z(best_yaw(source_rotation @ target_rotation.T))
            if method == "posyaw"
            else target_rotation @ source_rotation.T
        )
        transform = make_pose(rotation, target[0, :3, 3] - rotation @ source[0, :3, 3])
    elif method == "posyaw":
        transform = yaw_umeyama(source[:, :3, 3], target[:, :3, 3])
    else:
        transform, scale = umeyama(source[:, :3, 3], target[:, :3, 3], with_scale=method == "sim3")
    return apply_alignment(prediction, transform, scale), transform, scale


def _check_spread(method: str, source: np.ndarray, target: np.ndarray) -> None:
    """Refuse a degenerate alignment, as evo does: the ground truth needs 3 distinct positions (posyaw: 2), and
    for sim3 the prediction too (a scale against zero spread is undefined).

    A prediction that does not move (the identity baseline) may be aligned rigidly: every optimal rotation then
    puts it at the ground truth's centroid, so ATE and the relative metrics do not depend on which is chosen.
    """
    needed = 2 if method == "posyaw" else 3
    checked = (("ground truth", target), ("prediction", source)) if method == "sim3" else (("ground truth", target),)
    for name, positions in checked:
        distinct = len(np.unique(np.round(positions, 9), axis=0))
        if distinct < needed:
            raise ValueError(
                f"cannot align {method}: the {name} has {distinct} distinct position(s) in the {len(positions)} "
                f"frames aligned on, {needed} or more needed (a trajectory that does not move has no "
                f"{'scale' if name == 'prediction' else 'alignment'})"
            )


def _point_sets(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise ValueError(f"need two (N, 3) point sets, got {source.shape} and {target.shape}")
    return source, target
