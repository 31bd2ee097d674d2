"""The paper's figures as PNG (matplotlib, Agg, no pyplot state): input maps (Fig. 2),
loss landscape (Fig. 5) and the accumulated point map, top view (Fig. 1)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from deeplo.config.choices import AXES
from deeplo.evaluate.plots import save_png
from deeplo.figures.cloud import PointMap
from deeplo.figures.landscape import Landscape

_MARK_COLOURS = ("tab:red", "tab:orange", "tab:pink", "tab:brown")
_MARK_STYLES = ("--", "-.", ":", (0, (5, 1)))
_UNITS = {"dx": "m", "dy": "m", "dz": "m", "droll": "deg", "dpitch": "deg", "dyaw": "deg"}


def normal_rgb(normal: np.ndarray) -> np.ndarray:
    """(3, H, W) unit normals as an (H, W, 3) image in [0, 1]: ``(n + 1) / 2``, empty pixels black."""
    valid = np.abs(normal).sum(axis=0) > 0
    return np.where(valid[..., None], (np.moveaxis(normal, 0, -1) + 1.0) / 2.0, 0.0).clip(0.0, 1.0)


def plot_maps(path: str | Path, vertex: np.ndarray, normal: np.ndarray, title: str = "") -> Path:
    """The vertex map coloured by range (empty pixels white) above the normal map as RGB."""
    distance = np.linalg.norm(vertex, axis=0)
    figure = Figure(figsize=(14, 5), layout="constrained")
    range_axes, normal_axes = figure.subplots(2, 1)
    image = range_axes.imshow(
        np.where(distance > 0, distance, np.nan), cmap="turbo", interpolation="nearest", aspect="auto"
    )
    range_axes.set(title="Vertex map (range)", ylabel="Row")
    normal_axes.imshow(normal_rgb(normal), interpolation="nearest", aspect="auto")
    normal_axes.set(title="Normal map ((n + 1) / 2 as RGB)", xlabel="Column (azimuth)", ylabel="Row")
    figure.colorbar(image, ax=[range_axes, normal_axes], orientation="horizontal", label="Range (m)", shrink=0.4)
    figure.suptitle(title)
    return save_png(figure, path)


def plot_landscape(
    path: str | Path,
    landscape: Landscape,
    slices: Sequence[tuple[str, str]] = (),
    marks: Mapping[str, np.ndarray] | None = None,
    title: str = "",
) -> Path:
    """Loss of each axis's sweep (two rows of three) and the 2-D ``slices`` as heat maps.

    ``marks``: named perturbations (6,) to draw on every panel (e.g. the ground truth relative
    to a predicted centre); zero perturbation is the centre.
    """
    marks = marks or {}
    rows = 2 + (1 if slices else 0)
    figure = Figure(figsize=(13, 3.4 * rows + 0.4), layout="constrained")
    grid = figure.add_gridspec(rows, 6)
    sweeps = [figure.add_subplot(grid[k // 3, 2 * (k % 3) : 2 * (k % 3) + 2]) for k in range(len(AXES))]
    for k, axes in enumerate(sweeps):
        _plot_sweep(axes, landscape, k, marks)
    figure.legend(*sweeps[-1].get_legend_handles_labels(), loc="outside lower center", ncols=2 + len(marks))
    for k, pair in enumerate(slices):
        _plot_slice(figure, figure.add_subplot(grid[2, 3 * k : 3 * k + 3]), landscape, pair, marks)
    figure.suptitle(title)
    return save_png(figure, path)


def _plot_sweep(axes: Axes, landscape: Landscape, k: int, marks: Mapping[str, np.ndarray]) -> None:
    """The loss along axis ``AXES[k]``, its minimum circled, each mark's offset on that axis a vertical line."""
    axis = AXES[k]
    offsets, loss = landscape.sweep(axis)
    axes.plot(offsets, loss, color="tab:blue", linewidth=1.2, label="L_icp + L_fov")
    lowest = np.argmin(loss)
    axes.plot(
        offsets[lowest],
        loss[lowest],
        "o",
        markersize=9,
        markerfacecolor="none",
        markeredgecolor="k",
        markeredgewidth=1.5,
        label="minimum",
        zorder=3,
    )
    for (label, mark), colour, style in zip(marks.items(), _MARK_COLOURS, _MARK_STYLES, strict=False):
        axes.axvline(mark[k], linestyle=style, linewidth=1.4, label=label, color=colour)
    axes.set(xlabel=f"{axis} ({_UNITS[axis]})", ylabel="L_icp + L_fov")
    axes.grid(alpha=0.3)


def _plot_slice(
    figure: Figure, axes: Axes, landscape: Landscape, pair: tuple[str, str], marks: Mapping[str, np.ndarray]
) -> None:
    """The loss over the 2-D slice ``pair`` as a heat map with its colour bar, its minimum circled, each mark a
    cross."""
    a, b, loss = landscape.slice(pair)
    image = axes.pcolormesh(a, b, loss, cmap="viridis", shading="nearest")
    figure.colorbar(image, ax=axes, label="L_icp + L_fov")
    row, column = np.unravel_index(np.nanargmin(loss), loss.shape)
    axes.plot(a[column], b[row], "o", markersize=9, markerfacecolor="none", markeredgecolor="w", markeredgewidth=1.5)
    for (label, mark), colour in zip(marks.items(), _MARK_COLOURS, strict=False):
        axes.plot(
            mark[AXES.index(pair[0])],
            mark[AXES.index(pair[1])],
            "+",
            color=colour,
            markersize=12,
            markeredgewidth=2,
            label=label,
        )
    axes.set(
        xlabel=f"{pair[0]} ({_UNITS[pair[0]]})",
        ylabel=f"{pair[1]} ({_UNITS[pair[1]]})",
        xlim=_cell_edges(a),
        ylim=_cell_edges(b),
    )


def _cell_edges(centres: np.ndarray) -> tuple[float, float]:
    """The outer edges of a regular grid of cell ``centres`` (2 or more)."""
    half = 0.5 * (centres[1] - centres[0]) if len(centres) > 1 else 0.5
    return float(centres[0] - half), float(centres[-1] + half)


def plot_point_map(
    path: str | Path,
    point_map: PointMap,
    colours: np.ndarray,
    positions: np.ndarray,
    title: str = "",
    colormap: str = "viridis",
) -> Path:
    """Top view (x-y of the sensor frame) of the map, coloured by time (``colours`` from `time_colours` with
    ``colormap``, its colour bar below), with the trajectory ``positions`` (N, 3)."""
    figure = Figure(figsize=(9, 9.6), layout="constrained")
    axes = figure.add_subplot()
    order = np.argsort(point_map.points[:, 2])  # draw low points first, so walls and poles stay on top
    axes.scatter(point_map.points[order, 0], point_map.points[order, 1], c=colours[order] / 255.0, s=0.3, linewidths=0)
    axes.plot(positions[:, 0], positions[:, 1], "r-", linewidth=1.2, label="Trajectory")
    axes.plot(positions[0, 0], positions[0, 1], "ks", label="Start")
    axes.set(xlabel="x (m)", ylabel="y (m)", title=title, aspect="equal")
    axes.legend()
    scale = ScalarMappable(Normalize(float(point_map.time.min()), float(point_map.time.max())), colormap)
    figure.colorbar(
        scale, ax=axes, orientation="horizontal", shrink=0.6, label="Scan (store row) a point was seen from"
    )
    return save_png(figure, path)
