"""The paper's figures of a store group, as files: Fig. 2 (input maps), Fig. 5 (loss landscape), Fig. 1 (point map).

A value out of the group's range is a `FigureArgumentError` naming the option it came from.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deeplo.config.choices import AXES, DEFAULT_RANGE, DEFAULT_SLICES, DEFAULT_STEP
from deeplo.io import store

if TYPE_CHECKING:
    import zarr

    from deeplo.figures.landscape import Landscape


class FigureArgumentError(ValueError):
    """An argument out of the group's range; ``param`` names its command-line option."""

    def __init__(self, message: str, param: str) -> None:
        super().__init__(message)
        self.param = param


@dataclass(frozen=True)
class PointMapFiles:
    """What `point_map_figure` wrote and from how much."""

    ply: Path
    png: Path
    points: int
    scans: int


def _frame(data: str, group: str, row: int) -> np.ndarray:
    """The (6, H, W) network input of a store row: vertex stacked on normal."""
    return np.concatenate(store.read_frame(data, group, row))


def landscape_figure(
    data: str,
    group: str,
    pair: int,
    out: Path,
    checkpoint: Path | None = None,
    around: str = "gt",
    extent: tuple[float, ...] = DEFAULT_RANGE,
    step: tuple[float, ...] = DEFAULT_STEP,
    slices: Sequence[tuple[str, str]] = DEFAULT_SLICES,
    slice_points: int = 41,
    max_distance: float = 1.0,
    device: str = "auto",
) -> tuple[dict, Path]:
    """The unsupervised loss over 1-D sweeps of each axis and 2-D ``slices`` around pair ``pair``'s pose, as
    ``out/landscape_<group>_<pair>.{png,csv,json}``; returns the JSON summary and the files' stem.

    ``around``: the centre pose, ``gt``, ``identity`` or ``pred`` (the ``checkpoint``'s prediction, marked otherwise).
    """
    from deeplo.figures.landscape import perturbation_grid, perturbation_of
    from deeplo.figures.plots import plot_landscape

    node = store.open_group(data, group)
    candidates = _candidate_poses(data, group, pair, checkpoint, device)
    centre = candidates[around]
    if not np.isfinite(centre).all():
        raise ValueError(f"pair {pair} of {group} has no ground truth; use --around identity or pred")
    perturbation, kind = perturbation_grid(extent, step, slices, slice_points)
    landscape = _pair_landscape(data, node, group, pair, centre, perturbation, kind, max_distance)
    marks = {
        name: perturbation_of(pose, centre)
        for name, pose in candidates.items()
        if name != around and np.isfinite(pose).all()
    }
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"landscape_{group}_{pair:06d}"
    landscape.write_csv(stem.with_suffix(".csv"))
    plot_landscape(
        stem.with_suffix(".png"),
        landscape,
        slices,
        marks,
        title=f"Unsupervised loss around the {around} pose, {group} pair {pair}-{pair + 1}",
    )
    summary = {
        "group": group,
        "pair": pair,
        "around": around,
        "centre": centre.tolist(),
        "minimum": landscape.minima(),
        "marks": {name: dict(zip(AXES, mark.tolist(), strict=True)) for name, mark in marks.items()},
        "evaluations": len(perturbation),
    }
    stem.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary, stem


def _candidate_poses(data: str, group: str, pair: int, checkpoint: Path | None, device: str) -> dict[str, np.ndarray]:
    """The poses a landscape can be centred on, relative motions of pair ``pair``: ``identity``, ``gt`` (NaN where the
    group has none) and, with a ``checkpoint``, its prediction ``pred``."""
    from deeplo.evaluate.trajectories import group_poses
    from deeplo.network.checkpoint import load_model
    from deeplo.odometry.infer import predict_pair
    from deeplo.runtime.devices import resolve_device

    poses = group_poses(data, group)
    if pair + 1 >= len(poses):
        raise FigureArgumentError(
            f"group {group} has {len(poses)} frames; the last pair starts at {len(poses) - 2}", "--pair"
        )
    candidates = {"identity": np.eye(4), "gt": poses.relative_ground_truth()[pair]}
    if checkpoint is not None:
        torch_device = resolve_device(device)
        model = load_model(checkpoint, torch_device)
        candidates["pred"] = predict_pair(model, _frame(data, group, pair), _frame(data, group, pair + 1), torch_device)
    return candidates


def _pair_landscape(
    data: str,
    node: zarr.Group,
    group: str,
    pair: int,
    centre: np.ndarray,
    perturbation: np.ndarray,
    kind: np.ndarray,
    max_distance: float,
) -> Landscape:
    """The loss of pair ``pair``'s maps at each ``perturbation`` of ``centre`` (`loss_landscape`), projected as the
    store group ``node`` records."""
    from deeplo.figures.landscape import loss_landscape

    (vertex, normal), (vertex_1,) = (
        store.read_frame(data, group, pair),
        store.read_frame(data, group, pair + 1, ["vertex"]),
    )
    projection = store.read_layout(node).projection
    return loss_landscape(vertex, normal, vertex_1, centre, projection, perturbation, kind, max_distance=max_distance)


def maps_figure(data: str, group: str, frame: int, out: Path) -> Path:
    """The vertex map of store row ``frame`` coloured by range and its normal map as RGB (Fig. 2), as the PNG
    ``out``."""
    from deeplo.figures.plots import plot_maps

    node = store.open_group(data, group)
    if frame >= node["vertex"].shape[0]:
        raise FigureArgumentError(f"group {group} has {node['vertex'].shape[0]} frames", "--frame")
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_maps(out, *store.read_frame(data, group, frame), title=f"{group}, frame {frame}")
    return out


def point_map_figure(
    pred: Path,
    data: str,
    group: str,
    out: Path,
    every: int | None = None,
    voxel: float = 0.2,
    max_points: int = 200_000,
) -> PointMapFiles:
    """The point cloud of ``group`` accumulated along the KITTI-format trajectory ``pred`` (a file, or the folder of
    ``<group>.txt``), coloured by time: ``out/map_<group>.{ply,png}`` (Fig. 1). ``every``: every k-th scan (default:
    at most 200 scans); ``voxel`` (m) subsamples to at most ``max_points``."""
    from deeplo.evaluate.trajectories import group_poses, read_trajectory
    from deeplo.figures.cloud import accumulate, time_colours, write_ply
    from deeplo.figures.plots import plot_point_map

    pred = pred / f"{group}.txt" if pred.is_dir() else pred
    poses, rows = read_trajectory(pred, group_poses(data, group))
    every = every or max(1, math.ceil(len(rows) / 200))
    world = np.full((int(rows.max()) + 1, 4, 4), np.nan)
    world[rows] = np.linalg.inv(poses[0]) @ poses
    scans = ((int(row), store.read_frame(data, group, int(row), ["vertex"])[0]) for row in rows[::every])
    point_map = accumulate(scans, world, voxel, max_points)
    colours = time_colours(point_map.time)
    out.mkdir(parents=True, exist_ok=True)
    ply = write_ply(out / f"map_{group}.ply", point_map.points, colours)
    png = plot_point_map(
        out / f"map_{group}.png",
        point_map,
        colours,
        world[rows, :3, 3],
        title=f"{pred.parent.name}/{pred.name} on {group}",
    )
    return PointMapFiles(ply, png, len(point_map.points), len(rows[::every]))
