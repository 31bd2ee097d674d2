"""The plane step (``plane_step``): the turn and translation the alignment leaves, read by a point-to-plane
least-squares step whose pixels a small network weighs.

After the alignment (`deeplo.network.alignment`) the frames differ by millimetres of translation and thousandths of a
degree of turn, finer than its match of far ranges reads. Each point of frame t+1, seen from frame t, is found in
frame t's image (projective association, `reprojected`; the two points need not be the same, only of the same
plane), and that rest moves it off frame t's tangent plane there. So it solves the weighted least squares
``min sum_p w_p (n_p . (a z x v_t1 + delta) + r_p)^2``, ``r_p = n_p . (v_t1 - v_t)``, for a turn ``a`` about the
vertical and a translation ``delta``; the roll and pitch stay the ground's, which reads them better. A Cauchy kernel
starts it robust; which pixels to trust beyond that (a depth edge, a pole, two points on different surfaces) `WeightNet`
reads from the residuals and normals around each pixel, trained through the solve, supervised or by the ICP loss.
The model takes `ITERATIONS` such steps.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from deeplo.network.alignment import bearing_column, range_image, validity
from deeplo.network.layers import AzimuthConv

RESIDUAL_GATE = 0.5  # metres: pixels whose points lie farther off the plane take no part (the normals' range gate)
RESIDUAL_SCALE = 0.05  # metres per WeightNet input unit of the residuals
KERNEL = 0.03  # metres: the Cauchy kernel's scale, by which every pixel's weight is multiplied (the robust start)
DAMPING = 1.0  # added to the normal equations' diagonal: a direction no plane sees stays where the alignment put it
INPUTS = 13  # WeightNet's channels (`Residuals.inputs`)
ITERATIONS = 2  # steps, each from the last one's pose: the second reads with the kernel at the smaller residuals


class WeightNet(nn.Module):
    """(B, `INPUTS`, H, W) a pair's pixel residuals (`Residuals.inputs`) -> (B, H, W) each pixel's weight in the step,
    in (0, 1): three convolutions at full resolution, wrapping in azimuth."""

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
    """What the step reads of a pair, in frame t+1's pixels: each point of frame t+1 (turned by the alignment) seen
    from frame t (``translation`` (B, 3) the alignment's, frame t+1's sensor in frame t) and projected into frame t's
    image (`reprojected`); frame t's point and normal there; the point-to-plane residuals and where they count (both
    points and both normals present, within `RESIDUAL_GATE`); and WeightNet's inputs: the residual and its size, the
    change's size, both normals, their agreement, the range and both validities."""

    def __init__(self, frame_t: Tensor, frame_t1: Tensor, translation: Tensor, range_scale: float) -> None:
        self.points_t1, normals_t1 = frame_t1[:, :3], frame_t1[:, 3:]
        seen = self.points_t1 + translation[..., None, None]
        pixel, inside = reprojected(seen, frame_t)
        found = frame_t.flatten(2).gather(2, pixel.flatten(1)[:, None].expand(-1, 6, -1)).view(frame_t1.shape)
        self.normals, change = found[:, 3:], seen - found[:, :3]
        present_t, present_t1 = inside & (validity(found)[:, 0] > 0), validity(frame_t1)[:, 0] > 0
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
                (range_image(frame_t1) / range_scale)[:, None],
                present_t[:, None].to(frame_t.dtype),
                present_t1[:, None].to(frame_t.dtype),
            ],
            dim=1,
        )

    def step(self, weights: Tensor) -> tuple[Tensor, Tensor]:
        """(B,) the turn (rad, about z) and (B, 3) the translation that the pixels, weighted by ``weights`` (B, H, W),
        read: frame t+1's points, turned by it about the vertical and moved by it, lie on frame t's planes."""
        w = (weights * self.usable / (1 + (self.residual / KERNEL).square())).flatten(1)
        normals, points = self.normals.flatten(2), self.points_t1.flatten(2)
        lever = points[:, 0] * normals[:, 1] - points[:, 1] * normals[:, 0]  # d(n . R_z(a) p) / da at a = 0
        jacobian = torch.cat([lever[:, None], normals], dim=1)  # (B, 4, H W): turn, then translation
        system = torch.einsum("bin,bjn,bn->bij", jacobian, jacobian, w)
        system = system + DAMPING * torch.eye(4, dtype=system.dtype, device=system.device)
        solution = -torch.linalg.solve(system, torch.einsum("bin,bn->bi", jacobian, w * self.residual.flatten(1)))
        return solution[:, 0], solution[:, 1:]


def reprojected(points: Tensor, frame: Tensor) -> tuple[Tensor, Tensor]:
    """(B, H, W) the flat pixel of ``frame``'s (B, 6, H, W) image that each of (B, 3, H, W) ``points`` (in its
    coordinates) falls in, and whether it falls inside. Columns by azimuth (a full turn, column 0 at 180 deg); rows
    by elevation, the image's rows' elevations read off its own points: a line through them, as the projection is
    linear in elevation (`deeplo.maps.projection`)."""
    height, width = frame.shape[-2:]
    present = validity(frame)[:, 0]
    rows = (torch.arange(height, dtype=frame.dtype, device=frame.device)[:, None] + 0.5).expand(height, width)
    elevations = elevation(frame)
    count = present.sum((1, 2)).clamp_min(1)
    row_mean = (present * rows).sum((1, 2)) / count
    elevation_mean = (present * elevations).sum((1, 2)) / count
    spread = present * (rows - row_mean[:, None, None])
    slope = (spread * elevations).sum((1, 2)) / spread.square().sum((1, 2)).clamp_min(1e-12)
    row = (elevation(points) - elevation_mean[:, None, None]) / slope[:, None, None] + row_mean[:, None, None] - 0.5
    inside = (row > -0.5) & (row < height - 0.5)  # false where the fit had no slope (NaN)
    row = torch.where(inside, row, 0.0).round().long()
    column = bearing_column(points[:, 1], points[:, 0], width).round().long() % width
    return row * width + column, inside


def elevation(points: Tensor) -> Tensor:
    """(B, H, W) the elevation (rad) of (B, 3+, H, W) points."""
    return torch.atan2(points[:, 2], points[:, :2].square().sum(1).sqrt())
