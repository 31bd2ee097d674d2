"""Map transforms (`deeplo.maps.transform`): each turned, mirrored or scaled map is the projection of the
transformed scan."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeplo.geometry.rotations import yaw_matrix
from deeplo.io.formats.kitti import read_scan
from deeplo.maps.transform import mirror_frames, roll_columns, rotate_frames, scale_frames
from tests.helpers.maps import KITTI, frame_of


@pytest.fixture(scope="module")
def real_points(real_kitti_root) -> np.ndarray:
    return read_scan(real_kitti_root / "sequences" / "00" / "velodyne" / "000000.bin").points[:, :3].astype(np.float64)


def agreement(a: torch.Tensor, b: torch.Tensor, tolerance: float = 1e-3) -> float:
    """Share of pixels whose six channels agree within ``tolerance``."""
    return float(((a - b).abs().amax(dim=1) < tolerance).float().mean())


def test_rolled_and_rotated_map_is_the_projection_of_the_turned_scan(real_points):
    shift = torch.tensor([37])
    turn = yaw_matrix(-shift.double() * np.radians(KITTI.res_h))[0].numpy()
    expected = frame_of(real_points @ turn[:3, :3].T)
    augmented = rotate_frames(
        roll_columns(frame_of(real_points), shift), yaw_matrix(-shift.double() * np.radians(0.5))[:, :3, :3]
    )
    assert agreement(augmented, expected) > 0.995  # the rest: points on a pixel border, rounded the other way


def test_mirrored_map_is_the_projection_of_the_mirrored_scan(real_points):
    expected = frame_of(real_points * [1.0, -1.0, 1.0])
    assert agreement(mirror_frames(frame_of(real_points)), expected) > 0.995


def test_scaled_vertex_map_is_the_projection_of_the_scaled_scan(real_points):
    """Every point keeps its pixel. The normals stay the surfaces' own; the estimator on the scaled scan
    would differ where its fixed 0.5 m range gate takes other neighbours."""
    scaled = scale_frames(frame_of(real_points), torch.tensor([1.2], dtype=torch.float64))
    assert agreement(scaled[:, :3], frame_of(real_points * 1.2)[:, :3]) > 0.999


def test_rolling_moves_column_c_to_c_plus_shift_and_wraps():
    image = torch.arange(10.0).reshape(1, 1, 1, 10).repeat(2, 1, 1, 1)
    rolled = roll_columns(image, torch.tensor([3, -1]))
    assert rolled[0, 0, 0].tolist() == [7, 8, 9, 0, 1, 2, 3, 4, 5, 6]
    assert rolled[1, 0, 0].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9, 0]
