"""Absolute trajectory error (ATE) and relative pose error (RPE).

Both take ground-truth and predicted poses (N, 4, 4) of the same frames, row for row.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

from deeplo.evaluate.kitti_metric import error_poses, trajectory_distances, translation_error
from deeplo.evaluate.umeyama import Alignment, align_trajectory


def error_stats(errors: np.ndarray) -> dict[str, float]:
    """RMSE, mean, median, std, min and max of an error array (JSON-ready floats)."""
    errors = np.asarray(errors, dtype=np.float64)
    if not errors.size:
        return dict.fromkeys(("rmse", "mean", "median", "std", "min", "max"), float("nan"))
    return {
        "rmse": float(np.sqrt(np.mean(errors**2))),
        "mean": float(errors.mean()),
        "median": float(np.median(errors)),
        "std": float(errors.std()),
        "min": float(errors.min()),
        "max": float(errors.max()),
    }


def position_errors(ground_truth: np.ndarray, prediction: np.ndarray, alignment: Alignment = "se3") -> np.ndarray:
    """Per-frame position error (m) after aligning the prediction to the ground truth."""
    aligned, _, _ = align_trajectory(prediction, ground_truth, alignment)
    return np.linalg.norm(aligned[:, :3, 3] - ground_truth[:, :3, 3], axis=1)


def ate(ground_truth: np.ndarray, prediction: np.ndarray, alignment: Alignment = "se3") -> float:
    """Absolute trajectory error: RMSE (m) of positions after alignment (SE(3) by default)."""
    return error_stats(position_errors(ground_truth, prediction, alignment))["rmse"]


def end_point_drift(ground_truth: np.ndarray, prediction: np.ndarray) -> dict[str, float]:
    """The end point's position error (m) with both trajectories anchored at their first pose, the ground truth's
    path length (m) and the error as a share of it (%): the drift of a recording too short for the devkit's segments."""
    anchored = [np.linalg.inv(poses[0]) @ poses[-1] for poses in (ground_truth, prediction)]
    error = float(np.linalg.norm(anchored[0][:3, 3] - anchored[1][:3, 3]))
    path = float(trajectory_distances(ground_truth)[-1])
    return {"error_m": error, "path_m": path, "drift_percent": 100.0 * error / path if path > 0 else float("nan")}


def rotation_angle(pose: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of pose(s) (..., 4, 4) as ``atan2(sin, cos)``.

    Accurate for the near-identity errors of consecutive frames, where the devkit's
    ``acos((trace - 1) / 2)`` loses half the digits (~0.03 deg of noise from KITTI's
    7-digit rotations).
    """
    r = pose[..., :3, :3]
    axis = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    return np.arctan2(np.linalg.norm(axis, axis=-1), np.trace(r, axis1=-2, axis2=-1) - 1.0)


class RelativeErrors(NamedTuple):
    """RPE of frame pairs ``(first[k], last[k])`` (rows of the inputs)."""

    first: np.ndarray  # (P,) row of each pair's first frame
    last: np.ndarray  # (P,) row of each pair's last frame
    translation: np.ndarray  # (P,) m
    rotation: np.ndarray  # (P,) deg


def relative_errors(
    ground_truth: np.ndarray,
    prediction: np.ndarray,
    delta: float = 1,
    unit: Literal["frames", "m"] = "frames",
    frames: np.ndarray | None = None,
) -> RelativeErrors:
    """RPE of the error pose ``inv(inv(P_i) P_j) @ inv(G_i) G_j`` over frame pairs, every frame a start.

    ``unit="frames"``: ``j`` is the frame ``delta`` frame indices later (by ``frames``, the
    frame indices of the rows, default ``0..N-1``; pairs whose end is missing are dropped).
    ``unit="m"``: ``j`` is the first row at least ``delta`` metres further along the
    ground-truth path (through the given rows).
    """
    n = len(ground_truth)
    if unit == "frames":
        frames = np.arange(n) if frames is None else np.asarray(frames)
        target = frames + int(delta)
        last = np.searchsorted(frames, target)
        found = last < n
        found[found] = frames[last[found]] == target[found]
    elif unit == "m":
        dist = trajectory_distances(ground_truth)
        last = np.searchsorted(dist, dist + delta, side="left")
        found = last < n
    else:
        raise ValueError(f"unknown RPE unit {unit!r}; use 'frames' or 'm'")
    first, last = np.flatnonzero(found), last[found]
    error = error_poses(ground_truth[first], ground_truth[last], prediction[first], prediction[last])
    return RelativeErrors(first, last, translation_error(error), np.degrees(rotation_angle(error)))
