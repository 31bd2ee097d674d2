"""Any recording `kiss_icp.datasets` reads, as a `ScanSequence` (the optional ``kiss`` extra).

KISS-ICP's dataloaders cover KITTI (odometry and raw), MulRan, NCLT, Newer College, nuScenes,
HeLiPR, Boreas, Apollo, Ouster PCAP, ROS bags and MCAP: deeplo reads them through that library,
with its conventions (e.g. its KITTI scan correction). Its ``generic`` folders of .bin/.ply/.pcd scans
deeplo reads itself (`deeplo.io.formats.clouds`: the same files in the same order, without the mesh
libraries KISS-ICP tries for them), with or without KISS-ICP installed. Frame numbers are the dataloader's scan order;
timestamps come from its ``get_frames_timestamps`` where it has one, ground truth from its ``gt_poses`` (both
only when there is one per scan); trajectories are written in the dataloader's output frame
(``apply_calibration``: KITTI's camera 0) where it defines one, else in the sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from deeplo.io.formats.clouds import cloud_folder
from deeplo.io.formats.scans import ScanReadError, ScanSequence

INSTALL = "pip install 'deeplo[kiss]'"
GENERIC = "generic"  # KISS-ICP's name for a folder of point-cloud files


class KissNotInstalled(RuntimeError):
    """The ``kiss`` extra is not installed."""


def dataloaders() -> list[str]:
    """The names ``--dataloader`` takes (KISS-ICP's, ``generic`` among them), or `KissNotInstalled`."""
    try:
        from kiss_icp.datasets import available_dataloaders
    except ImportError:
        raise KissNotInstalled(f"--dataloader reads scans through KISS-ICP's dataloaders: {INSTALL}") from None
    return sorted(available_dataloaders())


def open_dataloader(name: str, root: Path, sequence: str | None = None, topic: str | None = None) -> ScanSequence:
    """The scans of ``root`` through KISS-ICP's dataloader ``name`` (``sequence`` for multi-sequence datasets);
    ``generic`` (a folder of .bin/.ply/.pcd files) through `deeplo.io.formats.clouds`."""
    if name == GENERIC:
        return cloud_folder(root)
    known = dataloaders()
    if name not in known:
        raise ScanReadError(f"unknown dataloader {name!r}; KISS-ICP has {', '.join(known)}")
    from kiss_icp.datasets import dataset_factory

    try:
        dataset = dataset_factory(name, Path(root), sequence=sequence, topic=topic)
    except (OSError, ValueError, KeyError, IndexError, AssertionError, TypeError) as error:
        raise ScanReadError(
            f"{root}: KISS-ICP's {name} dataloader cannot open it ({type(error).__name__}: {error})"
        ) from None
    count = len(dataset)
    if not count:
        raise ScanReadError(f"{root}: KISS-ICP's {name} dataloader finds no scans there")
    label = sequence if sequence is not None else getattr(dataset, "sequence_id", Path(root).name)
    return ScanSequence(
        str(label),
        str(root),
        np.arange(count),
        _timestamps(dataset, count),
        _ground_truth(dataset, count),
        _KissReader(dataset, name, str(root)),
        getattr(dataset, "apply_calibration", None),
    )


@dataclass(frozen=True)
class _KissReader:
    """Scan ``k`` of a KISS-ICP dataset, as (M, 3) points; a failure names the scan's file."""

    dataset: Any
    name: str
    root: str

    def __call__(self, k: int) -> np.ndarray:
        files = getattr(self.dataset, "scan_files", None)
        where = files[k] if files is not None and k < len(files) else f"{self.root} (scan {k})"
        try:
            frame = self.dataset[k]
        except Exception as error:  # noqa: BLE001 - any dataloader failure is one line naming the scan
            raise ScanReadError(
                f"{where}: KISS-ICP's {self.name} dataloader cannot read it ({type(error).__name__}: {error})"
            ) from None
        points = np.asarray(frame[0] if isinstance(frame, tuple) else frame)
        if points.ndim != 2 or points.shape[1] < 3:
            raise ScanReadError(f"{where}: expected (N, 3) points, got shape {points.shape}")
        return points


def _timestamps(dataset: Any, count: int) -> np.ndarray:
    """The dataloader's frame timestamps (s) where it has one per scan, else NaN."""
    getter = getattr(dataset, "get_frames_timestamps", None)
    values = None if getter is None else np.asarray(getter(), dtype=np.float64).reshape(-1)
    return values if values is not None and len(values) == count else np.full(count, np.nan)


def _ground_truth(dataset: Any, count: int) -> np.ndarray:
    """The dataloader's ground-truth poses (sensor frame) where it has one per scan, else NaN."""
    values = getattr(dataset, "gt_poses", None)
    values = None if values is None else np.asarray(values, dtype=np.float64)
    return values if values is not None and values.shape == (count, 4, 4) else np.full((count, 4, 4), np.nan)
