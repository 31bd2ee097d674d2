"""PNG plots (matplotlib, Agg canvas; no pyplot state): trajectories, error vs length, per-frame errors,
and the tutorial's relative errors over distance as box plots (the paper's Fig. 7)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from deeplo.evaluate.kitti_metric import SegmentErrors
from deeplo.evaluate.rpg import SubtrajectoryErrors

_AXES = {"x": 0, "y": 1, "z": 2}


def save_png(figure: Figure, path: str | Path) -> Path:
    """Render a matplotlib figure (no pyplot state) to a PNG file; returns its path."""
    path = Path(path)
    FigureCanvasAgg(figure)
    figure.savefig(path, format="png", dpi=120, bbox_inches="tight")
    return path


def plot_trajectories(
    path: str | Path,
    ground_truth: np.ndarray,
    predictions: Mapping[str, np.ndarray],
    plane: str = "xz",
    title: str = "",
) -> Path:
    """`trajectories_figure` as a PNG."""
    return save_png(trajectories_figure(ground_truth, predictions, plane, title), path)


def trajectories_figure(
    ground_truth: np.ndarray, predictions: Mapping[str, np.ndarray], plane: str = "xz", title: str = ""
) -> Figure:
    """Top view of the ground truth and predicted poses (N, 4, 4) on ``plane``: the ground truth a thick grey line
    under the others, each method a colour and line style of its own, a method that hardly moves (identity) a
    marker, the canvas shaped like the paths and the legend below it, covering no path.

    ``"xz"`` for KITTI camera-frame poses, ``"xy"`` for sensor (Velodyne / RobotCar) frames.
    """
    if len(plane) != 2 or not set(plane) <= set(_AXES):
        raise ValueError(f"plane must be two of x, y, z (e.g. 'xz'), got {plane!r}")
    axis_rows = [_AXES[plane[0]], _AXES[plane[1]]]
    tracks = {label: poses[:, axis_rows, 3] for label, poses in predictions.items()}
    truth = ground_truth[:, axis_rows, 3]
    width, height = _canvas_size([truth, *tracks.values()])
    columns = min(len(tracks) + 2, 4 if width >= 8 else 2)
    figure = Figure(figsize=(width, height + 0.3 * -(-(len(tracks) + 2) // columns)), layout="constrained")
    axes = figure.add_subplot()
    axes.plot(*truth.T, color="0.55", label="Ground truth", linewidth=3.5, solid_capstyle="round", zorder=1)
    axes.plot(*truth[0], "s", markersize=11, markerfacecolor="none", markeredgecolor="k", label="Start", zorder=2)
    still = 0.01 * max(_extent(truth).max(), 1e-9)
    for k, (label, track) in enumerate(tracks.items()):
        style = {"color": _COLOURS[k % len(_COLOURS)], "label": label, "zorder": 3}
        if _extent(track).max() < still:
            axes.plot(*track[-1], _MARKERS[k % len(_MARKERS)], markersize=7, **style)
        else:
            axes.plot(*track.T, linestyle=_LINE_STYLES[k % len(_LINE_STYLES)], linewidth=1.4, **style)
    axes.set(xlabel=f"{plane[0]} (m)", ylabel=f"{plane[1]} (m)", title=title, aspect="equal", adjustable="datalim")
    axes.grid(alpha=0.3)
    figure.legend(*axes.get_legend_handles_labels(), loc="outside lower center", ncols=columns)
    return figure


_COLOURS = tuple(f"C{k}" for k in (0, 1, 2, 3, 4, 5, 6, 8, 9))  # not C7, the ground truth's grey
_LINE_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))
_MARKERS = ("X", "P", "D", "^", "v", "*")


def _extent(points: np.ndarray) -> np.ndarray:
    """Width and height (2,) of the box around points (N, 2)."""
    return np.ptp(points, axis=0) if len(points) else np.zeros(2)


def _canvas_size(tracks: Sequence[np.ndarray], side: float = 9.0) -> tuple[float, float]:
    """Width and height (inches, the legend's rows not included) whose axes take the aspect of the box around every
    track, from 3:1 wide to 1:2 tall, the longer side ``side``."""
    points = np.concatenate([track for track in tracks if len(track)])
    points = points[np.isfinite(points).all(axis=1)]
    span_x, span_y = np.maximum(_extent(points), 1e-9)
    aspect = float(np.clip(span_y / span_x, 1 / 3, 2.0))  # height over width
    return (side, side * aspect + 0.6) if aspect <= 1.0 else (side / aspect + 0.8, side)


def plot_errors_vs_length(
    path: str | Path, segments: Mapping[str, SegmentErrors], title: str = "", note: str = ""
) -> Path:
    """`errors_vs_length_figure` as a PNG."""
    return save_png(errors_vs_length_figure(segments, title, note), path)


def errors_vs_length_figure(segments: Mapping[str, SegmentErrors], title: str = "", note: str = "") -> Figure:
    """Translation (%) and rotation (deg/100 m) error against segment length, one line per method, on log axes where
    some methods' errors dwarf the others'; ``note`` (which lengths, or why there are none) is printed under the
    panels, and "no segment" across them when no method has one."""
    figure = Figure(figsize=(10, 4.4), layout="constrained")
    translation_axes, rotation_axes = figure.subplots(1, 2)
    for k, (label, errors) in enumerate(segments.items()):
        by_length = errors.by_length()
        style = {"marker": "os^vDP"[k % 6], "linestyle": _LINE_STYLES[k % len(_LINE_STYLES)], "label": label}
        translation_axes.plot(list(by_length), [part.t_rel for part in by_length.values()], **style)
        rotation_axes.plot(list(by_length), [part.r_rel for part in by_length.values()], **style)
    translation_axes.set(xlabel="Path length (m)", ylabel="Translation error (%)")
    rotation_axes.set(xlabel="Path length (m)", ylabel="Rotation error (deg/100 m)")
    empty = not any(len(errors) for errors in segments.values())
    largest = {
        label: max([part.t_rel for part in errors.by_length().values()], default=0.0)
        for label, errors in segments.items()
    }
    log = bool(off_scale(largest)) and min(largest.values()) > 0
    for axes in (translation_axes, rotation_axes):
        if log:
            axes.set_yscale("log")
        else:
            axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3, which="both" if log else "major")
        if empty:
            axes.text(0.5, 0.5, "no segment", transform=axes.transAxes, ha="center", va="center", color="0.4")
        else:
            axes.legend()
    if note:
        figure.supxlabel(note, fontsize=9)
    figure.suptitle(title)
    return figure


def plot_frame_errors(path: str | Path, errors: Mapping[str, tuple[np.ndarray, np.ndarray]], title: str = "") -> Path:
    """Per-frame errors, one panel per ``label: (frames, values)`` (label is the y label, e.g. ``"ATE (m)"``)."""
    figure = Figure(figsize=(10, 2.5 * len(errors)))
    panels = np.atleast_1d(figure.subplots(len(errors), 1, sharex=True))
    for axes, (label, (frames, values)) in zip(panels, errors.items(), strict=True):
        axes.plot(frames, values, linewidth=0.8)
        axes.set(ylabel=label)
        axes.grid(alpha=0.3)
    panels[-1].set(xlabel="Frame")
    panels[0].set(title=title)
    return save_png(figure, path)


def plot_relative_errors(
    path: str | Path, errors: Mapping[str, Mapping[float, SubtrajectoryErrors]], title: str = ""
) -> Path:
    """`relative_errors_figure` as a PNG."""
    return save_png(relative_errors_figure(errors, title), path)


def relative_errors_figure(errors: Mapping[str, Mapping[float, SubtrajectoryErrors]], title: str = "") -> Figure:
    """Relative translation error (%) and heading error (deg) over sub-trajectory length: per length one box
    per method (median, 25/75 % quartiles, min/max whiskers); the legend below the panels, covering no box.

    Where some methods' errors dwarf the others' (identity, constant velocity), the top row is scaled to the others
    and a second row shows every method on a log axis.
    """
    lengths = sorted({length for by_length in errors.values() for length in by_length})
    palette = matplotlib.colormaps["tab10" if len(errors) <= 10 else "tab20"].colors  # a colour of its own each
    colours = {method: palette[k % len(palette)] for k, method in enumerate(errors)}
    rows = [list(errors)]
    largest = {
        method: max((float(np.median(e.errors["trans_perc"])) for e in by_length.values() if len(e.start)), default=0.0)
        for method, by_length in errors.items()
    }
    compared = [method for method in errors if method not in off_scale(largest)]
    if len(compared) < len(errors) and compared:
        rows = [compared, list(errors)]
    figure = Figure(figsize=(10, 4.2 * len(rows) + 0.3), layout="constrained")
    panels = np.atleast_2d(figure.subplots(len(rows), 2))
    for r, (row, methods) in enumerate(zip(panels, rows, strict=True)):
        for axes, metric in zip(row, ("trans_perc", "yaw"), strict=True):
            _boxes(axes, {method: errors[method] for method in methods}, lengths, metric, colours, log=r > 0)
        row[0].set_ylabel("Translation error (%)")
        row[1].set_ylabel("Heading error (deg)")
    if len(rows) > 1:
        panels[0, 0].set_title("Compared methods")
        panels[1, 0].set_title("All methods (log scale)")
    handles = [
        panels[0, 0].plot([], [], "s", color=colour, alpha=0.6, label=method)[0] for method, colour in colours.items()
    ]
    figure.legend(handles=handles, loc="outside lower center", ncols=min(len(errors), 6))
    figure.suptitle(title)
    return figure


def _boxes(
    axes,
    errors: Mapping[str, Mapping[float, SubtrajectoryErrors]],
    lengths: Sequence[float],
    metric: str,
    colours: Mapping[str, tuple[float, ...]],
    log: bool = False,
) -> None:
    """One box per method and length of ``metric`` on ``axes``, the methods side by side at each length; ``log``: a
    log axis, else a linear one from 0."""
    width = 0.8 / max(len(errors), 1)
    for k, (method, by_length) in enumerate(errors.items()):
        shown = [i for i, length in enumerate(lengths) if _has_errors(by_length, length)]
        values = [by_length[lengths[i]].errors[metric] for i in shown]
        if values:
            axes.boxplot(
                values,
                positions=[i - 0.4 + width * (k + 0.5) for i in shown],
                widths=width * 0.85,
                whis=(0, 100),
                showfliers=False,
                patch_artist=True,
                boxprops={"facecolor": colours[method], "alpha": 0.6},
                medianprops={"color": "k"},
            )
    axes.set_xticks(range(len(lengths)), [f"{length:g}" for length in lengths])
    axes.set(xlabel="Distance travelled (m)", xlim=(-0.6, len(lengths) - 0.4))
    if log:
        axes.set_yscale("log")
    else:
        axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3, axis="y")


def _has_errors(by_length: Mapping[float, SubtrajectoryErrors], length: float) -> bool:
    return by_length.get(length) is not None and len(by_length[length].start) > 0


def off_scale(largest: Mapping[str, float], factor: float = 5.0) -> set[str]:
    """The methods whose largest error is over ``factor`` times the median of the methods' largest errors."""
    median = float(np.median(list(largest.values()))) if largest else 0.0
    return {method for method, value in largest.items() if value > factor * max(median, 1e-12)}
