"""The unsupervised loss around a relative pose, over translation and rotation perturbations (paper Fig. 5).

A perturbation ``(dx, dy, dz, droll, dpitch, dyaw)`` (metres, degrees, deeplo's Euler
convention) is applied in frame t: the pose evaluated is ``P @ centre`` with
``P = pose_from_euler((dx, dy, dz), (droll, dpitch, dyaw))``, so zero perturbation is
the centre pose (``T_t_t1``: ground truth, identity or a prediction). The loss is the
unweighted sum ``L_icp + L_fov`` of `deeplo.training.losses.unsupervised_terms` (the learned balance
weights only rescale the terms).

The grid is one 1-D sweep per axis (all other axes at zero), fine enough to locate the
minimum, plus 2-D slices over pairs of axes (coarser) for the picture.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from deeplo.config.choices import AXES, DEFAULT_RANGE, DEFAULT_SLICES, DEFAULT_STEP
from deeplo.geometry.se3 import euler_from_pose, pose_from_euler
from deeplo.maps.projection import ProjectionParams
from deeplo.training.losses import unsupervised_terms


@dataclass(frozen=True)
class Landscape:
    """Loss values at perturbations; ``kind`` tells which sweep or slice each row belongs to."""

    perturbation: np.ndarray  # (M, 6): dx, dy, dz (m), droll, dpitch, dyaw (deg)
    kind: np.ndarray  # (M,) str: an axis name ("dx") for a sweep, "dx:dy" for a slice
    icp: np.ndarray  # (M,) L_icp (m)
    fov: np.ndarray  # (M,) L_fov (share)

    @property
    def loss(self) -> np.ndarray:
        return self.icp + self.fov

    def sweep(self, axis: str) -> tuple[np.ndarray, np.ndarray]:
        """``(offsets, loss)`` of the 1-D sweep along ``axis``."""
        rows = self.kind == axis
        return self.perturbation[rows, AXES.index(axis)], self.loss[rows]

    def minima(self) -> dict[str, float]:
        """Perturbation (m or deg) of the smallest loss of each axis's sweep."""
        minima = {}
        for axis in AXES:
            offsets, loss = self.sweep(axis)
            if len(offsets):
                minima[axis] = float(offsets[np.argmin(loss)])
        return minima

    def slice(self, axes: tuple[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(a offsets, b offsets, loss (len b, len a))`` of the 2-D slice over ``axes``."""
        rows = self.kind == ":".join(axes)
        a, b = (self.perturbation[rows, AXES.index(axis)] for axis in axes)
        ua, ub = np.unique(a), np.unique(b)
        grid = np.full((len(ub), len(ua)), np.nan)
        grid[np.searchsorted(ub, b), np.searchsorted(ua, a)] = self.loss[rows]
        return ua, ub, grid

    def write_csv(self, path: str | Path) -> Path:
        """One row per perturbation: dx, dy, dz, droll, dpitch, dyaw, loss, icp, fov, kind."""
        path = Path(path)
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow([*AXES, "loss", "icp", "fov", "kind"])
            for p, loss, icp, fov, kind in zip(
                self.perturbation, self.loss, self.icp, self.fov, self.kind, strict=True
            ):
                writer.writerow([*(f"{x:.6g}" for x in p), f"{loss:.9g}", f"{icp:.9g}", f"{fov:.9g}", kind])
        return path


def axis_values(extent: float, step: float) -> np.ndarray:
    """Symmetric offsets ``-extent..extent`` every ``step``, including 0."""
    half = int(round(extent / step))
    return np.arange(-half, half + 1) * step


def perturbation_grid(
    ranges: Sequence[float] = DEFAULT_RANGE,
    steps: Sequence[float] = DEFAULT_STEP,
    slices: Sequence[tuple[str, str]] = DEFAULT_SLICES,
    slice_points: int = 41,
) -> tuple[np.ndarray, np.ndarray]:
    """``(perturbations (M, 6), kinds (M,))``: a sweep per axis, then ``slice_points``^2 per slice."""
    blocks, kinds = [], []
    for k, axis in enumerate(AXES):
        values = axis_values(ranges[k], steps[k])
        block = np.zeros((len(values), 6))
        block[:, k] = values
        blocks.append(block)
        kinds += [axis] * len(values)
    for a, b in slices:
        ia, ib = AXES.index(a), AXES.index(b)
        va, vb = (np.linspace(-ranges[i], ranges[i], slice_points) for i in (ia, ib))
        ga, gb = np.meshgrid(va, vb)
        block = np.zeros((ga.size, 6))
        block[:, ia], block[:, ib] = ga.ravel(), gb.ravel()
        blocks.append(block)
        kinds += [f"{a}:{b}"] * ga.size
    return np.concatenate(blocks), np.asarray(kinds)


def perturbed_poses(centre: np.ndarray, perturbation: np.ndarray) -> np.ndarray:
    """Poses (M, 4, 4) ``P @ centre`` for perturbations (M, 6) in metres and degrees."""
    return pose_from_euler(perturbation[:, :3], perturbation[:, 3:], degrees=True) @ centre


def perturbation_of(pose: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The perturbation (6,) that takes ``centre`` to ``pose`` (inverse of `perturbed_poses`)."""
    offset = pose @ np.linalg.inv(centre)
    return np.concatenate([offset[:3, 3], euler_from_pose(offset, degrees=True)])


@torch.no_grad()
def loss_landscape(
    vertex_t: np.ndarray,
    normal_t: np.ndarray,
    vertex_t1: np.ndarray,
    centre: np.ndarray,
    params: ProjectionParams,
    perturbation: np.ndarray,
    kind: np.ndarray,
    batch_size: int = 64,
    max_distance: float = 1.0,
) -> Landscape:
    """Evaluate ``L_icp`` and ``L_fov`` of the pair's (3, H, W) maps at every perturbation of ``centre``."""
    maps = [torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32))[None] for m in (vertex_t, normal_t, vertex_t1)]
    poses = torch.from_numpy(perturbed_poses(centre, perturbation).astype(np.float32))
    icp, fov = [], []
    for start in range(0, len(poses), batch_size):
        batch = poses[start : start + batch_size]
        expanded = [m.expand(len(batch), -1, -1, -1) for m in maps]
        terms = unsupervised_terms(*expanded, batch, params, max_distance=max_distance)
        icp.append(terms["icp"].numpy())
        fov.append(terms["fov"].numpy())
    return Landscape(perturbation, kind, np.concatenate(icp).astype(np.float64), np.concatenate(fov).astype(np.float64))
