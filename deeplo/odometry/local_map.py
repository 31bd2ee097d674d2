"""A local map of the last few scans, rendered as one vertex and normal map: frame-to-model registration.

Registered to the previous scan alone, each pose inherits the error of the one before it.
Registered to a map of several past scans, each placed by its own pose, an error in one pose
is partly corrected by the next registration (KISS-ICP's local map; KinectFusion's model).
DeepLO's association is projective into a vertex and normal map (eq. 1), so the map is
kept as the scans' valid vertices with their poses and rendered from the pose a scan is
registered at: every stored point moved into that frame and projected, the nearest point
winning a pixel, the normals estimated on the rendered vertex map (`deeplo.maps.normals`, in one thread).
A single scan rendered from its own pose gives its own maps back.
"""

from __future__ import annotations

from collections import deque

import numba
import numpy as np

from deeplo.geometry.se3 import invert
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project


class LocalMap:
    """The valid vertices of the last ``frames`` scans and their poses (``T_world_sensor``)."""

    def __init__(self, frames: int, projection: ProjectionParams, normals: NormalParams) -> None:
        if frames < 1:
            raise ValueError(f"a local map holds at least one scan, got {frames}")
        self.projection, self.normals = projection, normals
        self._scans: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=frames)

    def __len__(self) -> int:
        return len(self._scans)

    def add(self, vertex: np.ndarray, pose: np.ndarray) -> None:
        """Keep the points of a (3, H, W) vertex map taken at ``pose``; the oldest scan leaves a full map."""
        points = vertex.reshape(3, -1)
        self._scans.append((points[:, np.abs(points).sum(0) > 0].T.astype(np.float64), np.array(pose, np.float64)))

    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(3, H, W) float32 vertex and normal maps of the stored scans seen from ``pose`` (``T_world_sensor``)."""
        if not self._scans:
            raise ValueError("the local map is empty: add a scan first")
        view = invert(np.asarray(pose, np.float64))
        moved = np.empty((sum(len(points) for points, _ in self._scans), 3), np.float32)
        begin = 0
        for points, at in self._scans:
            _move(points, view @ at, moved[begin : begin + len(points)])
            begin += len(points)
        vertex, _ = project(moved, self.projection)
        return vertex, compute_normals(vertex, self.normals, self.projection.wraps)


@numba.njit(cache=True, nogil=True)
def _move(points, transform, out):  # pragma: no cover - compiled
    """``out = points @ R.T + t`` of (N, 3) float64 points, written as float32."""
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for a in range(3):
            out[i, a] = transform[a, 0] * x + transform[a, 1] * y + transform[a, 2] * z + transform[a, 3]
