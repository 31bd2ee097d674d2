"""Exact transformations of batched (B, 6, H, W) vertex + normal maps: mirrored, scaled, columns rolled, rotated."""

from __future__ import annotations

import torch
from torch import Tensor


def mirror_frames(frames: Tensor) -> Tensor:
    """(B, 6, H, W) maps mirrored left-right: columns reversed, y of vertices and normals negated."""
    sign = torch.tensor([1.0, -1.0, 1.0, 1.0, -1.0, 1.0], dtype=frames.dtype, device=frames.device)
    return frames.flip(-1) * sign[:, None, None]


def scale_frames(frames: Tensor, factor: Tensor) -> Tensor:
    """(B, 6, H, W) maps of the scene scaled by ``factor`` (B,) about the sensor: vertices scaled, normals kept."""
    return torch.cat([frames[:, :3] * factor.to(frames.dtype)[:, None, None, None], frames[:, 3:]], dim=1)


def roll_columns(frames: Tensor, shift: Tensor) -> Tensor:
    """(B, C, H, W) images with sample b's columns rolled by ``shift[b]`` (column c -> c + shift)."""
    width = frames.shape[-1]
    source = torch.remainder(torch.arange(width, device=frames.device)[None] - shift[:, None], width)
    return torch.gather(frames, -1, source[:, None, None, :].expand_as(frames))


def rotate_frames(frames: Tensor, rotation: Tensor) -> Tensor:
    """(B, 6, H, W) maps with vertices and normals rotated by (B, 3, 3) ``rotation`` (empty pixels stay 0)."""
    b, c, h, w = frames.shape
    vectors = frames.reshape(b, 2, 3, h * w)
    return torch.einsum("bij,bkjn->bkin", rotation.to(frames.dtype), vectors).reshape(b, c, h, w)
