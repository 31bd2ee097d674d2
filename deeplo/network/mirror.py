"""Mirror averaging at inference: a network's prediction averaged with its prediction of the mirrored pair."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deeplo.maps.transform import mirror_frames


class MirrorAverage(nn.Module):
    """A pose network whose ``(t, q)`` is averaged with its prediction for the mirrored pair, mirrored back.

    Test-time augmentation with the same exact symmetry as ``mirror``: the result is mirror-equivariant
    by construction, and two predictions' independent errors partly cancel (one forward pass of 2B pairs).
    """

    def __init__(self, network: nn.Module) -> None:
        super().__init__()
        self.network = network

    def forward(self, frame_t: Tensor, frame_t1: Tensor) -> tuple[Tensor, Tensor]:
        both = (torch.cat([frame, mirror_frames(frame)]) for frame in (frame_t, frame_t1))
        t, q = self.network(*both)
        (t, t_mirrored), (q, q_mirrored) = t.chunk(2), q.chunk(2)
        t_mirrored = t_mirrored * t.new_tensor([1.0, -1.0, 1.0])  # M T M: y of the translation and
        q_mirrored = q_mirrored * q.new_tensor([1.0, -1.0, 1.0, -1.0])  # x and z of the quaternion (wxyz) change sign
        q_mirrored = torch.where((q * q_mirrored).sum(-1, keepdim=True) < 0, -q_mirrored, q_mirrored)
        return (t + t_mirrored) / 2, nn.functional.normalize(q + q_mirrored, dim=-1)
