"""What the network tests share: random frame pairs and the normalisation layers of a network."""

from __future__ import annotations

import torch


def frames(batch: int = 2, height: int = 13, width: int = 180, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(2):
        vertex = torch.randn(batch, 3, height, width, generator=g) * 10
        normal = torch.nn.functional.normalize(torch.randn(batch, 3, height, width, generator=g), dim=1)
        empty = torch.rand(batch, 1, height, width, generator=g) < 0.2
        out.append(torch.cat([vertex, normal], dim=1).masked_fill(empty, 0.0))
    return out[0], out[1]


def norm_kinds(net: torch.nn.Module) -> set[type]:
    return {type(m) for m in net.modules() if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.GroupNorm))}
