"""The KITTI odometry devkit's metric (``evaluate_odometry.cpp``), vectorised.

For every 10th ground-truth frame as a start and each length 100..800 m, the segment ends at
the first frame whose ground-truth path distance exceeds the start's by more than the length
(no segment when there is none). The error pose ``inv(inv(P_f) P_l) @ inv(G_f) G_l`` gives a
translation error ``|t|`` and a rotation error ``acos((trace(R) - 1) / 2)``, each divided by the
length. ``t_rel`` is their mean in %, ``r_rel`` in deg/100 m; several sequences combine by
pooling their segments (the devkit's overall number), not by averaging sequence means.

Predictions that skip frames: segments are laid out on the full ground truth (its frame
indices and path distances, exactly as without skips); a segment is kept only when the
prediction has both its first and its last frame (as kitti-odom-eval does).

Difference to the C++ devkit: distances, errors and sums are float64 here (float32 there).
On KITTI seq 00 (ORB-SLAM, S-PTAM) that moves 2 of 3283 segment ends and changes t_rel and
r_rel by about 1e-5 relative; kitti-odom-eval (float64) is matched to ~1e-14.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields

import numpy as np

SEGMENT_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
STEP_SIZE = 10


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path distance (N,) along consecutive positions of poses (N, 4, 4)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def error_poses(gt_first: np.ndarray, gt_last: np.ndarray, pred_first: np.ndarray, pred_last: np.ndarray) -> np.ndarray:
    """Error pose(s) ``inv(inv(P_f) P_l) @ inv(G_f) G_l``.

    General matrix inverses, as the devkit: KITTI files hold rotations orthonormal only to
    ~1e-7, and a rigid (transposed) inverse would shift the devkit's small ``acos`` angles.
    """
    inv = np.linalg.inv
    return inv(inv(pred_first) @ pred_last) @ (inv(gt_first) @ gt_last)


def rotation_error(pose_error: np.ndarray) -> np.ndarray:
    """The devkit's rotation error (rad): ``acos(clamp((trace(R) - 1) / 2, -1, 1))``."""
    trace = np.trace(pose_error[..., :3, :3], axis1=-2, axis2=-1)
    return np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0))


def translation_error(pose_error: np.ndarray) -> np.ndarray:
    """Translation norm ``|t|`` of pose(s) (..., 4, 4)."""
    return np.linalg.norm(pose_error[..., :3, 3], axis=-1)


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else float("nan")


@dataclass(frozen=True)
class SegmentErrors:
    """Per-segment devkit errors, in the devkit's order (start frame, then length)."""

    first_frame: np.ndarray  # (S,) ground-truth frame index of the segment start
    length: np.ndarray  # (S,) segment length, m
    translation: np.ndarray  # (S,) translation error per length, m/m
    rotation: np.ndarray  # (S,) rotation error per length, rad/m

    def __len__(self) -> int:
        return len(self.length)

    @property
    def t_rel(self) -> float:
        """Mean translation error, % (NaN without segments)."""
        return _mean(self.translation) * 100.0

    @property
    def r_rel(self) -> float:
        """Mean rotation error, deg/100 m (NaN without segments)."""
        return float(np.degrees(_mean(self.rotation))) * 100.0

    def by_length(self) -> dict[float, SegmentErrors]:
        """The segments of each length present, for error-vs-length curves."""
        return {
            float(length): SegmentErrors(*(getattr(self, f.name)[self.length == length] for f in fields(self)))
            for length in np.unique(self.length)
        }

    @classmethod
    def concatenate(cls, parts: Iterable[SegmentErrors]) -> SegmentErrors:
        """Pool segments of several sequences (their ``t_rel``/``r_rel`` is the devkit's overall)."""
        parts = list(parts)
        return cls(*(np.concatenate([getattr(part, f.name) for part in parts]) for f in fields(cls)))


def segment_errors(
    ground_truth: np.ndarray,
    prediction: np.ndarray,
    frames: np.ndarray | None = None,
    lengths: Sequence[float] = SEGMENT_LENGTHS,
    step_size: int = STEP_SIZE,
) -> SegmentErrors:
    """Devkit errors of ``prediction`` (M, 4, 4) against the full ``ground_truth`` (N, 4, 4).

    ``frames`` (M,) are the ground-truth frame indices of the predicted poses (default
    ``0..M-1``). Both trajectories must be in the same sensor frame.
    """
    n = len(ground_truth)
    frames = np.arange(len(prediction)) if frames is None else np.asarray(frames)
    if len(frames) != len(prediction) or (frames.size and (frames.min() < 0 or frames.max() >= n)):
        raise ValueError(f"{len(prediction)} predicted poses do not map onto frames 0..{n - 1}")
    row = np.full(n, -1)
    row[frames] = np.arange(len(frames))

    dist = trajectory_distances(ground_truth)
    lengths = np.asarray(lengths, dtype=np.float64)
    starts = np.arange(0, n, step_size)
    first, length = np.repeat(starts, len(lengths)), np.tile(lengths, len(starts))
    last = np.searchsorted(dist, dist[first] + length, side="right")  # first frame beyond
    keep = (last < n) & (row[first] >= 0) & (row[np.minimum(last, n - 1)] >= 0)
    first, length, last = first[keep], length[keep], last[keep]

    error = error_poses(ground_truth[first], ground_truth[last], prediction[row[first]], prediction[row[last]])
    return SegmentErrors(first, length, translation_error(error) / length, rotation_error(error) / length)
