"""The validation metrics (`deeplo.training.validation`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from deeplo.geometry.se3 import pose_from_euler
from deeplo.training.validation import pair_metrics

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_validation_metrics_chain_consecutive_pairs_for_the_kitti_metric():
    n = 150  # 1 m a frame: segments of 100 m fit
    step = pose_from_euler([1.0, 0.0, 0.0], [0.0, 0.0, 0.2], degrees=True)
    pairs = np.column_stack([np.zeros(n, int), np.arange(n), np.arange(1, n + 1)])
    data = SimpleNamespace(pairs=pairs, poses=np.repeat(step[None], n, 0), has_gt=np.ones(n, bool))
    longer = step.copy()
    longer[:3, 3] *= 1.01
    metrics = pair_metrics(data, {i: longer for i in range(n)})
    assert metrics["val_t_err"] == pytest.approx(0.01) and metrics["val_r_err"] == pytest.approx(0.0, abs=1e-6)
    assert metrics["val_t_rel"] == pytest.approx(1.0, rel=0.05) and metrics["val_r_rel"] < 0.01
    assert "val_t_rel" not in pair_metrics(data, {i: longer for i in range(0, n, 2)})  # no consecutive run


def test_the_rotation_error_of_a_pair_is_not_the_rounding_of_stored_poses():
    """Poses stored as float32 are orthonormal to about 3e-8: the devkit's ``acos`` of the trace would read that as
    millidegrees, as large as the errors it is to measure."""
    rng = np.random.default_rng(0)
    steps = np.stack([pose_from_euler([1.0, 0.0, 0.0], rng.normal(0.0, 0.5, 3), degrees=True) for _ in range(50)])
    stored = steps.astype(np.float32)
    data = SimpleNamespace(
        pairs=np.column_stack([np.zeros(50, int), np.arange(50), np.arange(1, 51)]),
        poses=stored,
        has_gt=np.ones(50, bool),
    )
    turned = pose_from_euler([0.0, 0.0, 0.0], [0.0, 0.0, 0.001], degrees=True)  # 1 mdeg of yaw off each pair
    metrics = pair_metrics(data, {i: steps[i] @ turned for i in range(50)})
    assert metrics["val_r_err"] == pytest.approx(0.001, rel=0.05)
