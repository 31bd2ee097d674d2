"""What the odometry tests share: the error of a pose, a writable copy of a KITTI folder."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from deeplo.geometry.se3 import invert


def pose_error(truth: np.ndarray, estimate: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``inv(truth) @ estimate``."""
    difference = invert(truth) @ estimate
    return float(np.linalg.norm(difference[:3, 3])), float(
        np.degrees(Rotation.from_matrix(difference[:3, :3]).magnitude())
    )


def kitti_copy(source: Path, folder: Path) -> Path:
    """A writable copy of a KITTI dataset folder (sequence 00 and its poses)."""
    shutil.copytree(source / "sequences", folder / "sequences")
    shutil.copytree(source / "poses", folder / "poses")
    return folder
