"""The synthetic-data tests' vehicle path and the street built along it."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.synth import scene as sc
from deeplo.synth.trajectory import vehicle_path


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    return vehicle_path(300, seed=0)


@pytest.fixture(scope="module")
def street(poses) -> sc.Scene:
    return sc.build_street(poses[:, :2, 3], seed=0)
