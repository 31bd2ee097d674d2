"""Trajectory evaluation: KITTI devkit metric, ATE / RPE, the tutorial's metrics (`rpg`), Table I / II
reports and PNG plots.

Typical use, one sequence of KITTI camera-frame poses::

    gt, _ = read_kitti_poses("poses/09.txt")
    pred, frames = read_kitti_poses("results/09.txt")
    result = evaluate_sequence(gt, pred, frames, alignment="se3")
    result.to_dict()  # t_rel (%), r_rel (deg/100 m), ATE, RPE, per-length errors

and one stamped (TUM) trajectory as the Oxford protocol scores it::

    result = evaluate_trajectory(*read_tum_poses("est.txt"), *read_tum_poses("gt.txt"), alignment="se3")
    result.ate, result.to_dict()  # ATE RMSE (m); absolute and relative error statistics

The plots (`deeplo.evaluate.plots`) are imported on first use, so matplotlib loads only with them.
"""

from __future__ import annotations

from typing import Any

from deeplo.evaluate.ate_rpe import (
    RelativeErrors,
    ate,
    end_point_drift,
    error_stats,
    position_errors,
    relative_errors,
    rotation_angle,
)
from deeplo.evaluate.kitti_metric import (
    SEGMENT_LENGTHS,
    STEP_SIZE,
    SegmentErrors,
    error_poses,
    rotation_error,
    segment_errors,
    trajectory_distances,
    translation_error,
)
from deeplo.evaluate.report import (
    SequenceEvaluation,
    ate_table_csv,
    ate_table_markdown,
    evaluate_sequence,
    table_csv,
    table_markdown,
    table_row,
)
from deeplo.evaluate.rpg import (
    SubtrajectoryErrors,
    TrajectoryEvaluation,
    associate,
    compute_statistics,
    evaluate_trajectory,
)
from deeplo.evaluate.trajectory_io import (
    cam_to_velo,
    read_kitti_poses,
    read_tum_poses,
    velo_to_cam,
    write_kitti_poses,
    write_tum_poses,
)
from deeplo.evaluate.umeyama import Alignment, align_trajectory, apply_alignment, umeyama

__all__ = [
    "SEGMENT_LENGTHS",
    "STEP_SIZE",
    "Alignment",
    "RelativeErrors",
    "SegmentErrors",
    "SequenceEvaluation",
    "SubtrajectoryErrors",
    "TrajectoryEvaluation",
    "align_trajectory",
    "apply_alignment",
    "associate",
    "ate",
    "ate_table_csv",
    "ate_table_markdown",
    "compute_statistics",
    "cam_to_velo",
    "end_point_drift",
    "error_poses",
    "error_stats",
    "evaluate_sequence",
    "evaluate_trajectory",
    "plot_errors_vs_length",
    "plot_frame_errors",
    "plot_relative_errors",
    "plot_trajectories",
    "position_errors",
    "read_kitti_poses",
    "read_tum_poses",
    "relative_errors",
    "rotation_angle",
    "rotation_error",
    "segment_errors",
    "table_csv",
    "table_markdown",
    "table_row",
    "trajectory_distances",
    "translation_error",
    "umeyama",
    "velo_to_cam",
    "write_kitti_poses",
    "write_tum_poses",
]

_PLOTS = ("plot_errors_vs_length", "plot_frame_errors", "plot_relative_errors", "plot_trajectories")


def __getattr__(name: str) -> Any:
    if name not in _PLOTS:
        raise AttributeError(f"module 'deeplo.evaluate' has no attribute {name!r}")
    from deeplo.evaluate import plots

    value = getattr(plots, name)
    globals()[name] = value
    return value
