"""A start for a scan's refinement read from the maps alone: the alignment's turn and step (`deeplo.network.alignment`).

Where the previous motion (or the network) puts a scan metres or degrees off, beyond the refinement's reach, the
alignment reads the pair's motion without a guess: the turn about the vertical and the forward step at which the far
points of the local map, seen from each step, match the scan's ranges best (`deeplo.network.alignment.alignment`). Its
search covers forward and backward steps up to ``reach`` metres and turns up to `TURN_COLUMNS` either way; roll,
pitch and the rest are the refinement's. On real KITTI 00 pairs 1-5 m apart it reads the step to 0.15 m and the turn
to 0.1 deg. Torch is imported on the first call.
"""

from __future__ import annotations

import math

import numpy as np

FAR = 20.0  # m: the far points that vote (as the quick recipe's alignment)
TURN_COLUMNS = 60  # turns tried either way, in columns (30 deg of a 0.5 deg image): a corner taken at speed
MIN_REACH = 6.0  # m: the steps tried reach at least this far either way (12 m/s at 2 Hz)


def alignment_start(vertex_t: np.ndarray, normal_t: np.ndarray, vertex_t1: np.ndarray, reach: float) -> np.ndarray:
    """``T_t_t1`` (4, 4) float64 of the alignment of (3, H, W) maps: frame t's vertices and normals, frame t+1's
    vertices; forward steps up to ``reach`` metres either way (at least `MIN_REACH`) are tried."""
    import torch

    from deeplo.config.model import ModelConfig
    from deeplo.network.alignment import alignment

    config = ModelConfig(
        align=True, align_far=FAR, align_motion=max(MIN_REACH, math.ceil(reach)), align_columns=TURN_COLUMNS
    )
    frame_t = torch.from_numpy(np.concatenate([vertex_t, normal_t]).astype(np.float32))[None]
    frame_t1 = torch.from_numpy(np.concatenate([vertex_t1, np.zeros_like(vertex_t1)]).astype(np.float32))[None]
    _, rotation, translation = alignment(frame_t, frame_t1, config)
    motion = np.eye(4)
    motion[:3, :3], motion[:3, 3] = rotation[0].double().numpy(), translation[0].double().numpy()
    return motion
