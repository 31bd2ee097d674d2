"""One point cloud to the network's input: a vertex map (eq. 1) and its normal map, no store needed."""

from __future__ import annotations

import numpy as np

from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, ProjectionStats, project


def scan_maps(
    points: np.ndarray, projection: ProjectionParams = ProjectionParams(), normals: NormalParams = NormalParams()
) -> tuple[np.ndarray, np.ndarray]:
    """(3, H, W) float32 vertex and normal maps of an (N, 3+) point cloud (KITTI's parameters by default)."""
    vertex, normal, _ = scan_maps_with_stats(points, projection, normals)
    return vertex, normal


def scan_maps_with_stats(
    points: np.ndarray,
    projection: ProjectionParams,
    normals: NormalParams,
    limit: float = np.inf,
    out: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, ProjectionStats]:
    """`scan_maps` and what the projection did with the points (how many fell outside the image); points with a
    coordinate beyond +-``limit`` are left out (`project`). ``out``: the (vertex, normal) arrays to fill."""
    vertex, normal = out or (None, None)
    vertex, stats = project(points, projection, out=vertex, limit=limit)
    normal = compute_normals(vertex, normals, wraps=projection.wraps, out=normal)
    return vertex, normal, stats
