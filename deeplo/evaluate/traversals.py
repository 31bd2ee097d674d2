"""The Oxford protocol (`pipe evaluate --protocol oxford`): the paper's Oxford RobotCar evaluation, the tutorial's
metrics (`deeplo.evaluate.rpg`) of every method on every traversal: Table II, every statistic and Fig. 7's plots.

Per traversal ``<name>``, the ground truth is a TUM file, a folder holding ``<name>.tum``, or a store:
its group's poses (for RobotCar the INS-interpolated submap centres, robot frame) at its timestamps,
relative to the group's first frame (where every trajectory deeplo writes starts), in the output
frame of `deeplo.evaluate.trajectories`. Each method is a TUM file or a prediction folder holding
``<name>.tum`` (as `pipe infer` writes it). Written to ``out``:

- ``table.md`` / ``table.csv`` / ``table.json``: Table II, per traversal its type and each method's ATE RMSE (m);
- ``metrics.json``: every number: per traversal its type and ground truth, per method the association,
  alignment, absolute and relative error statistics (`TrajectoryEvaluation.to_dict`);
- ``trajectories_<name>.png`` (the aligned estimates over the ground truth, top view) and
  ``relative_errors_<name>.png`` (translation and heading error box plots over distance).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deeplo.evaluate.plots import plot_relative_errors, plot_trajectories
from deeplo.evaluate.report import ate_table_csv, ate_table_markdown, strict_json
from deeplo.evaluate.rpg import TrajectoryEvaluation, evaluate_trajectory
from deeplo.evaluate.trajectories import group_poses
from deeplo.evaluate.trajectory_io import read_tum_poses
from deeplo.io import store
from deeplo.runtime.names import slug


@dataclass(frozen=True)
class GroundTruth:
    """A traversal's stamped ground truth, its top-view plane and its type."""

    times: np.ndarray
    poses: np.ndarray
    plane: str
    kind: str


def read_ground_truth(gt: str, name: str, types: Mapping[str, str]) -> GroundTruth:
    """The ground truth of ``name`` from a TUM file, a folder of ``<name>.tum`` or a store."""
    path = Path(gt)
    if path.is_file() or (path / f"{name}.tum").is_file():
        times, poses = read_tum_poses(path if path.is_file() else path / f"{name}.tum")
        return GroundTruth(times, poses, "xy", types.get(name, ""))
    if path.is_dir() and not (path / "zarr.json").is_file():
        raise ValueError(f"{gt}: holds no {name}.tum and is no store")
    group = group_poses(gt, name)
    missing = int((~np.isfinite(group.ground_truth).all(axis=(1, 2))).sum())
    if missing:
        raise ValueError(f"{gt}/{name}: {missing} frames have no ground truth")
    kind = store.open_group(gt, name).attrs.get("traversal_type") or types.get(name, "")
    poses = group.to_output(np.linalg.inv(group.ground_truth[0]) @ group.ground_truth)
    return GroundTruth(group.timestamp, poses, group.plane, kind)


def evaluate_traversals(
    predictions: Mapping[str, Path],
    gt: str,
    names: Sequence[str],
    out: Path,
    types: Mapping[str, str] | None = None,
    alignment: str = "se3",
    align_frames: int = -1,
    max_difference: float = 0.02,
    offset: float = 0.0,
    lengths: Sequence[float] | None = None,
) -> dict:
    """Evaluate each method on each traversal, write Table II, metrics.json and the plots to ``out``; return the JSON
    dict.

    ``lengths`` (m) fixes the sub-trajectory lengths; default: 10..50 % of each traversal's ground-truth length.
    """
    out.mkdir(parents=True, exist_ok=True)
    settings = (alignment, align_frames, max_difference, offset, lengths)
    traversals: dict[str, dict] = {}
    kinds: dict[str, str] = {}
    ate: dict[str, dict[str, float]] = {method: {} for method in predictions}
    for name in names:
        truth = read_ground_truth(gt, name, types or {})
        evaluations = _evaluate_methods(predictions, name, truth, settings)
        for method, evaluation in evaluations.items():
            ate[method][name] = evaluation.ate
        kinds[name] = truth.kind
        traversals[name] = {
            "type": truth.kind,
            "ground_truth_poses": len(truth.times),
            "methods": {method: e.to_dict() for method, e in evaluations.items()},
        }
        _plot_traversal(out, name, truth, evaluations)
    numbers = {
        "protocol": "oxford",
        "ground_truth": str(gt),
        "alignment": alignment,
        "align_num_frames": align_frames,
        "assoc_max_diff_s": max_difference,
        "assoc_offset_s": offset,
        "predictions": {method: str(path) for method, path in predictions.items()},
        "traversals": traversals,
    }
    (out / "metrics.json").write_text(strict_json(numbers))
    _write_table(out, alignment, kinds, ate)
    return numbers


def _evaluate_methods(
    predictions: Mapping[str, Path],
    name: str,
    truth: GroundTruth,
    settings: tuple[str, int, float, float, Sequence[float] | None],
) -> dict[str, TrajectoryEvaluation]:
    """Each method's estimate of traversal ``name`` against its ground truth (`evaluate_trajectory` with ``settings``:
    alignment, align_frames, max_difference, offset, lengths); an error names the estimate's file."""
    evaluations = {}
    for method, path in predictions.items():
        file = path if path.is_file() else path / f"{name}.tum"
        estimate = read_tum_poses(file)
        try:
            evaluations[method] = evaluate_trajectory(*estimate, truth.times, truth.poses, *settings)
        except ValueError as error:
            raise ValueError(f"{file}: {error}") from None
    return evaluations


def _write_table(out: Path, alignment: str, kinds: Mapping[str, str], ate: Mapping[str, Mapping[str, float]]) -> None:
    """Table II, each traversal's type and each method's ATE RMSE, as ``table.md``, ``table.csv`` and ``table.json``."""
    (out / "table.md").write_text(f"ATE RMSE (m) after {alignment} alignment\n\n" + ate_table_markdown(kinds, ate))
    (out / "table.csv").write_text(ate_table_csv(kinds, ate))
    table = {
        "alignment": alignment,
        "columns": ["Traversal", "Type", *ate],
        "rows": [
            {"traversal": name, "type": kind, "ate_rmse_m": {m: ate[m][name] for m in ate}}
            for name, kind in kinds.items()
        ],
    }
    (out / "table.json").write_text(strict_json(table))


def _plot_traversal(out: Path, name: str, truth: GroundTruth, evaluations: Mapping[str, TrajectoryEvaluation]) -> None:
    """Top view of the aligned estimates and the relative error box plots of one traversal."""
    title = f"{name} ({truth.kind})" if truth.kind else name
    plot_trajectories(
        out / f"trajectories_{slug(name)}.png",
        truth.poses,
        {method: e.aligned for method, e in evaluations.items()},
        plane=truth.plane,
        title=title,
    )
    plot_relative_errors(
        out / f"relative_errors_{slug(name)}.png",
        {method: e.relative for method, e in evaluations.items()},
        title=title,
    )
