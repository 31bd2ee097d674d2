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


@pytest.fixture(scope="module")
def one_thread():
    """With more threads than free cores a second intra-op thread only contends (training steps ran ~10x slower).

    Modules that train ask for it with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def one_torch_thread():
    """Refinement on one thread, as `pipe odometry` runs it.

    Modules that refine ask for it with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def pairs_store(tmp_path_factory) -> str:
    """A store of simulated drives at 13 x 180 (`tests.helpers.training`): 00 (16 pairs), held (a validation group),
    nanmap (a NaN vertex in frame ``NAN_FRAME``) and nogt (no ground truth). Read only: tests write elsewhere."""
    import numpy as np

    from deeplo.io import store
    from tests.helpers.training import N_FRAMES, NAN_FRAME, SMALL, random_drive, write_group

    url = str(tmp_path_factory.mktemp("stores") / "synthetic.zarr")
    write_group(url, "00", random_drive(N_FRAMES, seed=1), SMALL, seed=1)
    write_group(url, "held", random_drive(4, seed=5), SMALL, seed=5)  # a validation group: not trained on
    write_group(url, "nanmap", random_drive(NAN_FRAME + 1, seed=4), SMALL, seed=4)
    write_group(url, "nogt", random_drive(9, seed=2), SMALL, seed=2, gt=False)
    store.open_store(url, mode="r+", consolidated=False)["nanmap"]["vertex"][NAN_FRAME, 0, 0, 0] = np.nan
    return url


@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    """A generated RobotCar traversal (`deeplo.synth.robotcar`, seed 5, 120 m): a ``SyntheticTraversal``. Tests that
    change its files work on a copy, or put them back."""
    from deeplo.synth import robotcar as synth
    from tests.helpers.robotcar import NAME

    return synth.write_robotcar_traversal(tmp_path_factory.mktemp("robotcar"), NAME, seed=5, length_m=120.0)
