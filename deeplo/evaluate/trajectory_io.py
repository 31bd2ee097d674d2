"""Trajectory files: KITTI pose files and TUM files (read/write), camera <-> Velodyne frames.

KITTI parsing and the frame conversions are those of the raw-format module (`deeplo.io.formats.kitti`).
A KITTI line is a 3x4 row-major pose, exactly 12 numbers (as the devkit and evo read it); the frame
index of each line, where the lines are not frames ``0..N-1``, is in the sidecar ``<stem>.frames.txt``
(one integer a line). The reader also takes kitti-odom-eval's 13-number lines (frame index first). A TUM
line is ``time x y z qx qy qz qw`` (seconds, metres, a unit quaternion scalar last); ``#`` starts a comment.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from deeplo.geometry.se3 import make_pose
from deeplo.io.formats.kitti import read_poses
from deeplo.runtime import atomic

__all__ = [
    "frames_path",
    "read_kitti_poses",
    "read_tum_poses",
    "write_kitti_poses",
    "write_tum_poses",
]

_NUMBER = "%.16e"  # 17 significant digits: float64 round-trips exactly


def frames_path(path: str | Path) -> Path:
    """The frame-index sidecar of a KITTI trajectory file: ``09.txt`` -> ``09.frames.txt``."""
    return Path(path).with_suffix(".frames.txt")


def write_kitti_poses(path: str | Path, poses: np.ndarray, frames: np.ndarray | None = None) -> None:
    """Write poses (N, 4, 4) as a KITTI file, 12 numbers a line; ``frames`` (N,) go to the sidecar.

    Without ``frames`` the lines are frames ``0..N-1`` and a sidecar left by an earlier write is removed. Both files are
    written under temporary names first (`deeplo.runtime.atomic`); the old pair is removed before the new one is
    renamed into place, the sidecar first, so a reader never finds a trajectory beside another one's sidecar, or
    without its own.
    """
    path, table = Path(path), np.asarray(poses, dtype=np.float64)[:, :3, :].reshape(-1, 12)
    sidecar = frames_path(path)
    if frames is not None and len(frames) != len(table):
        raise ValueError(f"{sidecar}: {len(frames)} frame indices for {len(table)} poses")
    listed = atomic.replaced(sidecar) if frames is not None else contextlib.nullcontext()
    with atomic.replaced(path) as poses_file, listed as frames_file:
        np.savetxt(poses_file, table, fmt=_NUMBER, delimiter=" ")
        if frames is not None:
            np.savetxt(frames_file, np.asarray(frames, dtype=np.int64), fmt="%d")
        path.unlink(missing_ok=True)
        sidecar.unlink(missing_ok=True)


def read_kitti_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI poses file into ``(poses (N, 4, 4), frames (N,))``.

    The frames are those of the sidecar ``<stem>.frames.txt`` when there is one, else the leading
    index of 13-number lines, else ``0..N-1``. A malformed file is a one-line ValueError naming it.
    """
    poses, frames = read_poses(path)
    sidecar = frames_path(path)
    if not sidecar.is_file():
        return poses, frames
    listed = _read_frames(sidecar)
    if len(listed) != len(poses):
        raise ValueError(f"{sidecar}: {len(listed)} frame indices for the {len(poses)} poses of {Path(path).name}")
    if not np.array_equal(frames, np.arange(len(frames))) and not np.array_equal(listed, frames):  # 13 a line
        raise ValueError(f"{sidecar}: frame indices differ from those in {Path(path).name}")
    return poses, listed


def _read_frames(path: Path) -> np.ndarray:
    """The increasing non-negative integers of a frames sidecar, one a line."""
    frames: list[int] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            frame = int(line)
        except ValueError:
            raise ValueError(f"{path}:{number}: not a frame index: {line.strip()[:40]!r}") from None
        if frame < 0 or (frames and frame <= frames[-1]):
            raise ValueError(f"{path}:{number}: frame index {frame} is not a non-negative integer above the last")
        frames.append(frame)
    return np.asarray(frames, dtype=np.int64)


def write_tum_poses(path: str | Path, poses: np.ndarray, timestamps: np.ndarray) -> None:
    """Write poses (N, 4, 4) as a TUM file: ``timestamp tx ty tz qx qy qz qw`` a line."""
    poses = np.asarray(poses, dtype=np.float64)
    quaternions = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # scalar last: x y z w
    table = np.column_stack([timestamps, poses[:, :3, 3], quaternions])
    with atomic.replaced(path) as temporary:
        np.savetxt(temporary, table, fmt=["%.9f"] + [_NUMBER] * 7, delimiter=" ")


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
