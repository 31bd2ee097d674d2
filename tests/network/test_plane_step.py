"""The plane step (`deeplo.network.plane_step`): the least squares read the translation off the pixels' planes, the
gate and the weights choose the pixels, and training reaches WeightNet through the solve."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from deeplo.geometry.rotations import yaw_matrix
from deeplo.io.catalog import recipe_model_config
from deeplo.maps.transform import rotate_frames
from deeplo.network.model import DeepLO
from deeplo.network.plane_step import RESIDUAL_GATE, Residuals, WeightNet
from tests.helpers.network import frames


def room(height: int = 16, width: int = 48) -> torch.Tensor:
    """(1, 6, H, W) a frame whose pixels lie on a floor, a front wall and a side wall (vertices, unit normals)."""
    frame = torch.zeros(1, 6, height, width)
    rows, columns = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    kind = (rows * width + columns) % 3
    frame[0, 0] = torch.where(kind == 1, 12.0, columns.float())  # the wall x = 12 m ahead
    frame[0, 1] = torch.where(kind == 2, -4.0, rows.float())  # the wall y = -4 m beside
    frame[0, 2] = torch.where(kind == 0, -1.7, 0.1 * columns.float())  # the floor z = -1.7 m
    for k in range(3):
        frame[0, 3 + (k + 2) % 3] = (kind == k).float() * (1.0 if k == 0 else -1.0)
    return frame


def test_the_step_reads_the_translation_off_the_planes():
    frame_t, delta = room(), torch.tensor([[0.012, -0.007, 0.004]])
    frame_t1 = frame_t.clone()
    frame_t1[:, :3] -= delta[..., None, None]  # frame t+1's points lie delta nearer than frame t's
    residuals = Residuals(frame_t, frame_t1, range_scale=10.0)
    assert residuals.usable.all()
    turn, step = residuals.step(torch.ones(1, *frame_t.shape[2:]))
    torch.testing.assert_close(step, delta, atol=3e-4, rtol=0)  # the damping holds back a little
    assert turn.abs().max() < 1e-5


def test_the_step_reads_a_turn_about_the_vertical():
    frame_t, delta, angle = room(), torch.tensor([[0.01, 0.005, 0.0]]), torch.tensor([2e-3])
    back = yaw_matrix(-angle)[:, :3, :3]
    frame_t1 = rotate_frames(frame_t - torch.cat([delta, torch.zeros(1, 3)], 1)[..., None, None], back)
    turn, step = Residuals(frame_t, frame_t1, 10.0).step(torch.ones(1, *frame_t.shape[2:]))
    torch.testing.assert_close(turn, angle, atol=5e-5, rtol=0)
    torch.testing.assert_close(step, delta, atol=3e-4, rtol=0)


def test_the_gate_the_kernel_and_the_weights_leave_pixels_out():
    frame_t, delta = room(8, 16), torch.tensor([[0.005, 0.0, 0.0]])
    frame_t1 = frame_t.clone()
    frame_t1[:, :3] -= delta[..., None, None]
    front = frame_t[0, 3] != 0  # the front wall's pixels
    frame_t1[0, 0, 0, 1] += 2 * RESIDUAL_GATE  # a front-wall pixel whose point lies on another surface
    assert not Residuals(frame_t, frame_t1, 10.0).usable[0, 0, 1]
    frame_t1[0, 0, 0, 4] += 0.3  # and two within the gate, far off the plane: the kernel leaves them out
    frame_t1[0, 0, 1, 3] += 0.3
    weights = torch.ones(1, *frame_t.shape[2:])
    torch.testing.assert_close(Residuals(frame_t, frame_t1, 10.0).step(weights)[1], delta, atol=1e-3, rtol=0)
    frame_t1[0, 0, 4:][front[4:]] += 0.02  # half the wall 2 cm off: within the kernel, only the weights leave it out
    residuals = Residuals(frame_t, frame_t1, 10.0)
    assert (residuals.step(weights)[1] - delta).abs().max() > 0.004
    weights[0, 4:][front[4:]] = 0.0
    torch.testing.assert_close(residuals.step(weights)[1], delta, atol=1e-3, rtol=0)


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
