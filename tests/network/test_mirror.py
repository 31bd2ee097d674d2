"""The mirror average (`deeplo.network.mirror`)."""

from __future__ import annotations

import numpy as np
import torch

from deeplo.config.model import ModelConfig
from deeplo.evaluate.kitti_metric import rotation_error
from deeplo.geometry.rotations import pose_matrix
from deeplo.maps.transform import mirror_frames
from deeplo.network.mirror import MirrorAverage
from deeplo.network.model import DeepLO


def mirrored(pose: torch.Tensor) -> torch.Tensor:
    m = torch.diag(torch.tensor([1.0, -1.0, 1.0, 1.0], dtype=pose.dtype))
    return m @ pose @ m


def test_mirror_average_is_mirror_equivariant_and_averages_the_two_predictions():
    torch.manual_seed(0)
    network = DeepLO(ModelConfig(width=8, blocks=(1, 1), feature=32, hidden=16, match_columns=2)).double().eval()
    averaged = MirrorAverage(network)
    frames = torch.randn(3, 6, 16, 64, dtype=torch.float64), torch.randn(3, 6, 16, 64, dtype=torch.float64)
    with torch.no_grad():
        pose = pose_matrix(*averaged(*frames))
        pose_of_mirror = pose_matrix(*averaged(*(mirror_frames(f) for f in frames)))
        plain, plain_of_mirror = (
            pose_matrix(*network(*frames)),
            pose_matrix(*network(*(mirror_frames(f) for f in frames))),
        )
    torch.testing.assert_close(pose_of_mirror, mirrored(pose), atol=1e-9, rtol=0)  # equivariant by construction
    assert (plain_of_mirror - mirrored(plain)).abs().max() > 1e-6  # which the untrained network is not
    torch.testing.assert_close(pose[:, :3, 3], (plain[:, :3, 3] + mirrored(plain_of_mirror)[:, :3, 3]) / 2)
    rotations = (p[:, :3, :3].numpy() for p in (pose, plain, mirrored(plain_of_mirror)))
    average, first, second = rotations
    between = rotation_error(np.swapaxes(first, 1, 2) @ second)
    np.testing.assert_allclose(rotation_error(np.swapaxes(first, 1, 2) @ average), between / 2, rtol=1e-6)  # halfway
