"""The KITTI protocol: predicted trajectories against ground truth: Table I, numbers (JSON) and PNG plots.

The Oxford protocol (Table II and Fig. 7) is `deeplo.evaluate.traversals`. Ground truth is a KITTI ``poses`` folder
(``<seq>.txt``, camera 0) or a store, whose ``pose`` arrays are converted to the frame the trajectories are written in
(`deeplo.evaluate.trajectories`): camera 0 for KITTI groups, the sensor frame otherwise. Written to ``out``:

- ``table.md`` / ``table.csv``: the paper's Table I (method rows; per sequence and over all
  sequences pooled, t_rel in % and r_rel in deg/100 m, the KITTI devkit metric);
- ``ate_rpe.md``: ATE (RMSE), RPE (consecutive frames and over ``--rpe-delta`` metres; mean and RMSE) and the
  end-point drift (the last pose's position error over the path length, both anchored at the first frame);
- ``metrics.json``: every number, per method and sequence;
- ``trajectories_<seq>.png``, ``errors_vs_length_<seq>.png`` (the devkit's segment lengths, or 10-50 % of the
  path where fewer than two of them fit it), ``errors_vs_length.png`` (pooled, with two or more sequences)
  and ``frame_errors_<seq>_<method>.png``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from deeplo.evaluate.report import cell, strict_json
from deeplo.runtime.names import slug

if TYPE_CHECKING:
    import numpy as np

    from deeplo.evaluate.kitti_metric import SegmentErrors
    from deeplo.evaluate.report import SequenceEvaluation

OVERALL = "overall"


def ground_truth(gt: str, sequence: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Output-frame ground-truth poses of a sequence, their frame numbers, and the top-view plane."""
    import numpy as np

    from deeplo.evaluate.trajectories import group_poses
    from deeplo.evaluate.trajectory_io import read_kitti_poses

    path = Path(gt) / f"{sequence}.txt"
    if path.is_file():
        poses, frames = read_kitti_poses(path)
        return poses, frames, "xz"
    group = group_poses(gt, sequence)
    missing = int((~np.isfinite(group.ground_truth).all(axis=(1, 2))).sum())
    if missing:
        raise ValueError(f"{gt}/{sequence}: {missing} frames have no ground truth")
    return group.to_output(group.ground_truth), group.source_index, group.plane


def evaluate_methods(
    predictions: Mapping[str, Path],
    gt: str,
    sequences: Sequence[str],
    out: Path,
    alignment: str = "se3",
    rpe_delta: float = 10.0,
    allow_partial: bool = False,
) -> dict:
    """Evaluate each method's ``<folder>/<seq>.txt``, write tables, JSON and plots to ``out``; return the JSON dict.

    A prediction must have a pose for every ground-truth frame and no other (ValueError naming both counts);
    ``allow_partial`` scores the frames they share instead, and the tables say so.
    """
    out.mkdir(parents=True, exist_ok=True)
    scores: dict[str, dict[str, Score]] = {method: {} for method in predictions}
    for sequence in sequences:
        reference, reference_frames, plane = ground_truth(gt, sequence)
        for method, folder in predictions.items():
            scores[method][sequence] = score_prediction(
                folder / f"{sequence}.txt", reference, reference_frames, f"{gt}/{sequence}", alignment, allow_partial
            )
        _plot_sequence(out, sequence, plane, {method: by[sequence].evaluation for method, by in scores.items()})
    if len(sequences) > 1:
        _plot_pooled(out, scores, sequences)
    _write_tables(out, scores, sequences)
    numbers = {
        "ground_truth": str(gt),
        "alignment": alignment,
        "rpe_delta_m": rpe_delta,
        "methods": {method: _method_numbers(predictions[method], by, rpe_delta) for method, by in scores.items()},
    }
    (out / "ate_rpe.md").write_text(ate_rpe_markdown(numbers, sequences))
    (out / "metrics.json").write_text(strict_json(numbers))
    return numbers


@dataclass(frozen=True)
class Score:
    """One method's evaluation of one sequence, its end-point drift and, for a partial prediction, what was scored."""

    evaluation: SequenceEvaluation
    end_point: dict[str, float]  # `deeplo.evaluate.end_point_drift`
    partial: str | None  # e.g. "5 of 6 ground-truth frames scored" (``allow_partial``)


def score_prediction(
    path: Path,
    reference: np.ndarray,
    reference_frames: np.ndarray,
    where: str,
    alignment: str,
    allow_partial: bool,
) -> Score:
    """The `Score` of the trajectory at ``path`` against the ground truth ``where`` (its poses and frame numbers),
    on the frames they share (`_common_frames`)."""
    from deeplo.evaluate.ate_rpe import end_point_drift
    from deeplo.evaluate.report import evaluate_sequence
    from deeplo.evaluate.trajectories import frame_rows
    from deeplo.evaluate.trajectory_io import read_kitti_poses

    prediction, frames = read_kitti_poses(path)
    prediction, frames, note = _common_frames(path, prediction, frames, reference_frames, where, allow_partial)
    rows = frame_rows(reference_frames, frames, str(path))
    try:
        evaluation = evaluate_sequence(reference, prediction, rows, alignment)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return Score(evaluation, end_point_drift(reference[rows], prediction), note)


def _write_tables(out: Path, scores: Mapping[str, Mapping[str, Score]], sequences: Sequence[str]) -> None:
    """``table.md`` (Table I, then notes on partial predictions and sequences too short for the devkit) and
    ``table.csv``."""
    from deeplo.evaluate.report import table_csv, table_markdown, table_row

    evaluations = {method: {s: score.evaluation for s, score in by.items()} for method, by in scores.items()}
    rows = {method: table_row(by_sequence, overall=OVERALL) for method, by_sequence in evaluations.items()}
    columns = [*sequences, OVERALL]
    notes = "".join(
        f"\nPartial (--allow-partial): {method} {sequence}: {score.partial}\n"
        for method, by_sequence in scores.items()
        for sequence, score in by_sequence.items()
        if score.partial
    )
    notes += "".join(f"\n{note}\n" for note in _empty_metric_notes(evaluations, sequences))
    (out / "table.md").write_text(table_markdown(rows, columns) + notes)
    (out / "table.csv").write_text(table_csv(rows, columns))


def _method_numbers(prediction: Path, scores: Mapping[str, Score], rpe_delta: float) -> dict:
    """One method's entry of ``metrics.json``: its prediction folder, each sequence's numbers and the pooled devkit
    numbers."""
    return {
        "prediction": str(prediction),
        "sequences": {
            sequence: {**_numbers(score.evaluation, rpe_delta), "end_point": score.end_point, "partial": score.partial}
            for sequence, score in scores.items()
        },
        OVERALL: _pooled(score.evaluation for score in scores.values()),
    }


def _common_frames(
    path: Path,
    prediction: np.ndarray,
    frames: np.ndarray,
    reference_frames: np.ndarray,
    reference: str,
    allow_partial: bool,
) -> tuple[np.ndarray, np.ndarray, str | None]:
    """The prediction's poses and frames when they are the ground truth's; with ``allow_partial`` those they share,
    and a note saying how many of how many. Else a ValueError naming both counts."""
    import numpy as np

    from deeplo.evaluate.trajectory_io import frames_path

    shared = np.isin(frames, reference_frames)
    if len(frames) == len(reference_frames) and shared.all():
        return prediction, frames, None
    if allow_partial and not frames_path(path).is_file() and np.array_equal(frames, np.arange(len(frames))):
        raise ValueError(
            f"{path}: {len(frames)} poses for the {len(reference_frames)} frames of {reference}, and no "
            f"{frames_path(path).name} beside it saying which frames they are: refused (a trajectory "
            "without its frame list, or cut short)"
        )
    if not allow_partial:
        raise ValueError(
            f"{path}: {len(frames)} poses, but the ground truth {reference} has {len(reference_frames)} frames "
            f"({int(shared.sum())} shared); --allow-partial scores the shared frames only"
        )
    if shared.sum() < 2:
        raise ValueError(
            f"{path}: {int(shared.sum())} of its {len(frames)} frames are ground-truth frames of {reference}; "
            "scoring needs 2 or more"
        )
    return (
        prediction[shared],
        frames[shared],
        f"{int(shared.sum())} of {len(reference_frames)} ground-truth frames scored",
    )


def ate_rpe_markdown(numbers: dict, sequences: Sequence[str]) -> str:
    """ATE RMSE, RPE (mean / RMSE) and end-point drift per method and sequence, as Markdown."""
    delta = f"{numbers['rpe_delta_m']:g} m"
    header = [
        "Method",
        "Seq",
        "ATE RMSE (m)",
        "RPE 1 frame t mean / RMSE (m)",
        "RPE 1 frame r mean / RMSE (deg)",
        f"RPE {delta} t mean / RMSE (m)",
        f"RPE {delta} r mean / RMSE (deg)",
        "End-point error (m) / path (m)",
        "End-point drift (%)",
    ]
    lines = [header, ["---", "---"] + ["---:"] * (len(header) - 2)]
    for method, entry in numbers["methods"].items():
        for sequence in sequences:
            n = entry["sequences"][sequence]
            pairs = [
                n["rpe"]["translation"],
                n["rpe"]["rotation"],
                n["rpe_distance"]["translation"],
                n["rpe_distance"]["rotation"],
            ]
            end = n["end_point"]
            lines.append(
                [
                    method,
                    sequence,
                    cell("%.4f", n["ate"]["rmse"]),
                    *(f"{cell('%.4f', p['mean'])} / {cell('%.4f', p['rmse'])}" for p in pairs),
                    f"{end['error_m']:.3f} / {end['path_m']:.1f}",
                    cell("%.2f", end["drift_percent"]),
                ]
            )
    table = "\n".join("| " + " | ".join(line) + " |" for line in lines) + "\n"
    if any("n/a" in line for line in table.splitlines()[2:]):
        table += (
            f"\nn/a: nothing to measure, e.g. no two frames {delta} of path apart on a path shorter than that "
            "(null in metrics.json).\n"
        )
    return table


def _empty_metric_notes(
    evaluations: Mapping[str, Mapping[str, SequenceEvaluation]], sequences: Sequence[str]
) -> list[str]:
    """Why a sequence has no devkit segments (no t_rel, r_rel), and where its drift is."""
    from deeplo.evaluate.kitti_metric import SEGMENT_LENGTHS, trajectory_distances

    notes = []
    for sequence in sequences:
        scored = [by_sequence[sequence] for by_sequence in evaluations.values()]
        if scored and not any(len(e.segments) for e in scored):
            path = float(trajectory_distances(scored[0].ground_truth)[-1])
            notes.append(
                f"{sequence}: its {path:.0f} m path is shorter than the devkit's shortest segment "
                f"({SEGMENT_LENGTHS[0]:g} m); ate_rpe.md gives its end-point drift."
            )
    return notes


def _numbers(evaluation: SequenceEvaluation, rpe_delta: float) -> dict:
    """The evaluation's numbers plus the RPE over ``rpe_delta`` metres of path."""
    from deeplo.evaluate.ate_rpe import error_stats, relative_errors

    over_distance = relative_errors(evaluation.ground_truth, evaluation.prediction, rpe_delta, unit="m")
    return {
        **evaluation.to_dict(),
        "rpe_distance": {
            "delta_m": rpe_delta,
            "pairs": len(over_distance.first),
            "translation": error_stats(over_distance.translation),
            "rotation": error_stats(over_distance.rotation),
        },
    }


def _pooled(evaluations) -> dict:
    """The devkit's overall numbers: all segments of all sequences pooled."""
    from deeplo.evaluate.kitti_metric import SegmentErrors

    pooled = SegmentErrors.concatenate(e.segments for e in evaluations)
    return {"t_rel": pooled.t_rel, "r_rel": pooled.r_rel, "segments": len(pooled)}


def _plot_sequence(out: Path, sequence: str, plane: str, evaluations: Mapping[str, SequenceEvaluation]) -> None:
    """Top view, error vs length, and per-frame errors of one sequence."""
    from deeplo.evaluate.plots import plot_errors_vs_length, plot_frame_errors, plot_trajectories

    reference = next(iter(evaluations.values())).ground_truth
    plot_trajectories(
        out / f"trajectories_{sequence}.png",
        reference,
        {m: e.prediction for m, e in evaluations.items()},
        plane=plane,
        title=f"Sequence {sequence}",
    )
    curves, note = length_curves(evaluations)
    plot_errors_vs_length(out / f"errors_vs_length_{sequence}.png", curves, title=f"Sequence {sequence}", note=note)
    for method, e in evaluations.items():
        starts = e.frames[e.rpe.first]
        plot_frame_errors(
            out / f"frame_errors_{sequence}_{slug(method)}.png",
            {
                "Position error (m)": (e.frames, e.position_errors),
                "RPE translation (m)": (starts, e.rpe.translation),
                "RPE rotation (deg)": (starts, e.rpe.rotation),
            },
            title=f"{method}, sequence {sequence}",
        )


def _plot_pooled(out: Path, scores: Mapping[str, Mapping[str, Score]], sequences: Sequence[str]) -> None:
    """``errors_vs_length.png``: each method's devkit segments of all sequences pooled."""
    from deeplo.evaluate.kitti_metric import SegmentErrors
    from deeplo.evaluate.plots import plot_errors_vs_length

    pooled = {
        method: SegmentErrors.concatenate(score.evaluation.segments for score in by_sequence.values())
        for method, by_sequence in scores.items()
    }
    plot_errors_vs_length(
        out / "errors_vs_length.png",
        pooled,
        title=f"Sequences {', '.join(sequences)}, pooled",
        note="" if any(map(len, pooled.values())) else "No sequence is long enough for a 100 m segment",
    )


def length_curves(evaluations: Mapping[str, SequenceEvaluation]) -> tuple[dict[str, SegmentErrors], str]:
    """Each method's segments for an error-vs-length curve of one sequence, and a note on their lengths: the devkit's
    where two or more of its lengths fit the sequence, else 10-50 % of the path length (the tutorial's)."""
    from deeplo.evaluate.kitti_metric import segment_errors, trajectory_distances
    from deeplo.evaluate.rpg import subtrajectory_lengths

    devkit = {method: e.segments for method, e in evaluations.items()}
    if max(len(segments.by_length()) for segments in devkit.values()) >= 2:
        return devkit, ""
    path = float(trajectory_distances(next(iter(evaluations.values())).ground_truth)[-1])
    lengths = subtrajectory_lengths(path)
    fits = "only 100 m fits" if any(map(len, devkit.values())) else "none fits"
    note = (
        f"Segments of {lengths[0]:g}-{lengths[-1]:g} m (10-50 % of the {path:.0f} m path): of the devkit's 100-800 m, "
        f"{fits} it"
    )
    return {
        method: segment_errors(e.ground_truth, e.prediction, lengths=lengths) for method, e in evaluations.items()
    }, note
