"""PNG plots (matplotlib, Agg canvas; no pyplot state): trajectories, error vs length, per-frame errors,
and the tutorial's relative errors over distance as box plots (the paper's Fig. 7)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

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


def trajectories_figure(ground_truth: np.ndarray, predictions: Mapping[str, np.ndarray], plane: str = "xz",
                        title: str = "") -> Figure:
    """Top view of the ground truth and predicted poses (N, 4, 4) on ``plane``; the ground truth black, the legend beside
    the axes, covering no path.

    ``"xz"`` for KITTI camera-frame poses, ``"xy"`` for sensor (Velodyne / RobotCar) frames.
    """
    if len(plane) != 2 or not set(plane) <= set(_AXES):
        raise ValueError(f"plane must be two of x, y, z (e.g. 'xz'), got {plane!r}")
    horizontal, vertical = _AXES[plane[0]], _AXES[plane[1]]
    figure = Figure(figsize=(9, 7), layout="constrained")
    axes = figure.add_subplot()
    axes.plot(ground_truth[:, horizontal, 3], ground_truth[:, vertical, 3], "k", label="Ground truth", linewidth=1.6)
    for label, poses in predictions.items():  # ten methods, ten colours
        axes.plot(poses[:, horizontal, 3], poses[:, vertical, 3], label=label, linewidth=1.2)
    axes.plot(ground_truth[0, horizontal, 3], ground_truth[0, vertical, 3], "ks", label="Start")
    axes.set(xlabel=f"{plane[0]} (m)", ylabel=f"{plane[1]} (m)", title=title, aspect="equal")
    axes.grid(alpha=0.3)
    figure.legend(*axes.get_legend_handles_labels(), loc="outside right upper")
    return figure


def plot_errors_vs_length(path: str | Path, segments: Mapping[str, SegmentErrors], title: str = "") -> Path:
    """Translation (%) and rotation (deg/100 m) error against segment length, one line per method."""
    figure = Figure(figsize=(10, 4))
    translation_axes, rotation_axes = figure.subplots(1, 2)
    for label, errors in segments.items():
        by_length = errors.by_length()
        lengths = list(by_length)
        translation_axes.plot(lengths, [part.t_rel for part in by_length.values()], "s-", label=label)
        rotation_axes.plot(lengths, [part.r_rel for part in by_length.values()], "s-", label=label)
    translation_axes.set(xlabel="Path length (m)", ylabel="Translation error (%)")
    rotation_axes.set(xlabel="Path length (m)", ylabel="Rotation error (deg/100 m)")
    for axes in (translation_axes, rotation_axes):
        axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3)
        axes.legend()
    figure.suptitle(title)
    return save_png(figure, path)


def plot_frame_errors(
    path: str | Path, errors: Mapping[str, tuple[np.ndarray, np.ndarray]], title: str = ""
) -> Path:
    """Per-frame errors, one panel per ``label: (frames, values)`` (label is the y label, e.g. ``"ATE (m)"``)."""
    figure = Figure(figsize=(10, 2.5 * len(errors)))
    panels = np.atleast_1d(figure.subplots(len(errors), 1, sharex=True))
    for axes, (label, (frames, values)) in zip(panels, errors.items()):
        axes.plot(frames, values, linewidth=0.8)
        axes.set(ylabel=label)
        axes.grid(alpha=0.3)
    panels[-1].set(xlabel="Frame")
    panels[0].set(title=title)
    return save_png(figure, path)


def plot_relative_errors(path: str | Path, errors: Mapping[str, Mapping[float, SubtrajectoryErrors]], title: str = "") -> Path:
    """`relative_errors_figure` as a PNG."""
    return save_png(relative_errors_figure(errors, title), path)


def relative_errors_figure(errors: Mapping[str, Mapping[float, SubtrajectoryErrors]], title: str = "") -> Figure:
    """Relative translation error (%) and heading error (deg) over sub-trajectory length: per length one box
    per method (median, 25/75 % quartiles, min/max whiskers); the legend below the panels, covering no box."""
    lengths = sorted({length for by_length in errors.values() for length in by_length})
    figure = Figure(figsize=(10, 4.5), layout="constrained")
    panels = figure.subplots(1, 2)
    width = 0.8 / max(len(errors), 1)
    for k, (method, by_length) in enumerate(errors.items()):
        color = f"C{k}"
        shown = [i for i, length in enumerate(lengths) if by_length.get(length) is not None and len(by_length[length].start)]
        positions = [i - 0.4 + width * (k + 0.5) for i in shown]
        for axes, metric in zip(panels, ("trans_perc", "yaw")):
            values = [by_length[lengths[i]].errors[metric] for i in shown]
            if values:
                axes.boxplot(values, positions=positions, widths=width * 0.85, whis=(0, 100), showfliers=False,
                             patch_artist=True, boxprops={"facecolor": color, "alpha": 0.6}, medianprops={"color": "k"})
        panels[0].plot([], [], "s", color=color, alpha=0.6, label=method)
    for axes, label in zip(panels, ("Translation error (%)", "Heading error (deg)")):
        axes.set_xticks(range(len(lengths)), [f"{length:g}" for length in lengths])
        axes.set(xlabel="Distance travelled (m)", ylabel=label, xlim=(-0.6, len(lengths) - 0.4))
        axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3, axis="y")
    figure.legend(*panels[0].get_legend_handles_labels(), loc="outside lower center", ncols=min(len(errors), 6))
    figure.suptitle(title)
    return figure
