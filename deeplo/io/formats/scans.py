"""A recording as a stream of scans: what `pipe odometry` and `pipe ingest-scans` need of any format.

`ScanSequence` is the small interface every source gives (KITTI here, `kiss_icp.datasets` in
`deeplo.io.formats.kiss`): per scan a frame number, a timestamp and the ground-truth pose (NaN
without), ``read(k)`` for the points of scan ``k`` (raising `ScanReadError` naming the file),
and the frame trajectories are written in (KITTI: camera 0 through ``Tr``; otherwise the sensor's).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from deeplo.io.formats import kitti


class ScanReadError(ValueError):
    """A scan or the recording it belongs to cannot be read (the message names the file)."""


@dataclass(frozen=True)
class ScanSequence:
    """The scans of one sequence, read one at a time."""

    name: str
    source: str  # the folder or file the scans come from
    frames: np.ndarray  # (N,) int64 frame number of each scan in the recording
    timestamps: np.ndarray  # (N,) float64 seconds, NaN where unknown
    ground_truth: np.ndarray  # (N, 4, 4) sensor-frame T_world_sensor, NaN without
    read: Callable[[int], np.ndarray]  # k -> (M, 3+) points of scan k, sensor frame
    output_frame: Callable[[np.ndarray], np.ndarray] | None = None  # sensor-frame poses -> written frame; None: same

    def __len__(self) -> int:
        return len(self.frames)

    def to_output(self, poses: np.ndarray) -> np.ndarray:
        """Sensor-frame poses in the frame trajectories are written in."""
        return poses if self.output_frame is None else self.output_frame(poses)


def kitti_sequence(root: Path, name: str, correct_elevation: bool = False) -> ScanSequence:
    """A KITTI odometry sequence (``root``: the ``dataset`` folder); bad files raise `KittiFormatError`.

    ``correct_elevation``: read the scans with `kitti.correct_elevation` (KISS-ICP's KITTI convention).
    """
    sequence = kitti.open_sequence(Path(root), name)
    reader = _KittiReader(sequence.scan_paths, correct_elevation)
    return ScanSequence(
        name,
        str(Path(root) / "sequences" / name),
        sequence.scan_indices,
        sequence.timestamps,
        sequence.poses_velo,
        reader,
        partial(kitti.velo_to_cam, tr=sequence.velo_to_cam),
    )


@dataclass(frozen=True)
class _KittiReader:
    """Scan ``k`` of a list of ``.bin`` files (picklable, for Dask workers)."""

    paths: tuple[Path, ...]
    correct_elevation: bool = False

    def __call__(self, k: int) -> np.ndarray:
        try:
            points = kitti.read_scan(self.paths[k]).points
        except OSError as error:
            raise ScanReadError(f"{self.paths[k]}: cannot be read ({error.strerror or error})") from None
        return kitti.correct_elevation(points) if self.correct_elevation else points
