"""Fixtures shared across the test folders: the real scans of $DEEPLO_TEST_DATA and simulated scans.

Helpers (paths, test data, catalogs) are in `tests.helpers`; a folder's own fixtures are in its conftest.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import REAL_KITTI, shared_dataset


@pytest.fixture(scope="session")
def real_kitti_root() -> Path:
    """The KITTI `dataset` folder holding the six real scans of sequence 00."""
    return shared_dataset(REAL_KITTI)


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
