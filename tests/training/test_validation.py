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
