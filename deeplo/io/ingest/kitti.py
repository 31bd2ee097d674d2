"""KITTI odometry sequences as ingest groups: each block task reads its Velodyne scans by path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from deeplo.io import store
from deeplo.io.formats import kitti
from deeplo.io.ingest import IngestGroup
from deeplo.io.ingest.blocks import write_map_block
from deeplo.io.store import FrameTable, GroupLayout


def kitti_block(group: str, start: int, stop: int, payload: tuple[str, list[str], GroupLayout]) -> dict[str, int]:
    """Read, project and estimate normals for one block of scans, and write it (runs on a worker).

    An error names the scan it happened on.
    """
    url, paths, layout = payload
    dropped = 0

    def clouds():  # one scan in memory at a time
        nonlocal dropped
        for path in paths:
            try:
                scan = kitti.read_scan(Path(path))
            except OSError as error:
                raise ValueError(f"{path}: {error.strerror or error}") from None
            dropped += scan.dropped_nonfinite
            yield scan.points

    counts = write_map_block(url, group, start, stop, clouds(), layout, names=paths)
    counts["dropped_nonfinite"] = dropped
    return counts


def sequence_inputs(root: Path, sequence: kitti.KittiSequence) -> dict[str, str]:
    """The digest of a sequence's raw inputs (`store.input_digest`), labelled by their paths under ``root``."""
    folder = Path("sequences") / sequence.name
    files = {
        str(folder / "calib.txt"): root / folder / "calib.txt",
        str(folder / "times.txt"): root / folder / "times.txt",
        f"poses/{sequence.name}.txt": root / "poses" / f"{sequence.name}.txt",
    }
    return store.input_digest(files, {f"{folder / 'velodyne'} (scan sizes or modification times)": sequence.scan_paths})


def kitti_groups(root: Path, names: list[str], sensor: Any) -> list[IngestGroup]:
    """The ingest groups of KITTI sequences ``names`` under the ``dataset`` folder ``root``, every input checked first
    (`kitti.KittiFormatError`, `OSError`); ``sensor`` is recorded in their attributes."""
    opened = [kitti.open_sequence(root, name) for name in names]
    inputs = {sequence.name: sequence_inputs(root, sequence) for sequence in opened}
    groups = []
    for sequence in opened:
        frames = FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)
        attributes = {
            "dataset": "kitti",
            "sensor": sensor,
            "source": str(root / "sequences" / sequence.name),
            "calibration": sequence.calib,
            "velo_to_cam": sequence.velo_to_cam.tolist(),
        }
        paths = [str(p) for p in sequence.scan_paths]
        groups.append(
            IngestGroup(
                sequence.name,
                frames,
                attributes,
                inputs[sequence.name],
                lambda start, stop, paths=paths: paths[start:stop],
            )
        )
    return groups
