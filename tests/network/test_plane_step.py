"""The plane step (`deeplo.network.plane_step`): the least squares read the translation off the pixels' planes, the
gate and the weights choose the pixels, and training reaches WeightNet through the solve."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from deeplo.geometry.rotations import yaw_matrix
from deeplo.io.catalog import recipe_model_config
from deeplo.network.model import DeepLO
from deeplo.network.plane_step import RESIDUAL_GATE, Residuals, WeightNet, reprojected
from tests.helpers.network import frames

WALLS = ((0, 12.0), (0, -15.0), (1, -4.0), (1, 8.0), (2, -1.7))  # (axis, coordinate): a box room and its floor


def room(
    position: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0, height: int = 16, width: int = 96
) -> torch.Tensor:
    """(1, 6, H, W) the room seen from ``position``, turned by ``yaw`` (rad): each pixel's point where a ray through
    it (off its centre by up to 0.4 pixel, elevation +2 .. -22 deg, column 0 at 180 deg azimuth) meets the nearest
    wall, and the wall's normal, in the sensor's coordinates."""
    g = torch.Generator().manual_seed(0)
    rows, columns = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    elevation = torch.deg2rad(2.0 - (rows + 0.5 + 0.8 * (torch.rand(height, width, generator=g) - 0.5)) * 1.5)
    azimuth = math.pi - (columns + 0.5 + 0.8 * (torch.rand(height, width, generator=g) - 0.5)) * (2 * math.pi / width)
    ray = torch.stack([elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin()])
    ray = yaw_matrix(torch.tensor([yaw]))[0, :3, :3] @ ray.flatten(1)
    origin = torch.tensor(position)[:, None]
    reach = torch.stack([(c - origin[axis]) / ray[axis] for axis, c in WALLS])
    reach = torch.where(reach > 0, reach, math.inf)
    distance, wall = reach.min(0)
    normal = torch.zeros(3, distance.numel())
    for k, (axis, _) in enumerate(WALLS):
        normal[axis] += wall == k
    back = yaw_matrix(torch.tensor([-yaw]))[0, :3, :3]
    points, normals = back @ (ray * distance), back @ normal
    return torch.cat([points, normals]).view(1, 6, height, width)


def test_points_are_found_in_the_pixel_they_were_seen_in():
    frame = room()
    pixel, inside = reprojected(frame[:, :3], frame)
    assert inside.all()
    assert torch.equal(pixel.flatten(), torch.arange(frame[0, 0].numel()))


@pytest.mark.parametrize("angle", [0.0, 2e-3])
def test_the_step_reads_the_translation_and_turn_the_alignment_leaves(angle):  # here it left all of the turn
    true, rest = torch.tensor([[0.8, 0.1, 0.0]]), torch.tensor([[0.012, -0.007, 0.004]])
    frame_t, frame_t1 = room(), room(tuple(true[0].tolist()), angle)
    residuals = Residuals(frame_t, frame_t1, true - rest, range_scale=10.0)
    assert residuals.usable.float().mean() > 0.9  # a move of 0.8 m: reprojection finds the same walls
    turn, step = residuals.step(torch.ones(1, *frame_t.shape[2:]))
    torch.testing.assert_close(step, rest, atol=5e-4, rtol=0)  # the damping holds back a little
    torch.testing.assert_close(turn, torch.tensor([angle]), atol=5e-5, rtol=0)


def pushed(frame: torch.Tensor, where: torch.Tensor, metres: float) -> torch.Tensor:
    """``frame`` with its points at ``where`` (H, W) moved ``metres`` farther along their rays (the same pixel)."""
    points = frame[0, :3]
    frame = frame.clone()
    frame[0, :3] = torch.where(where, points * (1 + metres / points.norm(dim=0)), points)
    return frame


def test_the_gate_the_kernel_and_the_weights_leave_pixels_out():
    rest = torch.tensor([[0.005, 0.0, 0.0]])
    frame_t = room()
    front = (frame_t[0, 3] != 0) & (frame_t[0, 0] > 0)  # the wall ahead
    one, two = torch.zeros_like(front), torch.zeros_like(front)
    one[0, 1], two[0, 4], two[1, 3] = True, True, True
    frame_t1 = pushed(frame_t, one, 2 * RESIDUAL_GATE)  # a pixel whose point lies on another surface
    assert not Residuals(frame_t, frame_t1, -rest, 10.0).usable[0, 0, 1]
    frame_t1 = pushed(frame_t1, two, 0.3)  # and two within the gate, far off the plane: the kernel leaves them out
    weights = torch.ones(1, *frame_t.shape[2:])
    torch.testing.assert_close(Residuals(frame_t, frame_t1, -rest, 10.0).step(weights)[1], rest, atol=1e-3, rtol=0)
    half = front & (frame_t[0, 1] > 0)  # the wall ahead's left half 2 cm off: within the kernel, only the weights
    frame_t1 = pushed(frame_t1, half, 0.02)  # leave it out
    residuals = Residuals(frame_t, frame_t1, -rest, 10.0)
    assert (residuals.step(weights)[1] - rest).abs().max() > 0.004
    weights[0][half] = 0.0
    torch.testing.assert_close(residuals.step(weights)[1], rest, atol=1e-3, rtol=0)


def test_training_reaches_weight_net_through_the_solve():
    config = replace(recipe_model_config("quick"), plane_step=True, width=8, feature=64, hidden=32, plane_width=4)
    torch.manual_seed(0)
    model = DeepLO(config)
    assert isinstance(model.weight_net, WeightNet)
    t, _ = model(*frames(height=52, width=720))
    t.sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.weight_net.parameters())
    with pytest.raises(ValueError, match="--plane-step needs --align and --align-forward"):
        replace(config, align_forward=False)
