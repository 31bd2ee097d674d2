"""Exact geometric augmentation of frame-pair batches: the maps change, the geometry stays true.

Each transformation maps a real pair to another real pair with its exact ground truth
(``T = T_t_t1``; frames are (B, 6, H, W) vertex + normal maps, see `deeplo.training.data`):

- ``reverse``: the pair ``(t+1, t)``, with ``inv(T)``;
- ``mirror``: left-right mirroring ``y -> -y`` of both frames. Column ``c`` of an image
  centred on straight ahead is column ``W-1-c`` of the mirrored one; ``M T M`` with
  ``M = diag(1, -1, 1)``;
- ``yaw``: both frames turned about the vertical axis by a whole number of pixels,
  ``k * res_h`` degrees: the columns roll by ``k`` (360 deg images only) and every vertex and
  normal turns with them; ``S T S^-1``;
- ``turn``: frame t+1 alone turned so; ``T S^-1``;
- ``scale``: the whole scene scaled by ``s`` about the sensor: every point keeps its pixel, vertices
  scale by ``s``, normals stay; the translation scales by ``s``, the rotation stays.

A sensor that drives forward then also "drives" backwards, sideways and mirrored, so the
network cannot read the motion off the look of a scene: it has to compare the two frames.
Pairs without ground truth (NaN poses) stay NaN. Each sample draws its own transformation.
At inference `deeplo.network.mirror.MirrorAverage` averages a network's prediction with the mirrored pair's.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from deeplo.config.training import Augmentation
from deeplo.geometry.rotations import invert_poses, yaw_matrix
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.transform import mirror_frames, roll_columns, rotate_frames, scale_frames


def augment(
    batch: dict[str, Tensor], params: ProjectionParams, augmentation: Augmentation, generator: torch.Generator
) -> dict[str, Tensor]:
    """A new batch with ``frame_t``, ``frame_t1`` and ``pose`` transformed per sample; other keys as they were."""
    frame_t, frame_t1, pose = batch["frame_t"], batch["frame_t1"], batch["pose"]
    n = len(pose)

    def draw() -> Tensor:
        return (torch.rand(n, generator=generator) < 0.5).to(pose.device)

    if augmentation.reverse:
        swap = draw()
        frame_t, frame_t1 = (
            torch.where(swap[:, None, None, None], a, b) for a, b in ((frame_t1, frame_t), (frame_t, frame_t1))
        )
        pose = torch.where(swap[:, None, None], invert_poses(pose), pose)
    if augmentation.mirror:
        flip = draw()
        frame_t, frame_t1 = (torch.where(flip[:, None, None, None], mirror_frames(f), f) for f in (frame_t, frame_t1))
        m = torch.diag(torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=pose.dtype, device=pose.device))
        pose = torch.where(flip[:, None, None], m @ pose @ m, pose)
    if augmentation.yaw_deg > 0 and params.wraps:
        shift, turn = column_turns(augmentation.yaw_deg, params, n, generator, pose)
        frame_t, frame_t1 = (rotate_frames(roll_columns(f, shift), turn[:, :3, :3]) for f in (frame_t, frame_t1))
        pose = turn @ pose @ turn.transpose(1, 2)
    if augmentation.turn_deg > 0 and params.wraps:
        shift, turn = column_turns(augmentation.turn_deg, params, n, generator, pose)
        frame_t1 = rotate_frames(roll_columns(frame_t1, shift), turn[:, :3, :3])
        pose = pose @ turn.transpose(1, 2)
    if augmentation.scale > 0:
        reach = math.log1p(augmentation.scale)
        factor = torch.where(
            draw(), torch.empty(n).uniform_(-reach, reach, generator=generator).exp().to(pose.device), 1.0
        )
        frame_t, frame_t1 = (scale_frames(f, factor) for f in (frame_t, frame_t1))
        pose = pose.clone()
        pose[:, :3, 3] *= factor[:, None].to(pose.dtype)
    return {**batch, "frame_t": frame_t, "frame_t1": frame_t1, "pose": pose}


def column_turns(
    limit_deg: float, params: ProjectionParams, n: int, generator: torch.Generator, like: Tensor
) -> tuple[Tensor, Tensor]:
    """``n`` column shifts uniform in +-``limit_deg`` (whole pixels) and their (n, 4, 4) turns about z, as ``like``."""
    limit = int(limit_deg / params.res_h)
    shift = torch.randint(-limit, limit + 1, (n,), generator=generator).to(like.device)
    return shift, yaw_matrix(-shift.to(like.dtype) * math.radians(params.res_h))  # +k columns = -k pixels of azimuth
