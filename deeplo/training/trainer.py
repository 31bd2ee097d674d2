"""The lean DeepLO trainer: config values, one loop (forward, loss, backward, step), one checkpoint dict.

Modes: ``sup`` trains every pair on ground truth, ``uns`` on the unsupervised loss,
``auto`` per pair (supervised where ground truth exists, unsupervised elsewhere).
In ``uns``/``auto`` the first ``warmup_steps`` steps train the unsupervised pairs
towards a fixed 1 m forward motion with the supervised loss (the paper's start from
scratch; a run with ``init_from`` starts from its checkpoint's motion instead).
Each step: targets (`with_targets`), exact augmentation (`deeplo.training.augment`), forward,
loss (`objective`), finiteness check, backward, learning rate of the step (`LearningRate`:
the paper's x0.5 steps or a cosine, after an optional linear ramp), optimiser step.

DDP is detected from the environment ``torchrun`` sets (WORLD_SIZE, RANK,
LOCAL_RANK): the same code runs one process or many; rank 0 logs and saves. Each
epoch's order is a (seed, epoch) permutation, so a run resumed from ``last.pt``
(saved every epoch and when ``max_steps`` stops it, mid-epoch included) continues
exactly where it left off.

Run folder: ``config.json`` (resolved), ``metrics.jsonl``, ``last.pt``, ``best.pt``
(lowest mean validation translation error; only with validation groups, which are none by
default, as in the paper) and TensorBoard scalars when installed. A new run (not
``resume``) in an existing folder starts its metrics log afresh and replaces the
checkpoints; a resumed run must have the settings its ``config.json`` recorded (only
``epochs`` and ``max_steps`` may change, and are then updated there).

Nothing fails silently: ``sup`` refuses pairs without ground truth before the first step,
and a non-finite loss stops the run at that step (before the optimiser touches the
weights, so ``last.pt`` stays as it was). Numerics are fp32 unless ``amp`` (bf16
autocast, CUDA only). A checkpoint records the model config, the projection and normal
parameters of its training maps and each training group's fingerprint.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Sampler
from tqdm import tqdm

from deeplo.config.run import check_checkpoint_run, check_same_run
from deeplo.config.training import TrainConfig
from deeplo.geometry.rotations import pose_matrix
from deeplo.maps.projection import ProjectionParams
from deeplo.network import checkpoint
from deeplo.network.model import DeepLO
from deeplo.runtime.allocator import keep_freed_memory
from deeplo.runtime.devices import resolve_device
from deeplo.runtime.faults import stop_point
from deeplo.training import distributed
from deeplo.training.augment import augment
from deeplo.training.data import Batches, FramePairs
from deeplo.training.losses import LossBalance, supervised_terms, unsupervised_terms
from deeplo.training.run_log import RunLog
from deeplo.training.validation import evaluate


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


def train(config: TrainConfig) -> dict[str, Any]:
    """Run (or resume) training; returns the last validation metrics and the step count."""
    keep_freed_memory()
    rank, world, local_rank = distributed.distributed_env()
    device = resolve_device(config.device, local_rank)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    torch.manual_seed(config.seed)
    data = FramePairs(config.train, skips=range(1, config.skip + 1))
    val = FramePairs(config.val) if config.val else None
    if val is not None and (val.projection, val.normals) != (data.projection, data.normals):
        raise ValueError(f"validation groups use other parameters ({val.projection}) than training ({data.projection})")
    config = replace(config, model=replace(config.model, wrap=config.model.wrap and data.projection.wraps))
    run_dir = Path(config.out)
    if config.resume:
        check_same_run(run_dir, config)
    _check_supervision(data, config.mode, rank)
    trained_on = checkpoint.data_record(data.groups, data.projection, data.normals)

    model = DeepLO(config.model).to(device)
    balance = LossBalance().to(device)
    optimizer = torch.optim.Adam(
        [{"params": model.parameters()}, {"params": balance.parameters(), "weight_decay": 0.0}],
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
    )
    lr_scales = (1.0, (config.loss_weight_lr or config.lr) / config.lr)  # the network's, the loss weights'
    position = {"step": 0, "epoch": 0, "batch": 0, "best": math.inf}
    generator = torch.Generator().manual_seed(config.seed + 1_000_003 * rank)  # augmentation draws
    if config.resume:
        recorded = checkpoint.load_checkpoint(run_dir / "last.pt", config.model)
        check_checkpoint_run(recorded, run_dir)
        model.load_state_dict(recorded["model"])
        balance.load_state_dict(recorded["loss_weights"])
        optimizer.load_state_dict(recorded["optimizer"])
        position = {key: recorded[key] for key in position}
        checkpoint.restore_rng(recorded["rng"], generator)
    elif config.init_from:
        start = checkpoint.load_checkpoint(Path(config.init_from), config.model, exact=False)
        if not config.allow_other_maps:
            checkpoint.check_maps(
                start, Path(config.init_from), data.projection, data.normals, _groups_text(data.groups), transfer=True
            )
        model.load_state_dict(start["model"])
    net = (
        DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
        if world > 1
        else model
    )

    sampler = EpochSampler(len(data), config.batch_size, config.seed, rank, world)
    loader_options = {"batch_size": config.batch_size, "workers": config.workers, "pin_memory": device.type == "cuda"}
    loader = Batches(data, sampler, **loader_options)
    val_loader = Batches(val, list(range(rank, len(val), world)), **loader_options) if val else None
    log = RunLog(run_dir, config, position["step"]) if rank == 0 else None
    amp = _use_amp(config.amp, device, rank)
    schedule = LearningRate(config, sampler.batches_per_epoch())

    step, metrics = position["step"], {}
    if config.max_steps == 0 and rank == 0:  # the untrained control: the network as initialised
        checkpoint.save(
            checkpoint.training_state(model, balance, optimizer, generator, position, config, trained_on),
            run_dir / "last.pt",
        )
    for epoch in range(position["epoch"], config.epochs):
        if config.max_steps is not None and step >= config.max_steps:
            break
        start = position["batch"] if epoch == position["epoch"] else 0
        sampler.set_epoch(epoch, start)
        done = start
        net.train()
        bar = tqdm(
            total=sampler.batches_per_epoch(), initial=start, desc=f"epoch {epoch}", unit="batch", disable=rank != 0
        )
        clock, pairs = time.perf_counter(), 0
        for batch in loader:
            batch = with_targets(
                {key: value.to(device, non_blocking=True) for key, value in batch.items()}, step, config
            )
            if config.augmentation.active:
                batch = augment(batch, data.projection, config.augmentation, generator)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                t, q = net(batch["frame_t"], batch["frame_t1"])
            loss, terms = objective(t.float(), q.float(), batch, config, balance, data.projection)
            _check_finite(loss, terms, batch, data, step + 1, world, bar)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if world > 1:
                distributed.average_gradients(balance)
            for group, scale in zip(optimizer.param_groups, lr_scales, strict=True):
                group["lr"] = schedule(step) * scale
            optimizer.step()
            step, done, pairs = step + 1, done + 1, pairs + len(t) * world
            bar.update()
            stop_point("steps")
            if log is not None and (step % config.log_every == 0 or step == config.max_steps):
                rate = pairs / (time.perf_counter() - clock)
                record = {"loss": loss.item(), **{k: v.item() for k, v in terms.items()}}
                record |= {f"s_{k}": v.item() for k, v in balance.s.items()} | gradient_norms(model)
                log.write(step, {**record, "lr": schedule(step - 1), "pairs_per_s": rate, "epoch": epoch})
                bar.set_postfix(loss=f"{record['loss']:.3f}", pairs_s=f"{rate:.0f}")
                clock, pairs = time.perf_counter(), 0
            if step == config.max_steps:
                break
        bar.close()
        if done == sampler.batches_per_epoch():  # the epoch is complete
            metrics = evaluate(model, val_loader, device, amp) if val_loader is not None else {}
            position = {"step": step, "epoch": epoch + 1, "batch": 0, "best": position["best"]}
            if log is not None:
                log.write(step, {"epoch": epoch, **metrics})
            improved = bool(metrics) and metrics["val_t_err"] < position["best"]
            if improved:
                position["best"] = metrics["val_t_err"]
        else:  # stopped by max_steps mid-epoch
            position, improved = {"step": step, "epoch": epoch, "batch": done, "best": position["best"]}, False
        if rank == 0:
            state = checkpoint.training_state(model, balance, optimizer, generator, position, config, trained_on)
            checkpoint.save(state, run_dir / "last.pt")
            if improved:
                checkpoint.save(state, run_dir / "best.pt")
    if log is not None:
        log.close()
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return {"step": step, **metrics}


def gradient_norms(model: DeepLO) -> dict[str, float]:
    """The L2 norm of the last backward pass's gradient per block (``grad_vertex_net.stem``, ...,
    ``grad_pose_net.rotation``)."""
    norms: dict[str, list[Tensor]] = {}
    for name, parameter in model.named_parameters():
        if parameter.grad is not None:
            norms.setdefault("grad_" + ".".join(name.split(".")[:2]), []).append(parameter.grad.detach().pow(2).sum())
    return {block: torch.stack(squares).sum().sqrt().item() for block, squares in norms.items()}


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


# --- checks: nothing fails silently ----------------------------------------------------------


def _check_supervision(data: FramePairs, mode: str, rank: int) -> None:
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


def _check_finite(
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


def _use_amp(amp: bool, device: torch.device, rank: int) -> bool:
    """bf16 autocast with ``amp`` on CUDA; elsewhere fp32, with a warning that ``amp`` is ignored."""
    if amp and device.type != "cuda" and rank == 0:
        warnings.warn(
            f"amp is ignored on {device.type}: bfloat16 autocast runs on CUDA only (training in fp32)", stacklevel=3
        )
    return amp and device.type == "cuda"


def _groups_text(groups: list[tuple[str, str]]) -> str:
    return ", ".join(f"{url}:{name}" for url, name in groups)


FORWARD_1M = torch.tensor([[1.0, 0, 0, 1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def with_targets(batch: dict[str, Tensor], step: int, config: TrainConfig) -> dict[str, Tensor]:
    """The batch with ``supervised``, the pairs that train on ``pose``: by mode, and every pair during the warm-up,
    when the unsupervised ones get 1 m forward as their target (before augmentation, which turns it with the frames)."""
    has_gt, pose = batch["has_gt"], batch["pose"]
    supervised = {"sup": torch.ones_like(has_gt), "uns": torch.zeros_like(has_gt), "auto": has_gt}[config.mode]
    if step < config.warmup_steps and not config.init_from and not supervised.all():  # 1 m forward, no rotation
        pose = torch.where(supervised[:, None, None], pose, FORWARD_1M.to(pose))
        supervised = torch.ones_like(supervised)
    return {**batch, "pose": pose, "supervised": supervised}


def objective(
    t: Tensor,
    q: Tensor,
    batch: dict[str, Tensor],
    config: TrainConfig,
    balance: LossBalance,
    projection: ProjectionParams,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Balanced loss of a batch (`with_targets`) and its mean terms: the supervised pairs' terms, then the ICP and
    field-of-view terms of the unsupervised pairs (of every pair with ``geometry``)."""
    supervised, target = batch["supervised"], batch["pose"]
    geometric = torch.ones_like(supervised) if config.geometry else ~supervised
    terms: dict[str, Tensor] = {}
    if supervised.any():
        terms |= supervised_terms(t[supervised], q[supervised], target[supervised], config.rotation_loss)
    if geometric.any():
        frame_t, frame_t1 = batch["frame_t"][geometric], batch["frame_t1"][geometric]
        pose = pose_matrix(t[geometric], q[geometric])
        terms |= unsupervised_terms(
            frame_t[:, :3],
            frame_t[:, 3:],
            frame_t1[:, :3],
            pose,
            projection,
            config.max_distance,
            truncate=config.icp_truncate,
            fov=config.fov_loss,
        )
    terms = {name: value.mean() for name, value in terms.items()}
    return balance(terms), terms
