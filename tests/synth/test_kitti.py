"""The simulated HDL-64E and the KITTI writer (`deeplo.synth.kitti`): scans, their noise, a sequence's files,
the KITTI sensor's sweep, elevation and shadow."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from deeplo.io.formats.kitti import ELEVATION_CORRECTION_DEG
from deeplo.maps.projection import ProjectionParams, project
from deeplo.synth.kitti import SENSORS, Sensor, simulate_hdl64, velo_to_cam0, write_kitti_sequence
from deeplo.synth.trajectory import SENSOR_HEIGHT
from tests.helpers.synth import one_box_scene


def test_hdl64_scan(street, poses):
    rng = np.random.default_rng(0)
    simulate_hdl64(street, poses[0], rng)  # warm-up (numba)
    start = time.perf_counter()
    scans = [simulate_hdl64(street, poses[i], rng) for i in (0, 100, 200, 299)]
    per_scan = (time.perf_counter() - start) / len(scans)
    print(f"\nHDL-64 scan: {per_scan * 1e3:.1f} ms, {np.mean([len(s) for s in scans]):.0f} points")
    for scan in scans:
        assert scan.dtype == np.float32 and scan.shape[1] == 4
        assert 100_000 <= len(scan) <= 130_000
        xyz = scan[:, :3].astype(np.float64)
        elevation = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
        assert elevation.min() >= -24.33 - 1e-3 and elevation.max() <= 2.0 + 1e-3
        assert np.linalg.norm(xyz, axis=1).max() < 80.0
        assert 0.0 <= scan[:, 3].min() and scan[:, 3].max() <= 1.0
        vertex, _ = project(xyz, ProjectionParams())
        empty_rows = np.flatnonzero((np.linalg.norm(vertex, axis=0) > 0).mean(axis=1) < 0.2)
        assert empty_rows.size == 0, f"rows {empty_rows} of the 52 x 720 map are (nearly) empty"


def test_scan_noise_is_about_2cm(street, poses):
    scan = simulate_hdl64(street, poses[50], np.random.default_rng(1))
    directions = scan[:, :3] / np.linalg.norm(scan[:, :3], axis=1, keepdims=True)
    truth = street.cast(poses[50, :3, 3], directions @ poses[50, :3, :3].T).range
    error = np.linalg.norm(scan[:, :3], axis=1) - truth
    assert np.std(error) == pytest.approx(0.02, rel=0.1)


def _read_rows(path: Path) -> np.ndarray:
    return np.loadtxt(path, ndmin=2)


def test_write_kitti_sequence(tmp_path):
    velo = write_kitti_sequence(tmp_path / "a", "00", n_frames=3, seed=0)
    write_kitti_sequence(tmp_path / "b", "00", n_frames=3, seed=0)
    write_kitti_sequence(tmp_path / "a", "01", n_frames=3, seed=1)
    seq = tmp_path / "a" / "sequences" / "00"
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert [str(f) for f in files if "/00/" in str(f) or str(f).endswith("00.txt")] == [
        "poses/00.txt", "sequences/00/calib.txt", "sequences/00/times.txt",
        "sequences/00/velodyne/000000.bin", "sequences/00/velodyne/000001.bin", "sequences/00/velodyne/000002.bin",
    ]  # fmt: skip
    assert (tmp_path / "a" / "poses" / "01.txt").exists()
    for f in files:  # same seed: byte-identical; other seed: different
        if "/00/" in str(f) or str(f).endswith("00.txt"):
            assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    assert (seq / "velodyne" / "000001.bin").read_bytes() != (
        tmp_path / "a/sequences/01/velodyne/000001.bin"
    ).read_bytes()

    scan = np.fromfile(seq / "velodyne" / "000000.bin", dtype="<f4")
    assert scan.size % 4 == 0 and 100_000 <= scan.size // 4 <= 130_000

    calib = {
        k: np.array(v.split(), float)
        for k, v in (line.split(":", 1) for line in (seq / "calib.txt").read_text().splitlines())
    }
    assert list(calib) == ["P0", "P1", "P2", "P3", "Tr"] and all(v.size == 12 for v in calib.values())
    assert calib["P0"][0] == 718.856
    assert (seq / "calib.txt").read_text().startswith("P0: 7.188560000000e+02 0.000000000000e+00 ")
    tr = np.vstack([calib["Tr"].reshape(3, 4), [0, 0, 0, 1]])
    np.testing.assert_array_equal(tr, velo_to_cam0())

    times = _read_rows(seq / "times.txt").ravel()
    np.testing.assert_allclose(times, [0.0, 0.1, 0.2])
    assert (seq / "times.txt").read_text().splitlines()[0] == "0.000000e+00"

    rows = _read_rows(tmp_path / "a" / "poses" / "00.txt")
    assert rows.shape == (3, 12)
    np.testing.assert_array_equal(rows[0], np.eye(4)[:3].ravel())
    cam = np.concatenate([rows.reshape(3, 3, 4), np.tile([[[0, 0, 0, 1.0]]], (3, 1, 1))], axis=1)
    np.testing.assert_allclose(cam, tr @ velo @ np.linalg.inv(tr), atol=1e-9)
    np.testing.assert_allclose(np.linalg.inv(tr) @ cam @ tr, velo, atol=1e-9)


def _wall_ahead_scan(sensor, motion: np.ndarray) -> np.ndarray:
    """A scan of the one-box scene (a facade 8 m ahead) from 1.73 m, in sweep ``motion``."""
    pose = np.eye(4)
    pose[2, 3] = SENSOR_HEIGHT
    return simulate_hdl64(one_box_scene(), pose, np.random.default_rng(0), sensor, sweep_motion=motion)


def test_kitti_sensor_measures_each_column_at_its_time_of_the_sweep():
    forward = np.eye(4)
    forward[0, 3] = 1.0  # 10 m/s
    for sensor, expected in ((Sensor(), 0.0), (Sensor(sweep=True), 2 * 20 / 360)):
        scan = _wall_ahead_scan(sensor, forward).astype(np.float64)
        azimuth = np.degrees(np.arctan2(scan[:, 1], scan[:, 0]))
        wall = (scan[:, 0] > 7.0) & (scan[:, 2] > -1.0)
        left, right = (wall & (np.abs(azimuth - side * 20) < 5) for side in (1, -1))
        # the left is measured before the sensor looks ahead, from further back: its wall looks further away
        assert scan[left, 0].mean() - scan[right, 0].mean() == pytest.approx(expected, abs=0.02)


def test_kitti_sensor_reports_points_0_2_deg_low_and_none_in_the_vehicles_shadow():
    scan = _wall_ahead_scan(SENSORS["kitti"], np.eye(4)).astype(np.float64)
    horizontal = np.hypot(scan[:, 0], scan[:, 1])
    ground = (scan[:, 2] < -1.2) & (horizontal > 4) & (horizontal < 40) & (scan[:, 0] < 7.0)  # not the wall's foot
    slope = np.polyfit(horizontal[ground], scan[ground, 2], 1)[0]  # the ground sinks with range
    assert slope == pytest.approx(-np.tan(np.radians(ELEVATION_CORRECTION_DEG)), rel=0.15)
    elevation = np.degrees(np.arctan2(scan[:, 2], horizontal))
    azimuth = np.degrees(np.arctan2(scan[:, 1], scan[:, 0]))
    assert not ((np.abs(azimuth) > 151) & (elevation < -20.5)).any()
    ideal = _wall_ahead_scan(SENSORS["ideal"], np.eye(4))
    assert 0.6 * len(ideal) < len(scan) < 0.95 * len(ideal)
