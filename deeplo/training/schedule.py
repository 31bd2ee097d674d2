"""A training run's schedule: each epoch's order of the pairs (`EpochSampler`) and each step's learning rate
(`LearningRate`)."""

from __future__ import annotations

import math

import torch
from torch.utils.data import Sampler

from deeplo.config.training import TrainConfig


class EpochSampler(Sampler[int]):
    """This rank's share of a (seed, epoch) permutation, from batch ``start`` on (exact mid-epoch resume).

    The permutation is padded by repetition to a multiple of the world size, as
    `DistributedSampler` does, so every rank runs the same number of steps.
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1) -> None:
        self.n, self.batch_size, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        self.epoch, self.start = epoch, start_batch

    def batches_per_epoch(self) -> int:
        return math.ceil(math.ceil(self.n / self.world) / self.batch_size)

    def _indices(self) -> list[int]:
        order = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed + self.epoch)).tolist()
        order += order[: math.ceil(self.n / self.world) * self.world - self.n]
        return order[self.rank :: self.world][self.start * self.batch_size :]

    def __iter__(self):
        return iter(self._indices())

    def __len__(self) -> int:
        return len(self._indices())


class LearningRate:
    """The learning rate of each step: a linear warm-up, then the paper's steps or a cosine to zero."""

    def __init__(self, config: TrainConfig, batches_per_epoch: int) -> None:
        self.config, self.batches_per_epoch = config, batches_per_epoch
        self.total = config.max_steps or config.epochs * batches_per_epoch

    def __call__(self, step: int) -> float:
        c = self.config
        ramp = min(1.0, (step + 1) / c.lr_warmup_steps) if c.lr_warmup_steps else 1.0
        if c.schedule == "cosine":
            return c.lr * ramp * 0.5 * (1 + math.cos(math.pi * min(step / self.total, 1.0)))
        return c.lr * ramp * c.lr_gamma ** (step // self.batches_per_epoch // c.lr_step_epochs)
