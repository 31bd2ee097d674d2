"""Shared fixtures: the published reference outputs in tests/data, and the real scans of $DEEPLO_TEST_DATA.

The real KITTI scans are too large to ship: their folder is ``$DEEPLO_TEST_DATA`` (default ``../shared/data``
beside the checkout; ``$DEEPLO_SHARED_DATA`` is read too), and the tests that need them skip when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

TEST_DATA_ENV = "DEEPLO_TEST_DATA"
SHARED_DATA = Path(
    os.environ.get(TEST_DATA_ENV)
    or os.environ.get("DEEPLO_SHARED_DATA")
    or Path(__file__).resolve().parents[2] / "shared" / "data"
)
REFERENCE_DATA = Path(__file__).resolve().parent / "data"
REAL_KITTI = "kitti-odometry-seq00-frames000000-000005"
REPO_CATALOG = Path(__file__).resolve().parents[1] / "data_catalog.yaml"


def shared_dataset(name: str) -> Path:
    """The folder ``$DEEPLO_TEST_DATA/<name>``, or skip the test with the reason."""
    folder = SHARED_DATA / name
    if not folder.is_dir():
        pytest.skip(f"test data {folder} is not present (set {TEST_DATA_ENV} to the folder that holds {name})")
    return folder


def reference_data(name: str) -> Path:
    """The published reference outputs ``tests/data/<name>`` (shipped with the tests; see its PROVENANCE.md)."""
    folder = REFERENCE_DATA / name
    assert folder.is_dir(), f"{folder} is missing from the checkout"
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
    """Two simulated HDL-64E scans of a street, ``T_t_t1`` = 0.8 m and 1.5 deg of yaw apart: (points_t, points_t1,
    truth)."""
    import numpy as np

    from deeplo.geometry.se3 import pose_from_euler
    from deeplo.synth.kitti import simulate_hdl64
    from deeplo.synth.scene import build_street

    scene = build_street(np.column_stack([np.linspace(-60, 60, 241), np.zeros(241)]), seed=7)
    pose_t = pose_from_euler([0.0, 0.0, 1.73], [0.0, 0.0, 0.0])
    truth = pose_from_euler([0.8, 0.05, 0.01], [0.3, -0.2, 1.5], degrees=True)
    rng = np.random.default_rng(0)
    return simulate_hdl64(scene, pose_t, rng), simulate_hdl64(scene, pose_t @ truth, rng), truth
