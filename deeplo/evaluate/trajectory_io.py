"""Trajectory files: KITTI pose files and TUM files (read/write), camera <-> Velodyne frames.

KITTI reading and the frame conversions are those of the raw-format module (`deeplo.formats.kitti`);
a KITTI line is a 3x4 row-major pose (12 numbers), optionally preceded by the frame index. A TUM
line is ``time x y z qx qy qz qw`` (seconds, metres, a unit quaternion scalar last); ``#`` starts a comment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from deeplo.formats.kitti import cam_to_velo, velo_to_cam
from deeplo.formats.kitti import read_poses as read_kitti_poses
from deeplo.geometry import make_pose

__all__ = ["cam_to_velo", "read_kitti_poses", "read_tum_poses", "velo_to_cam", "write_kitti_poses", "write_tum_poses"]

_NUMBER = "%.16e"  # 17 significant digits: float64 round-trips exactly


def write_kitti_poses(path: str | Path, poses: np.ndarray, frames: np.ndarray | None = None) -> None:
    """Write poses (N, 4, 4) as a KITTI file, 12 numbers a line; with ``frames``, 13 (index first)."""
    table = np.asarray(poses, dtype=np.float64)[:, :3, :].reshape(-1, 12)
    fmt = [_NUMBER] * 12
    if frames is not None:
        table = np.column_stack([frames, table])
        fmt = ["%d"] + fmt
    np.savetxt(path, table, fmt=fmt, delimiter=" ")


def write_tum_poses(path: str | Path, poses: np.ndarray, timestamps: np.ndarray) -> None:
    """Write poses (N, 4, 4) as a TUM file: ``timestamp tx ty tz qx qy qz qw`` a line."""
    poses = np.asarray(poses, dtype=np.float64)
    quaternions = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # scalar last: x y z w
    table = np.column_stack([timestamps, poses[:, :3, 3], quaternions])
    np.savetxt(path, table, fmt=["%.9f"] + [_NUMBER] * 7, delimiter=" ")


def read_tum_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file into ``(times (N,), poses (N, 4, 4))``; times strictly increasing.

    Blank lines and ``#`` comments are skipped; a malformed line is a one-line ValueError naming file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: trajectory file not found")
    rows: list[list[float]] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        where = f"{path}:{number}"
        if len(fields) != 8:
            raise ValueError(f"{where}: expected 8 numbers 'time x y z qx qy qz qw', got {len(fields)}")
        try:
            values = [float(field) for field in fields]
        except ValueError:
            raise ValueError(f"{where}: not a number in {line.strip()[:60]!r}") from None
        if not np.isfinite(values).all() or not np.linalg.norm(values[4:]) > 0:
            raise ValueError(f"{where}: values must be finite and the quaternion non-zero")
        if rows and values[0] <= rows[-1][0]:
            raise ValueError(f"{where}: time {fields[0]} is not after the previous {rows[-1][0]!r}")
        rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no poses")
    table = np.asarray(rows, dtype=np.float64)
    return table[:, 0], make_pose(Rotation.from_quat(table[:, 4:]), table[:, 1:4])
