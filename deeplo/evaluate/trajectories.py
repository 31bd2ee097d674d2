"""Trajectories of store groups: chaining relative poses, output frames, and trajectory files.

A trajectory is computed in the sensor frame (``T_world_sensor``, the store's frame) and
written in the *output frame*: KITTI camera 0 for KITTI groups (through the group's
``velo_to_cam``), so the files go to the KITTI devkit or evo as they are, and the sensor
frame for groups without it (RobotCar / Oxford).

Per group ``<name>`` a writer leaves four files:

- ``<name>.txt``: KITTI format in the output frame, exactly 12 numbers a line (the devkit and
  evo read it as it is), one line per store row with a pose;
- ``<name>.frames.txt``: the frame number (``source_index``) of each line of ``<name>.txt``;
  the project's readers take the frames from there (Oxford groups and partial KITTI sequences
  are not frames ``0..N-1``);
- ``<name>.tum``: ``timestamp tx ty tz qx qy qz qw`` in the output frame, the store's timestamps
  (not written when the store has none: timestamps not finite and increasing);
- ``<name>.npy``: the sensor-frame poses (N, 4, 4) float64, NaN where a method has no pose.

Rows without a pose (NaN, e.g. a baseline whose own stream does not cover them) are left out
of the ``.txt``, ``.frames.txt`` and ``.tum`` files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deeplo.evaluate.trajectory_io import frames_path, read_kitti_poses, write_kitti_poses, write_tum_poses
from deeplo.geometry.se3 import relative
from deeplo.io import store
from deeplo.io.formats.kitti import cam_to_velo, velo_to_cam


@dataclass(frozen=True)
class GroupPoses:
    """A store group's per-frame metadata and the frame its trajectories are written in."""

    name: str
    ground_truth: np.ndarray  # (N, 4, 4) sensor frame T_world_sensor, NaN without ground truth
    timestamp: np.ndarray  # (N,) s
    source_index: np.ndarray  # (N,) frame number in the raw data
    velo_to_cam: np.ndarray | None  # (4, 4) KITTI Tr; None: output frame = sensor frame
    source: str | None = None  # the raw data the group was made from (KITTI: sequences/XX)

    def __len__(self) -> int:
        return len(self.source_index)

    @property
    def plane(self) -> str:
        """The top-view plane of output-frame poses: ``"xz"`` (KITTI camera) or ``"xy"`` (sensor)."""
        return "xz" if self.velo_to_cam is not None else "xy"

    @property
    def timed(self) -> bool:
        """Whether the store has timestamps (finite and increasing) to write TUM files with."""
        return bool(np.isfinite(self.timestamp).all() and (np.diff(self.timestamp) > 0).all())

    def to_output(self, poses_sensor: np.ndarray) -> np.ndarray:
        """Sensor-frame poses in the output frame."""
        return poses_sensor if self.velo_to_cam is None else velo_to_cam(poses_sensor, self.velo_to_cam)

    def to_sensor(self, poses_output: np.ndarray) -> np.ndarray:
        """Output-frame poses in the sensor frame."""
        return poses_output if self.velo_to_cam is None else cam_to_velo(poses_output, self.velo_to_cam)

    def rows(self, frames: np.ndarray) -> np.ndarray:
        """Store rows of frame numbers (``source_index`` values); ValueError for unknown frames."""
        return frame_rows(self.source_index, frames, self.name)

    def relative_ground_truth(self) -> np.ndarray:
        """Ground-truth motion ``T_t_t+1`` (N-1, 4, 4) of consecutive rows (NaN without ground truth)."""
        return relative(self.ground_truth[:-1], self.ground_truth[1:])


def frame_rows(frame_numbers: np.ndarray, frames: np.ndarray, where: str = "") -> np.ndarray:
    """Positions of ``frames`` in the increasing ``frame_numbers``; ValueError naming unknown ones."""
    frames = np.asarray(frames)
    rows = np.searchsorted(frame_numbers, frames)
    known = (rows < len(frame_numbers)) & (frame_numbers[np.minimum(rows, len(frame_numbers) - 1)] == frames)
    if not known.all():
        raise ValueError(f"{where}: frames {frames[~known][:5].tolist()} have no ground truth / store row")
    return rows


def group_poses(url: str, group: str) -> GroupPoses:
    """Read a group's poses, timestamps, frame numbers and calibration; a damaged chunk is a `StoreError` naming it."""
    node = store.open_group(url, group)
    tr = node.attrs.get("velo_to_cam")
    return GroupPoses(
        name=group,
        ground_truth=store.read_checked(url, group, node, "pose"),
        timestamp=store.read_checked(url, group, node, "timestamp"),
        source_index=store.read_checked(url, group, node, "source_index"),
        velo_to_cam=None if tr is None else np.asarray(tr, dtype=np.float64),
        source=node.attrs.get("source"),
    )


def chain(relative_poses: np.ndarray) -> np.ndarray:
    """Poses (M+1, 4, 4) from consecutive motions ``T_t_t+1`` (M, 4, 4); the first pose is the identity."""
    poses = np.empty((len(relative_poses) + 1, 4, 4))
    poses[0] = np.eye(4)
    for k, motion in enumerate(np.asarray(relative_poses, dtype=np.float64)):
        poses[k + 1] = poses[k] @ motion
    return poses


def write_trajectory(out_dir: str | Path, group: GroupPoses, poses_sensor: np.ndarray) -> dict[str, Path]:
    """Write ``<name>.txt`` (KITTI), ``.frames.txt``, ``.tum`` (where timed) and ``.npy`` (sensor frame); return the
    paths."""
    if len(poses_sensor) != len(group):
        raise ValueError(f"group {group.name}: {len(poses_sensor)} poses for {len(group)} frames")
    posed = np.isfinite(poses_sensor).all(axis=(1, 2))
    if not posed.any():
        raise ValueError(f"group {group.name}: no frame has a pose")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {kind: out_dir / f"{group.name}.{kind}" for kind in ("txt", "npy")}
    paths["frames"] = frames_path(paths["txt"])
    output = group.to_output(poses_sensor[posed])
    write_kitti_poses(paths["txt"], output, group.source_index[posed])
    if group.timed:
        paths["tum"] = out_dir / f"{group.name}.tum"
        write_tum_poses(paths["tum"], output, group.timestamp[posed])
    np.save(paths["npy"], np.asarray(poses_sensor, dtype=np.float64))
    return paths


def read_trajectory(path: str | Path, group: GroupPoses) -> tuple[np.ndarray, np.ndarray]:
    """Read an output-frame KITTI file of ``group``; return ``(sensor-frame poses, store rows)``."""
    poses, frames = read_kitti_poses(path)
    return group.to_sensor(poses), group.rows(frames)
