"""The paper's figures, one command each: `pipe loss-landscape` (Fig. 5), `pipe show` (Fig. 2), `pipe map` (Fig. 1)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import click

from deeplo.config.choices import AXES, DEFAULT_RANGE, DEFAULT_SLICES, DEFAULT_STEP
from pipelines import errors, options

if TYPE_CHECKING:
    from deeplo.figures.paper import PointMapFiles


def per_axis(text: str | None, default: tuple[float, ...], name: str) -> tuple[float, ...]:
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
        raise click.BadParameter(
            f"give 6 positive values ({','.join(AXES)}) or 2 (translation m, rotation deg)", param_hint=name
        )
    return tuple(values)


def parse_slices(text: str) -> list[tuple[str, str]]:
    """``dx:dy,dpitch:dyaw`` -> up to two pairs of axes."""
    pairs = [tuple(part.split(":")) for part in text.split(",") if part]
    if any(len(pair) != 2 or not set(pair) <= set(AXES) or pair[0] == pair[1] for pair in pairs) or len(pairs) > 2:
        raise click.BadParameter(
            f"up to two slices like dx:dy,dpitch:dyaw (axes {', '.join(AXES)})", param_hint="--slices"
        )
    return pairs


@click.command("loss-landscape", context_settings=options.STAGE_SETTINGS)
@options.data_options(single=True)
@click.option("--pair", type=click.IntRange(min=0), required=True, help="Store row t of the pair (t, t+1).")
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    help="Trained model: marks its prediction; needed for --around pred.",
)
@click.option(
    "--around",
    type=click.Choice(["gt", "identity", "pred"]),
    default="gt",
    show_default=True,
    help="Centre pose of the perturbations.",
)
@click.option(
    "--range",
    "extent",
    help=f"Sweep half-width per axis: 6 values ({','.join(AXES)}; m, deg) or 2 (m, deg). "
    f"Default: {','.join(map(str, DEFAULT_RANGE))}.",
)
@click.option("--step", help=f"Sweep step per axis, the same way. Default: {','.join(map(str, DEFAULT_STEP))}.")
@click.option(
    "--slices",
    default=",".join(":".join(p) for p in DEFAULT_SLICES),
    show_default=True,
    help="2-D slices over axis pairs ('' for none).",
)
@click.option(
    "--slice-points", type=click.IntRange(min=3), default=41, show_default=True, help="Points per axis of each slice."
)
@click.option(
    "--max-distance",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="ICP association gate (m).",
)
@options.device_option("the model")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@errors.one_line_errors
def loss_landscape_command(
    data: str,
    sequences: str | None,
    pair: int,
    checkpoint: Path | None,
    around: str,
    extent: str | None,
    step: str | None,
    slices: str,
    slice_points: int,
    max_distance: float,
    device: str,
    out: Path,
) -> None:
    """The unsupervised loss over 1-D sweeps of each axis and 2-D slices around a pair's pose (PNG, CSV, JSON)."""
    from deeplo.figures.paper import landscape_figure

    if around == "pred" and checkpoint is None:
        raise click.BadParameter("--around pred needs --checkpoint", param_hint="--around")
    data, (group,) = options.data_groups(data, sequences, single=True)
    with figure_arguments():
        summary, stem = landscape_figure(
            data,
            group,
            pair,
            out,
            checkpoint,
            around,
            per_axis(extent, DEFAULT_RANGE, "--range"),
            per_axis(step, DEFAULT_STEP, "--step"),
            parse_slices(slices),
            slice_points,
            max_distance,
            device,
        )
    say_landscape(summary, stem)


@click.command("show", context_settings=options.STAGE_SETTINGS)
@options.data_options(single=True)
@click.option("--frame", type=click.IntRange(min=0), default=0, show_default=True, help="Store row.")
@click.option("--out", type=click.Path(dir_okay=False, path_type=Path), required=True, help="PNG file.")
@errors.one_line_errors
def show_command(data: str, sequences: str | None, frame: int, out: Path) -> None:
    """The vertex map coloured by range and the normal map as RGB (Fig. 2)."""
    from deeplo.figures.paper import maps_figure

    data, (group,) = options.data_groups(data, sequences, single=True)
    with figure_arguments():
        click.echo(f"show: {maps_figure(data, group, frame, out)}")


@click.command("map", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--pred",
    type=click.Path(exists=True, path_type=Path),
    required=True,
    help="Trajectory, KITTI format: DIR/<seq>.txt as infer writes it, or DIR (its <seq>.txt).",
)
@options.data_options(single=True)
@click.option("--every", type=click.IntRange(min=1), help="Use every k-th scan. Default: at most 200 scans.")
@click.option(
    "--voxel",
    type=click.FloatRange(min=0, min_open=True),
    default=0.2,
    show_default=True,
    help="Voxel size (m) of the subsampling.",
)
@click.option(
    "--max-points", type=click.IntRange(min=1), default=200_000, show_default=True, help="Points in the PLY at most."
)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True, help="Output folder.")
@errors.one_line_errors
def map_command(
    pred: Path, data: str, sequences: str | None, every: int | None, voxel: float, max_points: int, out: Path
) -> None:
    """The point cloud accumulated along a trajectory, coloured by time: PLY and a top-view PNG (Fig. 1)."""
    from deeplo.figures.paper import point_map_figure

    data, (group,) = options.data_groups(data, sequences, single=True)
    say_point_map(point_map_figure(pred, data, group, out, every, voxel, max_points))


def say_landscape(summary: dict, stem: Path) -> None:
    """The line of a loss landscape written (`deeplo.figures.paper.landscape_figure`)."""
    minimum = ", ".join(f"{axis} {value:+.3g}" for axis, value in summary["minimum"].items())
    click.echo(
        f"loss-landscape: {summary['evaluations']} poses; minimum per axis (m, deg): {minimum}; {stem}.png/.csv/.json"
    )


def say_point_map(files: PointMapFiles) -> None:
    """The line of a point map written (`deeplo.figures.paper.point_map_figure`)."""
    click.echo(f"map: {files.points} points from {files.scans} scans: {files.ply}, {files.png}")


@contextlib.contextmanager
def figure_arguments() -> Iterator[None]:
    """A figure's argument out of its group's range as the usage error of its option."""
    from deeplo.figures.paper import FigureArgumentError

    try:
        yield
    except FigureArgumentError as error:
        raise click.BadParameter(str(error), param_hint=error.param) from None


commands = (loss_landscape_command, show_command, map_command)
