"""NICP-style normals: planes, wrap-around, the range gate, the closed-form eigen solver, real ground."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.io.formats import kitti
from deeplo.maps.normals import NormalParams, _smallest_eigenvector, compute_normals
from deeplo.maps.projection import ProjectionParams, project

PARAMS = ProjectionParams()
NORMALS = NormalParams()


def angle_deg(normals: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(normals @ truth, -1.0, 1.0)))


def dense_plane(origin, u_axis, v_axis, extent, step=0.02) -> np.ndarray:
    s = np.arange(-extent, extent, step)
    a, b = np.meshgrid(s, s)
    return (np.asarray(origin) + a.reshape(-1, 1) * u_axis + b.reshape(-1, 1) * v_axis).astype(np.float32)


def normals_of(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertex, _ = project(points, PARAMS)
    normal = compute_normals(vertex, NORMALS)
    return vertex, normal


def test_ground_plane_normals_point_up_and_face_the_sensor():
    ground = dense_plane((0, 0, -1.73), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), extent=12)
    vertex, normal = normals_of(ground)
    has_normal = np.linalg.norm(normal, axis=0) > 0
    assert has_normal.sum() > 5000
    n = normal[:, has_normal].T
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert angle_deg(n, np.array([0, 0, 1.0])).max() < 0.5
    assert (np.einsum("ij,ij->i", n, vertex[:, has_normal].T) < 0).all()


def test_wall_behind_the_sensor_has_normals_across_the_azimuth_seam():
    wall = dense_plane((-6.0, 0, 0), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), extent=1.0, step=0.01)
    vertex, normal = normals_of(wall)
    for column in (0, 719):  # neighbours of each other only through the wrap
        rows = np.flatnonzero(np.linalg.norm(normal[:, :, column], axis=0) > 0)
        assert len(rows) > 5
        assert angle_deg(normal[:, rows, column].T, np.array([1.0, 0, 0])).max() < 0.5
    no_wrap = compute_normals(vertex, NormalParams(window_rows=3, window_cols=3, min_neighbours=9), wraps=False)
    assert not np.linalg.norm(no_wrap[:, :, 0], axis=0).any()


def test_range_gate_keeps_a_wall_in_front_of_another_apart():
    near = dense_plane((5.0, 0, 0), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), extent=1.0, step=0.01)
    far = dense_plane((15.0, 0, 0), np.array([0, 0.6, 0.8]), np.array([0, 0.8, -0.6]), extent=4.0, step=0.03)
    vertex, normal = normals_of(np.concatenate([near, far]))
    ranges = np.linalg.norm(vertex, axis=0)
    near_pixels = (ranges > 0) & (ranges < 8) & (np.linalg.norm(normal, axis=0) > 0)
    # without the gate, pixels at the near wall's border would tilt towards the far points
    assert angle_deg(normal[:, near_pixels].T, np.array([-1.0, 0, 0])).max() < 0.5


def test_undetermined_normals_are_zero():
    line = np.stack([np.full(200, 8.0), np.linspace(-1, 1, 200), np.zeros(200)], axis=1).astype(np.float32)
    _, normal = normals_of(line)  # one image row: collinear neighbours have no normal
    assert not normal.any()


def test_closed_form_eigenvector_matches_numpy_eigh():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(500, 3, 3)) * rng.uniform(0.01, 3, size=(500, 1, 3))
    covariances = a @ a.transpose(0, 2, 1)
    _, vectors = np.linalg.eigh(covariances)
    for c, expected in zip(covariances, vectors[:, :, 0], strict=True):
        got = np.array(_smallest_eigenvector(c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2]))
        assert abs(got @ expected) == pytest.approx(1.0, abs=1e-9)


def test_real_ground_normals_are_vertical(real_kitti_root):
    scan = kitti.read_scan(real_kitti_root / "sequences/00/velodyne/000000.bin")
    vertex, normal = normals_of(scan.points)
    ranges = np.linalg.norm(vertex, axis=0)
    has_normal = np.linalg.norm(normal, axis=0) > 0
    # ground: the lowest returns near the car (the sensor is 1.73 m above the road)
    ground = has_normal & (ranges < 20) & (vertex[2] < -1.5)
    assert ground.sum() > 5000
    assert (np.abs(normal[2, ground]) > 0.95).mean() > 0.9
    n, p = normal[:, has_normal].T, vertex[:, has_normal].T
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ij,ij->i", n, p) <= 0).all()
    assert has_normal.sum() > 0.8 * (ranges > 0).sum()


def test_generated_ground_and_facade_normals_match_the_scene():
    from deeplo.synth.kitti import simulate_hdl64
    from deeplo.synth.scene import FACADE, GROUND, build_street
    from deeplo.synth.trajectory import vehicle_path

    poses = vehicle_path(60, seed=5)
    scene = build_street(poses[:, :2, 3], seed=5)
    pose = poses[40]
    scan = simulate_hdl64(scene, pose, np.random.default_rng(0))
    vertex, normal = normals_of(scan[:, :3])
    has_normal = np.linalg.norm(normal, axis=0) > 0
    p, n = vertex[:, has_normal].T.astype(np.float64), normal[:, has_normal].T.astype(np.float64)
    # the true surface behind each pixel: cast the same ray again, noise-free
    directions = p @ pose[:3, :3].T / np.linalg.norm(p, axis=1, keepdims=True)
    hits = scene.cast(pose[:3, 3], directions)
    true_normals = hits.normal @ pose[:3, :3]  # world -> sensor frame
    errors = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", n, true_normals)), -1, 1)))
    ranges = np.linalg.norm(p, axis=1)
    # Beyond ~10 m one 0.5 deg row of ground is more than the 0.5 m range gate away from the next, so
    # a ground normal rests on one scan row's arc and is ill-conditioned (~7 deg); facades are best
    # conditioned where a 5x7 window spans a few decimetres, not a corner's worth of two walls.
    for label, chosen in ((GROUND, ranges < 10), (FACADE, (ranges > 10) & (ranges < 20))):
        chosen &= hits.label == label
        assert chosen.sum() > 500
        assert np.median(errors[chosen]) < 1.0, label
        assert np.percentile(errors[chosen], 80) < 2.0, label


def test_normals_fill_a_given_buffer(real_kitti_root):
    vertex, _ = project(kitti.read_scan(real_kitti_root / "sequences/00/velodyne/000001.bin").points, PARAMS)
    out = np.full_like(vertex, 7.0)  # stale content is overwritten, invalid pixels included
    assert compute_normals(vertex, NORMALS, out=out) is out
    np.testing.assert_array_equal(out, compute_normals(vertex, NORMALS))


def test_the_row_at_once_solve_gives_the_one_pixel_solve_bit_for_bit(real_kitti_root):
    from deeplo.maps.normals import SUMS, _accumulate, _padded

    vertex, _ = project(kitti.read_scan(real_kitti_root / "sequences/00/velodyne/000002.bin").points, PARAMS)
    normal = compute_normals(vertex, NORMALS)
    half_rows, half_cols, width = NORMALS.window_rows // 2, NORMALS.window_cols // 2, vertex.shape[2]
    padded = _padded(vertex, half_cols, True)
    solved = 0
    for r in (0, 20, 45, vertex.shape[1] - 1):
        sums = np.zeros((SUMS, width), np.float32)  # the window sums as the kernel adds them
        for rr in range(max(0, r - half_rows), min(vertex.shape[1], r + half_rows + 1)):
            for dc in range(2 * half_cols + 1):
                _accumulate(padded, r, rr, dc, half_cols, width, np.float32(NORMALS.range_gate), sums)
        for c in range(width):
            n, centre = np.float64(sums[0, c]), vertex[:, r, c].astype(np.float64)
            expected = np.zeros(3)
            if padded[3, r, c + half_cols] > 0 and n >= NORMALS.min_neighbours:
                mx, my, mz = (np.float64(sums[k, c]) / n for k in (1, 2, 3))
                expected = np.array(
                    _smallest_eigenvector(
                        np.float64(sums[4, c]) / n - mx * mx,
                        np.float64(sums[5, c]) / n - mx * my,
                        np.float64(sums[6, c]) / n - mx * mz,
                        np.float64(sums[7, c]) / n - my * my,
                        np.float64(sums[8, c]) / n - my * mz,
                        np.float64(sums[9, c]) / n - mz * mz,
                    )
                )
                expected *= -1.0 if expected @ centre > 0 else 1.0
                solved += bool(expected.any())
            assert normal[:, r, c].tobytes() == expected.astype(np.float32).tobytes(), (r, c)
    assert solved > 1000
