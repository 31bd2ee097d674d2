"""What the map tests share: a scan's 6-channel frame at KITTI's projection."""

from __future__ import annotations

import numpy as np
import torch

from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project

KITTI = ProjectionParams()


def frame_of(points: np.ndarray) -> torch.Tensor:
    vertex, _ = project(points, KITTI)
    return torch.from_numpy(np.concatenate([vertex, compute_normals(vertex, NormalParams())]))[None]
