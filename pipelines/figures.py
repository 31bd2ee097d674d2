"""The paper's figures, one command each: `pipe loss-landscape` (Fig. 5), `pipe show` (Fig. 2), `pipe map` (Fig. 1)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import click

from deeplo.config import AXES, DEFAULT_RANGE, DEFAULT_SLICES, DEFAULT_STEP
from pipelines import common

if TYPE_CHECKING:
    import numpy as np


def _per_axis(text: str | None, default: tuple[float, ...], name: str) -> tuple[float, ...]:
    """``a,b,c,d,e,f`` (one per axis) or ``t,r`` (translation m, rotation deg) -> six positive floats."""
    if text is None:
        return default
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a list of numbers", param_hint=name) from None
    if len(values) == 2:
        values = [values[0]] * 3 + [values[1]] * 3
    if len(values) != 6 or min(values) <= 0:
        raise click.BadParameter(f"give 6 positive values ({','.join(AXES)}) or 2 (translation m, rotation deg)", param_hint=name)
    return tuple(values)


def _slices(text: str) -> list[tuple[str, str]]:
    pairs = [tuple(part.split(":")) for part in text.split(",") if part]
    if any(len(pair) != 2 or not set(pair) <= set(AXES) or pair[0] == pair[1] for pair in pairs) or len(pairs) > 2:
        raise click.BadParameter(f"up to two slices like dx:dy,dpitch:dyaw (axes {', '.join(AXES)})", param_hint="--slices")
    return pairs


def _frame(data: str, group: str, row: int) -> np.ndarray:
    """The (6, H, W) network input of a store row: vertex stacked on normal."""
    import numpy as np

    from deeplo import store

    return np.concatenate(store.read_frame(data, group, row))


@click.command("loss-landscape")
@common.data_options(single=True)
@click.option("--pair", type=click.IntRange(min=0), required=True, help="Store row t of the pair (t, t+1).")
@click.option("--checkpoint", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="Trained model: marks its prediction; needed for --around pred.")
@click.option("--around", type=click.Choice(["gt", "identity", "pred"]), default="gt", show_default=True,
              help="Centre pose of the perturbations.")
@click.option("--range", "extent", help=f"Sweep half-width per axis: 6 values ({','.join(AXES)}; m, deg) or 2 (m, deg). "
              f"Default: {','.join(map(str, DEFAULT_RANGE))}.")
@click.option("--step", help=f"Sweep step per axis, the same way. Default: {','.join(map(str, DEFAULT_STEP))}.")
@click.option("--slices", default=",".join(":".join(p) for p in DEFAULT_SLICES), show_default=True,
              help="2-D slices over axis pairs ('' for none).")
@click.option("--slice-points", type=click.IntRange(min=3), default=41, show_default=True, help="Points per axis of each slice.")
@click.option("--max-distance", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="ICP association gate (m).")
@click.option("--device", default="auto", show_default=True, help="Device of the model: auto, cpu, cuda.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@common.one_line_errors
def loss_landscape_command(data: str, sequences: str | None, pair: int, checkpoint: Path | None, around: str, extent: str | None,
                           step: str | None, slices: str, slice_points: int, max_distance: float, device: str, out: Path) -> None:
    """The unsupervised loss over 1-D sweeps of each axis and 2-D slices around a pair's pose (PNG, CSV, JSON)."""
    import numpy as np

    from deeplo import store
    from deeplo.figures import plot_landscape
    from deeplo.infer import predict_pair, resolve_device
    from deeplo.landscape import loss_landscape, perturbation_grid, perturbation_of
    from deeplo.checkpoint import load_model
    from deeplo.trajectories import group_poses

    if around == "pred" and checkpoint is None:
        raise click.BadParameter("--around pred needs --checkpoint", param_hint="--around")
    data, (group,) = common.data_groups(data, sequences, single=True)
    node = store.open_group(data, group)
    poses = group_poses(data, group)
    if pair + 1 >= len(poses):
        raise click.BadParameter(f"group {group} has {len(poses)} frames; the last pair starts at {len(poses) - 2}", param_hint="--pair")
    axis_pairs = _slices(slices)
    candidates = {"identity": np.eye(4), "gt": poses.relative_ground_truth()[pair]}
    if checkpoint is not None:
        torch_device = resolve_device(device)
        model = load_model(checkpoint, torch_device)
        candidates["pred"] = predict_pair(model, _frame(data, group, pair), _frame(data, group, pair + 1), torch_device)
    centre = candidates[around]
    if not np.isfinite(centre).all():
        raise click.ClickException(f"pair {pair} of {group} has no ground truth; use --around identity or pred")
    perturbation, kind = perturbation_grid(_per_axis(extent, DEFAULT_RANGE, "--range"), _per_axis(step, DEFAULT_STEP, "--step"),
                                           axis_pairs, slice_points)
    (vertex, normal), (vertex_1,) = store.read_frame(data, group, pair), store.read_frame(data, group, pair + 1, ["vertex"])
    landscape = loss_landscape(vertex, normal, vertex_1, centre,
                               store.read_layout(node).projection, perturbation, kind, max_distance=max_distance)
    marks = {name: perturbation_of(pose, centre) for name, pose in candidates.items()
             if name != around and np.isfinite(pose).all()}
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"landscape_{group}_{pair:06d}"
    landscape.write_csv(stem.with_suffix(".csv"))
    plot_landscape(stem.with_suffix(".png"), landscape, axis_pairs, marks,
                   title=f"Unsupervised loss around the {around} pose, {group} pair {pair}-{pair + 1}")
    summary = {
        "group": group, "pair": pair, "around": around, "centre": centre.tolist(),
        "minimum": landscape.minima(), "marks": {name: dict(zip(AXES, mark.tolist())) for name, mark in marks.items()},
        "evaluations": len(perturbation),
    }
    stem.with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    minimum = ", ".join(f"{axis} {value:+.3g}" for axis, value in summary["minimum"].items())
    click.echo(f"loss-landscape: {len(perturbation)} poses; minimum per axis (m, deg): {minimum}; {stem}.png/.csv/.json")


@click.command("show")
@common.data_options(single=True)
@click.option("--frame", type=click.IntRange(min=0), default=0, show_default=True, help="Store row.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG file.")
@common.one_line_errors
def show_command(data: str, sequences: str | None, frame: int, out: Path) -> None:
    """The vertex map coloured by range and the normal map as RGB (Fig. 2)."""
    data, (group,) = common.data_groups(data, sequences, single=True)
    from deeplo import store
    from deeplo.figures import plot_maps

    node = store.open_group(data, group)
    if frame >= node["vertex"].shape[0]:
        raise click.BadParameter(f"group {group} has {node['vertex'].shape[0]} frames", param_hint="--frame")
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_maps(out, *store.read_frame(data, group, frame), title=f"{group}, frame {frame}")
    click.echo(f"show: {out}")


@click.command("map")
@click.option("--pred", type=click.Path(exists=True, path_type=Path), required=True,
              help="Trajectory, KITTI format: DIR/<seq>.txt as infer writes it, or DIR (its <seq>.txt).")
@common.data_options(single=True)
@click.option("--every", type=click.IntRange(min=1), help="Use every k-th scan. Default: at most 200 scans.")
@click.option("--voxel", type=click.FloatRange(min=0, min_open=True), default=0.2, show_default=True,
              help="Voxel size (m) of the subsampling.")
@click.option("--max-points", type=click.IntRange(min=1), default=200_000, show_default=True, help="Points in the PLY at most.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@common.one_line_errors
def map_command(pred: Path, data: str, sequences: str | None, every: int | None, voxel: float, max_points: int,
                out: Path) -> None:
    """The point cloud accumulated along a trajectory, coloured by time: PLY and a top-view PNG (Fig. 1)."""
    import numpy as np

    data, (group,) = common.data_groups(data, sequences, single=True)
    from deeplo import store
    from deeplo.figures import plot_point_map
    from deeplo.pointmap import accumulate, time_colours, write_ply
    from deeplo.trajectories import group_poses, read_trajectory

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
    png = plot_point_map(out / f"map_{group}.png", point_map, colours, world[rows, :3, 3], title=f"{pred.parent.name}/{pred.name} on {group}")
    click.echo(f"map: {len(point_map.points)} points from {len(rows[::every])} scans: {ply}, {png}")


commands = (loss_landscape_command, show_command, map_command)
