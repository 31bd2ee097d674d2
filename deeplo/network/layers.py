"""Layers the networks share: the azimuth-wrapping convolution."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class AzimuthConv(nn.Conv2d):
    """Conv2d whose padding wraps around in W (azimuth) and is zero in H (elevation)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, wrap: bool = True) -> None:
        pad = kernel // 2
        super().__init__(c_in, c_out, kernel, stride, padding=(pad, 0 if wrap else pad), bias=False)
        self.wrap_pad = pad if wrap else 0

    def forward(self, x: Tensor) -> Tensor:
        if self.wrap_pad:
            x = F.pad(x, (self.wrap_pad, self.wrap_pad, 0, 0), mode="circular")
        return super().forward(x)
