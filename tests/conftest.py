"""Shared fixtures: the real public files in ../shared/data (skipped when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

SHARED_DATA = Path(os.environ.get("DEEPLO_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
REAL_KITTI = "kitti-odometry-seq00-frames000000-000005"
REPO_CATALOG = Path(__file__).resolve().parents[1] / "data_catalog.yaml"


def shared_dataset(name: str) -> Path:
    """The folder ``../shared/data/<name>``, or skip the test with the reason."""
    folder = SHARED_DATA / name
    if not folder.is_dir():
        pytest.skip(f"shared data {folder} is not present (set DEEPLO_SHARED_DATA to its folder)")
    return folder


@pytest.fixture(scope="session")
def real_kitti_root() -> Path:
    """The KITTI `dataset` folder holding the six real scans of sequence 00."""
    return shared_dataset(REAL_KITTI)


def changed_catalog(change, folder: Path, name: str = "bad.yaml") -> Path:
    """A copy of the repository's catalog with ``change(data)`` applied, written to ``folder/name``."""
    data = yaml.safe_load(REPO_CATALOG.read_text())
    change(data)
    path = folder / name
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="session")
def street_scans() -> tuple:
    """Two simulated HDL-64E scans of a street, ``T_t_t1`` = 0.8 m and 1.5 deg of yaw apart: (points_t, points_t1, truth)."""
    import numpy as np

    from deeplo.geometry import pose_from_euler
    from deeplo.synth.kitti import simulate_hdl64
    from deeplo.synth.scene import build_street

    scene = build_street(np.column_stack([np.linspace(-60, 60, 241), np.zeros(241)]), seed=7)
    pose_t = pose_from_euler([0.0, 0.0, 1.73], [0.0, 0.0, 0.0])
    truth = pose_from_euler([0.8, 0.05, 0.01], [0.3, -0.2, 1.5], degrees=True)
    rng = np.random.default_rng(0)
    return simulate_hdl64(scene, pose_t, rng), simulate_hdl64(scene, pose_t @ truth, rng), truth
