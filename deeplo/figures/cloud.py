"""A point cloud accumulated along a trajectory (paper Fig. 1), voxel-subsampled, and a PLY writer."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np

from deeplo.geometry.se3 import transform_points


@dataclass(frozen=True)
class PointMap:
    """World points and the (fractional) store row each was seen from."""

    points: np.ndarray  # (P, 3) float64, world frame of the trajectory
    time: np.ndarray  # (P,) store row of the scan


def voxel_subsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point (the first) per ``voxel``-sized cube."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def accumulate(
    scans: Iterable[tuple[int, np.ndarray]], poses: np.ndarray, voxel: float = 0.2, max_points: int = 200_000
) -> PointMap:
    """Merge ``(row, vertex map (3, H, W))`` scans placed by sensor-frame ``poses[row]`` into a map.

    Each scan is voxel-subsampled in its world position; the merged map is again, keeping the
    earliest point of each voxel, and then thinned uniformly to at most ``max_points``.
    """
    chunks, times = [], []
    for row, vertex in scans:
        points = vertex.reshape(3, -1).T.astype(np.float64)
        points = transform_points(poses[row], points[np.abs(points).sum(axis=1) > 0])
        keep = voxel_subsample(points, voxel)
        chunks.append(points[keep])
        times.append(np.full(len(keep), row, dtype=np.float64))
    points, time = np.concatenate(chunks), np.concatenate(times)
    keep = voxel_subsample(points, voxel)
    if len(keep) > max_points:
        keep = keep[np.linspace(0, len(keep) - 1, max_points).astype(np.int64)]
    return PointMap(points[keep], time[keep])


def time_colours(time: np.ndarray, colormap: str = "viridis") -> np.ndarray:
    """(P, 3) uint8 colours of times, the first scan at one end of ``colormap``, the last at the other."""
    span = max(float(time.max() - time.min()), 1e-9)
    rgba = matplotlib.colormaps[colormap]((time - time.min()) / span)
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


def write_ply(path: str | Path, points: np.ndarray, colours: np.ndarray) -> Path:
    """Binary little-endian PLY of (P, 3) points (float32 x y z) and (P, 3) uint8 colours."""
    path = Path(path)
    vertex = np.empty(
        len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    )
    for k, name in enumerate("xyz"):
        vertex[name] = points[:, k]
    for k, name in enumerate(("red", "green", "blue")):
        vertex[name] = colours[:, k]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment deeplo point map\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with path.open("wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(vertex.tobytes())
    return path
