"""The spherical projection (DeepLO eq. 1) on real KITTI scans and on points of known direction."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.io.formats import kitti
from deeplo.maps.projection import ProjectionParams, pixel_coordinates, project

PARAMS = ProjectionParams()


def test_kitti_defaults_give_52_by_720():
    assert (PARAMS.height, PARAMS.width) == (52, 720)
    assert PARAMS.wraps


@pytest.mark.parametrize(
    ("direction", "row", "column"),
    [
        ((1.0, 0.0, 0.0), 4, 360),  # straight ahead: centre column, the row of elevation 0
        ((0.0, 1.0, 0.0), 4, 180),  # left (+y) is azimuth +90 deg
        ((0.0, -1.0, 0.0), 4, 540),
        ((-1.0, 1e-6, 0.0), 4, 0),  # just left of behind: azimuth +180 deg is column 0
        ((-1.0, -1e-6, 0.0), 4, 719),  # just right of behind wraps to the last column
        ((1.0, 0.0, np.tan(np.radians(1.9))), 0, 360),  # top row: elevation in (1.5, 2] deg
        ((1.0, 0.0, -np.tan(np.radians(23.9))), 51, 360),  # bottom row
    ],
)
def test_known_directions_land_in_known_pixels(direction, row, column):
    points = 10.0 * np.array([direction], dtype=np.float32)
    vertex, stats = project(points, PARAMS)
    occupied = np.argwhere(np.linalg.norm(vertex, axis=0) > 0)
    assert occupied.tolist() == [[row, column]]
    np.testing.assert_array_equal(vertex[:, row, column], points[0])
    assert stats.outside_vertical == 0


def test_points_outside_the_vertical_fov_are_dropped_and_counted():
    points = np.array(
        [[10, 0, 10 * np.tan(np.radians(2.5))], [10, 0, -10 * np.tan(np.radians(24.5))], [10, 0, 0]], np.float32
    )
    vertex, stats = project(points, PARAMS)
    assert stats.outside_vertical == 2
    assert stats.share_outside_vertical == pytest.approx(2 / 3)
    assert (np.linalg.norm(vertex, axis=0) > 0).sum() == 1


def test_points_beyond_the_limit_are_dropped_and_counted_not_nearest():
    points = np.array([[10, 0, 0], [0, -700, 0], [700, 0.5, 0], [-300, 0, 0]], np.float32)
    vertex, stats = project(points, PARAMS, limit=650.0)
    assert stats.beyond_limit == 2 and stats.points == 4 and stats.share_inside == pytest.approx(2 / 4)
    assert (np.linalg.norm(vertex, axis=0) > 0).sum() == 2
    assert np.abs(vertex).max() <= 650.0
    assert project(points, PARAMS)[1].beyond_limit == 0


def test_nearest_point_wins_its_pixel():
    near, far = np.array([5.0, 0.01, 0.0]), np.array([20.0, 0.04, 0.0])
    for order in ([far, near], [near, far]):
        vertex, _ = project(np.array(order, np.float32), PARAMS)
        np.testing.assert_array_equal(vertex[:, 4, 359], near.astype(np.float32))


def test_real_scan_vertices_are_raw_points_and_nearest(real_kitti_root):
    scan = kitti.read_scan(real_kitti_root / "sequences/00/velodyne/000003.bin")
    xyz = scan.points[:, :3]
    vertex, stats = project(scan.points, PARAMS)
    valid = np.linalg.norm(vertex, axis=0) > 0
    stored = vertex[:, valid].T
    # every stored vertex is one raw point, exactly
    raw = {tuple(p) for p in xyz.tolist()}
    assert all(tuple(p) in raw for p in stored.tolist())
    # and it is the nearest of the raw points that fall into its pixel (simple reference, on a subsample)
    u, v = pixel_coordinates(xyz, PARAMS)
    rows, columns = np.floor(v).astype(int), np.floor(u).astype(int) % PARAMS.width
    ranges = np.linalg.norm(xyz, axis=1)
    rng = np.random.default_rng(0)
    pixels = np.argwhere(valid)[rng.choice(valid.sum(), 300, replace=False)]
    for row, column in pixels:
        members = np.flatnonzero((rows == row) & (columns == column))
        nearest = members[np.argmin(ranges[members])]
        np.testing.assert_array_equal(vertex[:, row, column], xyz[nearest])
    # KITTI's HDL-64E reaches about +2 deg up and -25 deg down: a few percent fall outside 2..-24 deg
    assert 0.0 < stats.share_outside_vertical < 0.1
    assert valid.mean() > 0.8


def test_projection_fills_a_given_buffer_and_refuses_a_wrong_one(real_kitti_root):
    points = kitti.read_scan(real_kitti_root / "sequences/00/velodyne/000001.bin").points
    expected, _ = project(points, PARAMS)
    out = np.full((3, PARAMS.height, PARAMS.width), 7.0, np.float32)  # stale content is overwritten
    vertex, _ = project(points, PARAMS, out=out)
    assert vertex is out
    np.testing.assert_array_equal(out, expected)
    with pytest.raises(ValueError, match="C-contiguous float32"):
        project(points, PARAMS, out=np.zeros((3, PARAMS.height, PARAMS.width), np.float64))
