"""The trainer's checks, so that nothing fails silently: supervision the data can give, a finite loss, amp where it
runs."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

if TYPE_CHECKING:
    from tqdm import tqdm

    from deeplo.training.data import FramePairs


def check_supervision(data: FramePairs, mode: str, rank: int) -> None:
    """``sup`` needs ground truth for every pair (refused naming each group without); ``auto`` says how pairs train."""
    if mode == "sup":
        missing = np.bincount(data.pairs[~data.has_gt, 0], minlength=len(data.groups))
        total = np.bincount(data.pairs[:, 0], minlength=len(data.groups))
        lacking = [
            f"{url}:{name} ({m} of {n} pairs)"
            for (url, name), m, n in zip(data.groups, missing, total, strict=True)
            if m
        ]
        if lacking:
            raise ValueError(
                f"mode sup needs ground truth, which these groups lack: {', '.join(lacking)} (use mode uns or auto)"
            )
    elif mode == "auto" and rank == 0:
        supervised = int(data.has_gt.sum())
        print(f"auto: {supervised} pairs train supervised (ground truth), {len(data) - supervised} unsupervised (none)")


def check_finite(
    loss: Tensor, terms: dict[str, Tensor], batch: dict[str, Tensor], data: FramePairs, step: int, world: int, bar: tqdm
) -> None:
    """Stop at a non-finite loss (on any rank) before it reaches the weights, naming the step, the terms and the pairs.

    The progress ``bar`` is closed first, so that the error starts a line of its own.
    """
    finite = torch.isfinite(loss.detach()).float()
    local = bool(finite)
    if world > 1:  # every rank stops at the same step
        dist.all_reduce(finite, op=dist.ReduceOp.MIN)
    if bool(finite):
        return
    bar.close()
    bad = [name for name, value in terms.items() if not torch.isfinite(value)] or ["the balanced sum"]
    pairs = ", ".join(f"({data.groups[g][1]}, {t}, {t1})" for g, t, t1 in data.pairs[batch["index"].cpu().numpy()])
    where = "on another rank" if local else f"in {', '.join(bad)} on pairs (group, t, t+k) {pairs}"
    raise ValueError(f"step {step}: non-finite loss {where}; training stopped, last.pt is left as it was")


def use_amp(amp: bool, device: torch.device, rank: int) -> bool:
    """bf16 autocast with ``amp`` on CUDA; elsewhere fp32, with a warning that ``amp`` is ignored, at the line that
    called `deeplo.training.trainer.train` (through its ``start_run``)."""
    if amp and device.type != "cuda" and rank == 0:
        warnings.warn(
            f"amp is ignored on {device.type}: bfloat16 autocast runs on CUDA only (training in fp32)", stacklevel=4
        )
    return amp and device.type == "cuda"


def groups_text(groups: list[tuple[str, str]]) -> str:
    """``url:name, ...`` of store groups."""
    return ", ".join(f"{url}:{name}" for url, name in groups)
