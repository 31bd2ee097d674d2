"""The trajectory evaluation of Zhang & Scaramuzza (IROS 2018, "A Tutorial on Quantitative Trajectory
Evaluation for Visual(-Inertial) Odometry"), as its reference code uzh-rpg/rpg_trajectory_evaluation
computes it; the DeepLO paper scores Oxford RobotCar with it (Table II, Fig. 7).

`evaluate_trajectory` runs its steps on stamped estimate and ground-truth poses:

1. **Association** (`associate`): estimate stamp ``a`` and ground-truth stamp ``b`` match when
   ``|a - (b + offset)| < max_difference`` (0.02 s, offset 0); one-to-one, closest pairs first; the
   matched poses are kept in estimate order.
2. **Alignment** of the matched estimate to the matched ground truth on its first ``align_frames``
   poses (-1: all): ``se3``, ``sim3``, ``posyaw`` or ``none`` (`deeplo.evaluate.umeyama`).
3. **Absolute errors** of the aligned estimate: position error (m; its RMSE is the ATE), rotation
   error (deg) and the reference's ``scale_perc``.
4. **Relative errors** over sub-trajectories of each length ``L``: by default ``trunc(p * length, 2)``
   for ``p = 0.1 .. 0.5``, where length is the path length of the *whole* ground truth given (not of
   its matched part). Every matched pose ``i`` starts a sub-trajectory; its end ``j >= i`` is the pose
   whose ground-truth path distance is closest to ``d_i + L``, kept when off by less than ``0.2 L``.
   Each is aligned at its first state: with ``dG = inv(G_i) G_j`` and ``dP = inv(P_i) P_j`` (the
   *unaligned* estimate, translation times the alignment's scale), the error ``E = inv(dG) dP`` is
   rotated into the world by the estimate's rotation at ``j``, ``E_w = R_j E R_j^T``. Per
   sub-trajectory: ``trans = |t(E_w)|`` (m), ``trans_perc = trans / L * 100``, ``yaw = |atan2(E_w[1,0],
   E_w[0,0])|`` (the heading error, deg; z-yaw of the ``rzyx`` Euler decomposition), ``gravity`` =
   ``hypot(pitch, roll)`` of that decomposition, ``rot`` = rotation angle of ``E_w`` (deg) and
   ``rot_deg_per_m = rot / L``. Fewer than two sub-trajectories of a length: none is reported.
5. **Statistics** (`compute_statistics`): the reference's rmse, mean, median, std (population), min,
   max and num_samples, plus box-plot quartiles ``q1``, ``q3`` and matplotlib's default (1.5 IQR)
   whiskers ``whislo``, ``whishi`` and ``n_fliers``.

Where deeplo's numbers can differ from the reference code's:

- The reference pairs the k-th end it finds with start k (a start without an end is skipped, the
  count is not); deeplo pairs every start with its own end. They differ only when a start before the
  last one has no end, i.e. the ground truth jumps by more than ``0.4 L`` between matched poses.
- Rotation angles use ``atan2(|axis|, trace - 1)`` where the reference takes ``arccos((trace - 1) / 2)``
  (or its SO(3) log): the same to ~1e-12 except below ~1e-4 deg, where ``arccos`` loses digits. The
  gimbal-lock branch of the Euler decomposition (pitch error of exactly 90 deg) is not special-cased.
- ``scale_perc`` is what the reference computes, ``|(|p_es| / |p_gt|) - 1| * 100`` of the aligned and
  true *positions* (its ``np.diff(p, 0)`` is no difference): it depends on the world origin and is no
  scale drift; kept for parity, over the poses whose true position is not the origin.
- ``se3`` alignment on one frame, where the reference fails (a call with missing arguments), aligns
  the first poses; statistics of no samples are NaN with ``num_samples`` 0, where it raises.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib import cbook

from deeplo.evaluate.ate_rpe import error_stats, rotation_angle
from deeplo.evaluate.kitti_metric import trajectory_distances
from deeplo.evaluate.umeyama import Alignment, align_trajectory

DEFAULT_PERCENTAGES = (0.1, 0.2, 0.3, 0.4, 0.5)  # of the ground-truth length
MAX_DIFFERENCE_S = 0.02
MAX_DISTANCE_FRACTION = 0.2  # a sub-trajectory's length may be off by less than this share of L
RELATIVE_METRICS = ("trans", "trans_perc", "yaw", "gravity", "rot", "rot_deg_per_m")


def associate(
    first: np.ndarray, second: np.ndarray, offset: float = 0.0, max_difference: float = MAX_DIFFERENCE_S
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matches ``(rows of first, rows of second)`` of two stamp arrays (s), sorted by the first.

    ``a`` and ``b`` match when ``|a - (b + offset)| < max_difference``; the closest pairs are taken
    first (ties by row), as the reference's ``associate``.
    """
    first, second = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    order = np.argsort(second, kind="stable")
    shifted = second[order] + offset
    low = np.searchsorted(shifted, first - 2 * max_difference, side="left")  # a wider window, then exact
    counts = np.searchsorted(shifted, first + 2 * max_difference, side="right") - low
    a = np.repeat(np.arange(len(first)), counts)
    b = order[np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts - low, counts)]
    difference = np.abs(first[a] - (second[b] + offset))
    close = difference < max_difference
    a, b, difference = a[close], b[close], difference[close]
    used_first, used_second = np.zeros(len(first), dtype=bool), np.zeros(len(second), dtype=bool)
    matches = []
    for k in np.lexsort((b, a, difference)):
        if not (used_first[a[k]] or used_second[b[k]]):
            used_first[a[k]] = used_second[b[k]] = True
            matches.append((a[k], b[k]))
    matches.sort()
    rows = np.asarray(matches, dtype=np.int64).reshape(-1, 2)
    return rows[:, 0], rows[:, 1]


def compute_statistics(values: np.ndarray) -> dict[str, float | int]:
    """rmse, mean, median, std, min, max, num_samples, and box-plot q1, q3, whislo, whishi, n_fliers."""
    values = np.asarray(values, dtype=np.float64)
    stats: dict[str, float | int] = {**error_stats(values), "num_samples": int(values.size)}
    if not values.size:
        return {**stats, **dict.fromkeys(("q1", "q3", "whislo", "whishi"), math.nan), "n_fliers": 0}
    box = cbook.boxplot_stats(values, whis=1.5)[0]
    return {
        **stats,
        **{key: float(box[key]) for key in ("q1", "q3", "whislo", "whishi")},
        "n_fliers": len(box["fliers"]),
    }


def subtrajectory_lengths(length: float, percentages: Sequence[float] = DEFAULT_PERCENTAGES) -> list[float]:
    """``trunc(p * length, 2 decimals)`` for each percentage ``p`` (the reference's distances)."""
    return [math.trunc(p * length * 100.0) / 100.0 for p in percentages]


def subtrajectory_ends(distances: np.ndarray, length: float, max_difference: float) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, ends)``: for each row its end ``j >= i`` whose distance is closest to ``d_i + length``
    (the first of equals), kept when closer than ``max_difference``."""
    d = np.asarray(distances, dtype=np.float64)
    starts = np.arange(len(d))
    target = d + length
    above = np.searchsorted(d, target, side="left")  # first row at or beyond the target
    below = np.maximum(np.searchsorted(d, d[np.maximum(above - 1, 0)], side="left"), starts)  # first of the last below
    error_below = np.abs(d[below] - target)
    error_above = np.where(above < len(d), np.abs(d[np.minimum(above, len(d) - 1)] - target), np.inf)
    ends = np.where(error_below <= error_above, below, above)
    keep = np.minimum(error_below, error_above) < max_difference
    return starts[keep], ends[keep]


@dataclass(frozen=True)
class SubtrajectoryErrors:
    """The errors of every sub-trajectory of one length, rows into the matched poses."""

    length: float
    start: np.ndarray
    end: np.ndarray
    errors: dict[str, np.ndarray] = field(repr=False)  # RELATIVE_METRICS -> (S,)

    def statistics(self) -> dict[str, dict[str, float | int]]:
        return {name: compute_statistics(self.errors[name]) for name in RELATIVE_METRICS}


def subtrajectory_errors(
    ground_truth: np.ndarray, estimate: np.ndarray, length: float, scale: float = 1.0
) -> SubtrajectoryErrors:
    """Errors of the sub-trajectories of ``length`` metres of matched poses (N, 4, 4), each aligned by its first
    state."""
    start, end = subtrajectory_ends(trajectory_distances(ground_truth), length, MAX_DISTANCE_FRACTION * length)
    if len(start) < 2:
        start = end = np.zeros(0, dtype=np.int64)
    inv = np.linalg.inv
    motion = inv(estimate[start]) @ estimate[end]
    motion[:, :3, 3] *= scale
    error = inv(inv(ground_truth[start]) @ ground_truth[end]) @ motion
    turn = np.zeros_like(error)
    turn[:, :3, :3], turn[:, 3, 3] = estimate[end, :3, :3], 1.0
    error = turn @ error @ np.swapaxes(turn, 1, 2)  # in the world, by the estimate's rotation at the end
    trans = np.linalg.norm(error[:, :3, 3], axis=1)
    r = error[:, :3, :3]
    pitch = np.arctan2(-r[:, 2, 0], np.hypot(r[:, 0, 0], r[:, 1, 0]))
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    rot = np.degrees(rotation_angle(error))
    errors = {
        "trans": trans,
        "trans_perc": trans / length * 100.0,
        "yaw": np.degrees(np.abs(np.arctan2(r[:, 1, 0], r[:, 0, 0]))),
        "gravity": np.degrees(np.hypot(pitch, roll)),
        "rot": rot,
        "rot_deg_per_m": rot / length,
    }
    return SubtrajectoryErrors(length, start, end, errors)


@dataclass(frozen=True)
class TrajectoryEvaluation:
    """One estimate against its ground truth; ``to_dict`` gives every number (the reference's names)."""

    times: np.ndarray  # (M,) matched estimate stamps, s
    ground_truth: np.ndarray  # (M, 4, 4) matched ground truth
    estimate: np.ndarray  # (M, 4, 4) matched estimate, unaligned
    aligned: np.ndarray  # (M, 4, 4) matched estimate, aligned
    alignment: Alignment
    align_frames: int
    transform: np.ndarray  # (4, 4) applied after scaling
    scale: float
    absolute: dict[str, np.ndarray] = field(repr=False)  # trans_m, rot_deg, scale_perc
    relative: dict[float, SubtrajectoryErrors] = field(repr=False)
    num_estimate_poses: int = 0
    num_ground_truth_poses: int = 0
    ground_truth_length: float = 0.0
    percentages: tuple[float, ...] | None = None  # None: lengths given in metres

    @property
    def ate(self) -> float:
        """RMSE (m) of the aligned positions."""
        return float(compute_statistics(self.absolute["trans_m"])["rmse"])

    def to_dict(self) -> dict:
        return {
            "align_type": self.alignment,
            "align_num_frames": self.align_frames,
            "alignment": {
                "R": self.transform[:3, :3].tolist(),
                "t": self.transform[:3, 3].tolist(),
                "scale": self.scale,
            },
            "num_est_poses_file": self.num_estimate_poses,
            "num_gt_poses_raw": self.num_ground_truth_poses,
            "num_matched_poses": len(self.times),
            "traj_length_raw_gt_m": self.ground_truth_length,
            "traj_length_matched_gt_m": float(trajectory_distances(self.ground_truth)[-1]) if len(self.times) else 0.0,
            "boxplot_percentages": None if self.percentages is None else list(self.percentages),
            "subtraj_lengths_m": list(self.relative),
            "absolute_errors": {name: compute_statistics(values) for name, values in self.absolute.items()},
            "relative_errors": {str(length): errors.statistics() for length, errors in self.relative.items()},
        }


def absolute_errors(ground_truth: np.ndarray, aligned: np.ndarray) -> dict[str, np.ndarray]:
    """Per matched pose: position error (m), rotation error (deg) and the reference's ``scale_perc``."""
    difference = ground_truth[:, :3, 3] - aligned[:, :3, 3]
    rotation = aligned[:, :3, :3] @ np.swapaxes(ground_truth[:, :3, :3], 1, 2)
    true_norm, aligned_norm = (np.linalg.norm(p[:, :3, 3], axis=1) for p in (ground_truth, aligned))
    away = true_norm > 0
    return {
        "trans_m": np.sqrt(np.sum(difference**2, axis=1)),
        "rot_deg": np.degrees(rotation_angle(rotation)),
        "scale_perc": np.abs(aligned_norm[away] / true_norm[away] - 1.0) * 100.0,
    }


def evaluate_trajectory(
    estimate_times: np.ndarray,
    estimate: np.ndarray,
    ground_truth_times: np.ndarray,
    ground_truth: np.ndarray,
    alignment: Alignment = "se3",
    align_frames: int = -1,
    max_difference: float = MAX_DIFFERENCE_S,
    offset: float = 0.0,
    lengths: Sequence[float] | None = None,
    percentages: Sequence[float] = DEFAULT_PERCENTAGES,
) -> TrajectoryEvaluation:
    """Associate, align, and compute absolute and relative errors (see the module docstring).

    ``lengths`` (m) replaces the default sub-trajectory lengths, ``percentages`` of the ground-truth length.
    """
    rows, truth_rows = associate(estimate_times, ground_truth_times, offset, max_difference)
    if len(rows) < 2:
        raise ValueError(
            f"only {len(rows)} of {len(estimate_times)} estimate stamps match a ground-truth stamp "
            f"within {max_difference:g} s (offset {offset:g} s); need 2 or more"
        )
    matched_truth, matched = ground_truth[truth_rows], estimate[rows]
    aligned, transform, scale = align_trajectory(matched, matched_truth, alignment, align_frames)
    length = float(trajectory_distances(ground_truth)[-1])
    chosen = list(lengths) if lengths is not None else subtrajectory_lengths(length, percentages)
    return TrajectoryEvaluation(
        times=np.asarray(estimate_times)[rows],
        ground_truth=matched_truth,
        estimate=matched,
        aligned=aligned,
        alignment=alignment,
        align_frames=align_frames,
        transform=transform,
        scale=scale,
        absolute=absolute_errors(matched_truth, aligned),
        relative={float(L): subtrajectory_errors(matched_truth, matched, float(L), scale) for L in chosen},
        num_estimate_poses=len(estimate),
        num_ground_truth_poses=len(ground_truth),
        ground_truth_length=length,
        percentages=None if lengths is not None else tuple(percentages),
    )
