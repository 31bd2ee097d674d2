"""One sequence's numbers (devkit metric, ATE, RPE); the paper's Table I (KITTI) and Table II (Oxford, ATE)
as Markdown / CSV."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from deeplo.evaluate.ate_rpe import RelativeErrors, error_stats, position_errors, relative_errors
from deeplo.evaluate.kitti_metric import SegmentErrors, segment_errors
from deeplo.evaluate.umeyama import Alignment, align_trajectory

NO_SEGMENT = (
    "n/a: no segment of the devkit's lengths (100 to 800 m) fits in the trajectory, so the devkit metric has "
    "no value there (null in metrics.json)"
)

TableRows = Mapping[str, Mapping[str, tuple[float, float]]]  # method -> column -> (t_rel, r_rel)
AteRows = Mapping[str, Mapping[str, float]]  # method -> traversal -> ATE RMSE (m)


@dataclass(frozen=True)
class SequenceEvaluation:
    """Everything measured on one sequence; ``to_dict`` gives the JSON-ready numbers."""

    frames: np.ndarray  # (M,) evaluated ground-truth frame indices
    ground_truth: np.ndarray  # (M, 4, 4) re-anchored ground truth at those frames
    prediction: np.ndarray  # (M, 4, 4) re-anchored, aligned prediction
    alignment: Alignment
    scale: float
    segments: SegmentErrors
    position_errors: np.ndarray  # (M,) m
    rpe: RelativeErrors  # consecutive frames

    def to_dict(self) -> dict:
        """t_rel (%), r_rel (deg/100 m), per-length errors, ATE (m), RPE (m, deg) statistics."""
        return {
            "frames": len(self.frames),
            "alignment": self.alignment,
            "scale": self.scale,
            "t_rel": self.segments.t_rel,
            "r_rel": self.segments.r_rel,
            "segments": len(self.segments),
            "by_length": {
                f"{length:g}": {"t_rel": part.t_rel, "r_rel": part.r_rel, "segments": len(part)}
                for length, part in self.segments.by_length().items()
            },
            "ate": error_stats(self.position_errors),
            "rpe": {"translation": error_stats(self.rpe.translation), "rotation": error_stats(self.rpe.rotation)},
        }


def evaluate_sequence(
    ground_truth: np.ndarray,
    prediction: np.ndarray,
    frames: np.ndarray | None = None,
    alignment: Alignment = "se3",
) -> SequenceEvaluation:
    """Evaluate a predicted trajectory against the full ground truth of its sequence.

    ``frames`` are the ground-truth frame indices of the predicted poses (default: all).
    Both trajectories are re-anchored at the first predicted frame (poses relative to it),
    the prediction is aligned to the ground truth once (``"se3"``, ``"sim3"`` or ``"none"``),
    and every metric uses that aligned prediction: the devkit metric (invariant to a rigid
    alignment; Sim(3) corrects scale), ATE (RMSE of positions) and RPE over consecutive frames.
    ``alignment="sim3"`` is kitti-odom-eval's ``--align 7dof``.
    """
    frames = np.arange(len(prediction)) if frames is None else np.asarray(frames)
    ground_truth = np.linalg.inv(ground_truth[frames[0]]) @ ground_truth
    prediction = np.linalg.inv(prediction[0]) @ prediction
    reference = ground_truth[frames]
    aligned, _, scale = align_trajectory(prediction, reference, alignment)
    return SequenceEvaluation(
        frames=frames,
        ground_truth=reference,
        prediction=aligned,
        alignment=alignment,
        scale=scale,
        segments=segment_errors(ground_truth, aligned, frames),
        position_errors=position_errors(reference, aligned, alignment="none"),
        rpe=relative_errors(reference, aligned, frames=frames),
    )


def table_row(
    evaluations: Mapping[str, SequenceEvaluation], overall: str | None = "mean"
) -> dict[str, tuple[float, float]]:
    """One method's ``{sequence: (t_rel, r_rel)}``, plus ``overall`` over all pooled segments."""
    row = {name: (e.segments.t_rel, e.segments.r_rel) for name, e in evaluations.items()}
    if overall is not None:
        pooled = SegmentErrors.concatenate(e.segments for e in evaluations.values())
        row[overall] = (pooled.t_rel, pooled.r_rel)
    return row


def _table(rows: TableRows, columns: Sequence[str] | None, number: str) -> list[list[str]]:
    """Header plus one line per method; a missing entry is empty."""
    if columns is None:
        columns = list(dict.fromkeys(column for row in rows.values() for column in row))
    header = ["Method"] + [f"{column} {metric}" for column in columns for metric in ("t_rel", "r_rel")]
    lines = [header]
    for method, row in rows.items():
        cells = [method]
        for column in columns:
            values = row.get(column)
            cells += [cell(number, value) for value in values] if values is not None else ["", ""]
        lines.append(cells)
    return lines


def cell(number: str, value: float) -> str:
    """A table's number (``number % value``), or n/a where it is not finite (a metric with nothing to measure)."""
    return number % value if math.isfinite(value) else "n/a"


def table_markdown(rows: TableRows, columns: Sequence[str] | None = None, digits: int = 2) -> str:
    """The paper's Table I layout: method rows; per sequence t_rel (%) and r_rel (deg/100 m); a value the devkit metric
    has not (no segment fits) is n/a, with a note saying why."""
    lines = _table(rows, columns, f"%.{digits}f")
    note = f"\n{NO_SEGMENT}\n" if any("n/a" in line[1:] for line in lines[1:]) else ""
    return _markdown(lines, text_columns=1) + note


def strict_json(value: Any) -> str:
    """``value`` as indented JSON that strict parsers read: NaN and infinities as null (the Markdown says why)."""
    return json.dumps(_finite_or_none(value), indent=2, allow_nan=False) + "\n"


def _finite_or_none(value: Any) -> Any:
    """``value`` with every float that is not finite replaced by None, through dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(item) for item in value]
    return value


def table_csv(rows: TableRows, columns: Sequence[str] | None = None) -> str:
    """Table I as CSV, full precision."""
    return _csv(_table(rows, columns, "%.17g"))


def _ate_table(types: Mapping[str, str], ate: AteRows, number: str) -> list[list[str]]:
    """Header (traversal, type, one column per method) plus one line per traversal; a missing entry is empty."""
    lines = [["Traversal", "Type", *ate]]
    for traversal, kind in types.items():
        lines.append([traversal, kind, *(number % row[traversal] if traversal in row else "" for row in ate.values())])
    return lines


def ate_table_markdown(types: Mapping[str, str], ate: AteRows, digits: int = 2) -> str:
    """The paper's Table II layout: per traversal (``types``: traversal -> type) each method's ATE RMSE (m)."""
    return _markdown(_ate_table(types, ate, f"%.{digits}f"), text_columns=2)


def ate_table_csv(types: Mapping[str, str], ate: AteRows) -> str:
    """Table II as CSV, full precision."""
    return _csv(_ate_table(types, ate, "%.17g"))


def _markdown(lines: list[list[str]], text_columns: int) -> str:
    header, *body = lines
    rule = ["---"] * text_columns + ["---:"] * (len(header) - text_columns)
    return "\n".join("| " + " | ".join(line) + " |" for line in [header, rule, *body]) + "\n"


def _csv(lines: list[list[str]]) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(lines)
    return buffer.getvalue()
