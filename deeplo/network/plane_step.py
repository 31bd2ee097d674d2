"""The plane step (``plane_step``): the translation the alignment leaves, read by a point-to-plane least-squares step
whose pixels a small network weighs.

After the alignment (`deeplo.network.alignment`) the two frames differ by a few millimetres of translation, which its
match of far ranges reads no finer. Pixel by pixel, where both frames hold a point on the same surface, that rest moves
frame t+1's point off frame t's tangent plane by ``n . delta`` (projective association: the same pixel; the two points
need not be the same point of the surface, only of its plane). So ``delta`` solves the weighted least squares
``min sum_p w_p (n_p . delta + r_p)^2``, ``r_p = n_p . (v_t1 - v_t)``. Which pixels to trust is what a hand-made
gate reads badly: a depth edge, a pole, a pixel whose two points lie on different surfaces. `WeightNet` reads it from
the residuals and normals around each pixel; trained through the solve, supervised or by the ICP loss.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deeplo.network.layers import AzimuthConv

RESIDUAL_GATE = 0.5  # metres: pixels whose points lie farther off the plane take no part (the normals' range gate)
RESIDUAL_SCALE = 0.05  # metres per WeightNet input unit of the residuals
KERNEL = 0.03  # metres: the Cauchy kernel's scale, by which every pixel's weight is multiplied (the robust start)
DAMPING = 1.0  # added to the normal equations' diagonal: a direction no plane sees stays where the alignment put it
INPUTS = (
    13  # WeightNet's channels: the residual and its size, the change's size, both normals (3 + 3), their agreement,
)
# range, both validities


class WeightNet(nn.Module):
    """(B, `INPUTS`, H, W) pixel residuals (`residual_inputs`) -> (B, H, W) each pixel's weight in the step, in (0, 1):
    three convolutions at full resolution, wrapping in azimuth."""

    def __init__(self, width: int, wrap: bool = True) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            AzimuthConv(INPUTS, width, 3, wrap=wrap),
            nn.ReLU(inplace=True),
            AzimuthConv(width, width, 3, wrap=wrap),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, 1, 1),
        )

    def forward(self, inputs: Tensor) -> Tensor:
        return torch.sigmoid(self.layers(inputs))[:, 0]


class Residuals:
    """What the step reads of a pair: (B, 3, H, W) frame t's normals, (B, H, W) the point-to-plane residuals and
    where they count (both points and both normals present, within `RESIDUAL_GATE`), and WeightNet's inputs."""

    def __init__(self, frame_t: Tensor, frame_t1: Tensor, range_scale: float) -> None:
        change = frame_t1[:, :3] - frame_t[:, :3]
        self.normals, normals_t1 = frame_t[:, 3:], frame_t1[:, 3:]
        present_t, present_t1 = frame_t[:, :3].abs().sum(1) > 0, frame_t1[:, :3].abs().sum(1) > 0
        residual = (self.normals * change).sum(1)
        self.usable = (
            present_t
            & present_t1
            & (self.normals.square().sum(1) > 0.25)
            & (normals_t1.square().sum(1) > 0.25)
            & (residual.abs() < RESIDUAL_GATE)
        )
        mask = self.usable.to(frame_t.dtype)
        self.residual = residual * mask
        self.inputs = torch.cat(
            [
                (self.residual / RESIDUAL_SCALE)[:, None],
                (self.residual.abs() / RESIDUAL_SCALE)[:, None],
                (change.norm(dim=1) * mask / RESIDUAL_SCALE).clamp(max=RESIDUAL_GATE / RESIDUAL_SCALE)[:, None],
                self.normals * mask[:, None],
                normals_t1 * mask[:, None],
                ((self.normals * normals_t1).sum(1) * mask)[:, None],
                (frame_t[:, :3].norm(dim=1) / range_scale)[:, None],
                present_t[:, None].to(frame_t.dtype),
                present_t1[:, None].to(frame_t.dtype),
            ],
            dim=1,
        )

    def step(self, weights: Tensor) -> Tensor:
        """(B, 3) the translation ``delta`` that the pixels, weighted by ``weights`` (B, H, W), read: frame t+1's points
        are ``delta`` nearer frame t's than given."""
        w = (weights * self.usable / (1 + (self.residual / KERNEL).square())).flatten(1)
        normals, residual = self.normals.flatten(2), self.residual.flatten(1)
        system = torch.einsum("bin,bjn,bn->bij", normals, normals, w)
        system = system + DAMPING * torch.eye(3, dtype=system.dtype, device=system.device)
        gradient = torch.einsum("bin,bn->bi", normals, w * residual)
        return -torch.linalg.solve(system, gradient)
