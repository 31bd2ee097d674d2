"""Trajectory files (`deeplo.evaluate.trajectory_io`)."""

from __future__ import annotations

import numpy as np
import pytest


def test_a_trajectory_and_its_frame_list_are_replaced_together_or_not_at_all(tmp_path, monkeypatch):
    from deeplo.evaluate import read_kitti_poses, trajectory_io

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
