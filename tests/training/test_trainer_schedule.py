"""The trainer's order of batches (`EpochSampler`: ranks, resuming mid-epoch) and learning rate
(`LearningRate`)."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.config.training import TrainConfig
from deeplo.training.schedule import EpochSampler, LearningRate

pytestmark = pytest.mark.usefixtures("one_thread")  # torch on one thread (tests/conftest.py)


def test_epoch_sampler_splits_ranks_evenly_and_resumes_mid_epoch():
    shares = []
    for rank in range(3):
        sampler = EpochSampler(10, batch_size=2, seed=1, rank=rank, world=3)
        sampler.set_epoch(5)
        shares.append(list(sampler))
    assert [len(s) for s in shares] == [4, 4, 4] and set(sum(shares, [])) == set(range(10))
    sampler = EpochSampler(10, batch_size=3, seed=1)
    sampler.set_epoch(2)
    full = list(sampler)
    sampler.set_epoch(2, start_batch=2)
    assert list(sampler) == full[6:]


def test_learning_rate_schedules():
    paper = LearningRate(TrainConfig(train=[], lr=1e-4), batches_per_epoch=10)
    assert [paper(s) for s in (0, 199, 200, 400)] == pytest.approx([1e-4, 1e-4, 5e-5, 2.5e-5])  # x0.5 every 20 epochs
    quick = LearningRate(TrainConfig(train=[], lr=1e-3, schedule="cosine", lr_warmup_steps=10, max_steps=100), 7)
    assert quick(0) == pytest.approx(1e-4 * 0.5 * (1 + np.cos(0))) and quick(9) == pytest.approx(
        1e-3 * 0.5 * (1 + np.cos(np.pi * 0.09))
    )
    assert quick(50) == pytest.approx(5e-4) and quick(100) == pytest.approx(0.0)
