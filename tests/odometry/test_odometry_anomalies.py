"""`deeplo.Odometry` on broken input: repeated, still, empty and out-of-order scans are reported and the
trajectory stays on course."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from deeplo import Odometry
from deeplo.evaluate.trajectory_io import read_kitti_poses
from deeplo.io.formats import kitti
from tests.helpers.cli import pipe
from tests.helpers.odometry import kitti_copy

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


@pytest.fixture(scope="module")
def real_scans(real_kitti_root) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """The six real scans as `pipe odometry` reads them, their timestamps and `Odometry`'s poses of them."""
    sequence = kitti.open_sequence(real_kitti_root, "00")
    scans = [kitti.correct_elevation(kitti.read_scan(path).points) for path in sequence.scan_paths]
    return scans, sequence.timestamps, registered(scans, sequence.timestamps).poses


def registered(scans: list[np.ndarray], timestamps: np.ndarray) -> Odometry:
    odometry = Odometry()
    for scan, timestamp in zip(scans, timestamps, strict=True):
        odometry.register_frame(scan, float(timestamp))
    return odometry


def test_a_repeated_scan_is_reported_and_the_poses_after_it_are_as_without_it(real_kitti_root, real_scans, tmp_path):
    root = kitti_copy(real_kitti_root, tmp_path / "dataset")
    velodyne = root / "sequences" / "00" / "velodyne"
    shutil.copy(velodyne / "000002.bin", velodyne / "000003.bin")
    result = pipe("odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert (
        "odometry: 00: input: 1 repeated (frame 3); 0 still; 0 empty; 0 out of order; those frames have the "
        "predicted pose"
    ) in result.output
    poses, _ = read_kitti_poses(tmp_path / "out" / "00.txt")
    clean = kitti.velo_to_cam(real_scans[2], kitti.open_sequence(real_kitti_root, "00").velo_to_cam)
    moved = np.linalg.norm(poses[:, :3, 3] - clean[:, :3, 3], axis=1)  # 0, 0, 0, 0.02 (predicted), 0.003, 0.002 m
    assert moved[3] < 0.05 and moved[4:].max() < 0.01, moved
    assert "per scan: read " in result.output and "refinement iterations on average" in result.output


@pytest.mark.parametrize("broken", ["still", "empty", "out of order"])
def test_broken_scans_are_reported_and_the_trajectory_stays_on_course(real_scans, broken):
    scans, timestamps, clean = real_scans
    scans, timestamps = list(scans), timestamps.copy()
    if broken == "still":  # scan 2 again with millimetres of noise: not identical, but no motion at 8 m/s
        noise = np.random.default_rng(0).normal(0.0, 0.002, (len(scans[2]), 3)).astype(np.float32)
        scans[3] = scans[2] + np.column_stack([noise, np.zeros(len(noise), np.float32)])
    elif broken == "empty":
        scans[3] = scans[3][:50]
    else:  # scans 2 and 3 swapped, timestamps and all
        scans[2], scans[3], timestamps[[2, 3]] = scans[3], scans[2], timestamps[[3, 2]]
        clean = clean[[0, 1, 3, 2, 4, 5]]
    odometry = registered(scans, timestamps)
    assert odometry.anomalies == {
        kind: [3] if kind == broken else [] for kind in ("repeated", "still", "empty", "out of order")
    }
    moved = np.linalg.norm(odometry.poses[:, :3, 3] - clean[:, :3, 3], axis=1)
    assert moved[3] < (0.01 if broken == "out of order" else 0.05) and moved[4:].max() < 0.01, moved
