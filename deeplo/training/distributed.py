"""One process or many (``torchrun``): this process's rank, and the all-reduce of loss weights."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


def distributed_env() -> tuple[int, int, int]:
    """(rank, world size, local rank) as torchrun sets them; (0, 1, 0) for a plain process."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def average_gradients(module: torch.nn.Module) -> None:
    """All-reduce the gradients of the (unwrapped) loss weights; a term absent on a rank counts as zero."""
    params = list(module.parameters())
    grads = torch.stack([p.grad if p.grad is not None else torch.zeros_like(p) for p in params])
    dist.all_reduce(grads)
    for p, g in zip(params, grads / dist.get_world_size(), strict=True):
        p.grad = g
