"""Trajectory files (`deeplo.evaluate.trajectory_io`): KITTI and TUM lines read back, malformed lines refused, a
trajectory and its frame list replaced together."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deeplo.evaluate.trajectory_io import read_kitti_poses, write_kitti_poses, write_tum_poses
from deeplo.geometry.se3 import make_pose
from deeplo.io.formats.kitti import cam_to_velo, velo_to_cam
from tests.helpers.evaluate import random_poses


def test_kitti_round_trip(tmp_path):
    poses = random_poses(20)
    write_kitti_poses(tmp_path / "a.txt", poses)
    read, frames = read_kitti_poses(tmp_path / "a.txt")
    np.testing.assert_array_equal(read, poses)
    np.testing.assert_array_equal(frames, np.arange(20))
    assert len((tmp_path / "a.txt").read_text().splitlines()[0].split()) == 12

    skipped = np.array([2, 3, 7, 30, 31])
    write_kitti_poses(tmp_path / "b.txt", poses[:5], frames=skipped)
    assert {len(line.split()) for line in (tmp_path / "b.txt").read_text().splitlines()} == {12}
    assert (tmp_path / "b.frames.txt").read_text().split() == ["2", "3", "7", "30", "31"]
    read, frames = read_kitti_poses(tmp_path / "b.txt")
    np.testing.assert_array_equal(read, poses[:5])
    np.testing.assert_array_equal(frames, skipped)

    write_kitti_poses(tmp_path / "b.txt", poses[:5])  # frames 0..4 now: the earlier sidecar goes
    assert not (tmp_path / "b.frames.txt").exists()
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "b.txt")[1], np.arange(5))


def test_read_kitti_takes_kitti_odom_eval_lines_and_checks_the_sidecar(tmp_path):
    poses = random_poses(3)
    table = np.column_stack([[4, 5, 9], poses[:, :3].reshape(-1, 12)])
    np.savetxt(tmp_path / "a.txt", table)  # kitti-odom-eval's 13 numbers a line, frame index first
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "a.txt")[1], [4, 5, 9])
    (tmp_path / "a.frames.txt").write_text("4\n5\n9\n")
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "a.txt")[1], [4, 5, 9])
    for text, message in (
        ("4\n5\n8\n", "frame indices differ from those in a.txt"),
        ("4\n5\n", "2 frame indices for the 3 poses of a.txt"),
        ("4\nfive\n9\n", "a.frames.txt:2: not a frame index"),
        ("4\n4\n9\n", "a.frames.txt:2: frame index 4 is not a non-negative integer above the last"),
    ):
        (tmp_path / "a.frames.txt").write_text(text)
        with pytest.raises(ValueError, match=message) as error:
            read_kitti_poses(tmp_path / "a.txt")
        assert str(tmp_path / "a.frames.txt") in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["1 0 0 0 0 1 0 0 0 0 1"], "expected 12 numbers .* got 11"),
        (["1 0 0 0 0 1 0 0 0 0 1 x"], "not a number"),
        (["1 0 0 0 0 1 0 0 0 0 1 0", "0 1 0 0 0 0 1 0 0 0 0 1 0"], "expected 12 numbers .* got 13"),
        (["3 1 0 0 0 0 1 0 0 0 0 1 0", "3 1 0 0 0 0 1 0 0 0 0 1 0"], "not a non-negative integer above the last"),
        (["1.5 1 0 0 0 0 1 0 0 0 0 1 0"], "not a non-negative integer"),
    ],
)
def test_read_kitti_rejects_malformed_lines(tmp_path, lines, message):
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=f"bad.txt:{len(lines)}: .*{message}"):
        read_kitti_poses(path)


def test_write_tum(tmp_path):
    poses = random_poses(5)
    write_tum_poses(tmp_path / "t.txt", poses, np.arange(5) * 0.1)
    table = np.loadtxt(tmp_path / "t.txt")
    np.testing.assert_allclose(table[:, 0], np.arange(5) * 0.1)
    np.testing.assert_allclose(table[:, 1:4], poses[:, :3, 3])
    np.testing.assert_allclose(Rotation.from_quat(table[:, 4:]).as_matrix(), poses[:, :3, :3], atol=1e-12)


def test_cam_velo_conversion():
    tr = make_pose(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True), [0.0, -0.08, -0.27])
    tr[:3, :3] += 1e-7  # KITTI's Tr is orthonormal only to ~1e-7
    poses = random_poses(10)
    velo = cam_to_velo(poses, tr)
    np.testing.assert_allclose(velo, np.linalg.inv(tr) @ poses @ tr)
    np.testing.assert_allclose(velo_to_cam(velo, tr[:3]), poses, atol=1e-12)


def test_a_trajectory_and_its_frame_list_are_replaced_together_or_not_at_all(tmp_path, monkeypatch):
    from deeplo.evaluate import trajectory_io
    from deeplo.evaluate.trajectory_io import read_kitti_poses

    path = tmp_path / "00.txt"
    poses = np.tile(np.eye(4), (5, 1, 1))
    trajectory_io.write_kitti_poses(path, poses, np.arange(0, 10, 2))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = np.savetxt

    def disk_full_on_the_frame_list(name, *args, **kwargs):
        if ".frames.txt" in str(name):
            raise OSError(28, "No space left on device", str(name))
        real(name, *args, **kwargs)

    monkeypatch.setattr(trajectory_io.np, "savetxt", disk_full_on_the_frame_list)
    with pytest.raises(OSError, match="No space left"):
        trajectory_io.write_kitti_poses(path, np.tile(np.eye(4), (7, 1, 1)), np.arange(7))
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temporary left, the old pair intact
    monkeypatch.undo()
    trajectory_io.write_kitti_poses(path, poses)  # frames 0..N-1: the sidecar goes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00.txt"] and read_kitti_poses(path)[1].tolist() == list(
        range(5)
    )
