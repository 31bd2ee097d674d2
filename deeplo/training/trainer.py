"""The lean DeepLO trainer: config values, one loop (forward, loss, backward, step), one checkpoint dict.

Modes: ``sup`` trains every pair on ground truth, ``uns`` on the unsupervised loss,
``auto`` per pair (supervised where ground truth exists, unsupervised elsewhere).
In ``uns``/``auto`` the first ``warmup_steps`` steps train the unsupervised pairs
towards a fixed 1 m forward motion with the supervised loss (the paper's start from
scratch; a run with ``init_from`` starts from its checkpoint's motion instead).
`train` starts the run (`start_run`), then trains each epoch (`train_epoch`), validates it (`validate`) and saves
the checkpoints (`save_checkpoints`). Each step (`train_step`): targets (`with_targets`), exact augmentation
(`deeplo.training.augment`), forward, loss (`objective`), finiteness check (`deeplo.training.checks`), backward,
learning rate of the step (`deeplo.training.schedule.LearningRate`: the paper's x0.5 steps or a cosine, after an
optional linear ramp), optimiser step.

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
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel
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
from deeplo.training.checks import check_finite, check_supervision, groups_text, use_amp
from deeplo.training.data import Batches, FramePairs
from deeplo.training.losses import LossBalance, supervised_terms, unsupervised_terms
from deeplo.training.run_log import RunLog
from deeplo.training.schedule import EpochSampler, LearningRate
from deeplo.training.validation import evaluate


def train(config: TrainConfig) -> dict[str, Any]:
    """Run (or resume) training; returns the last validation metrics and the step count."""
    run, position = start_run(config)
    metrics: dict[str, float] = {}
    if run.config.max_steps == 0 and run.rank == 0:  # the untrained control: the network as initialised
        save_checkpoints(run, position, improved=False)
    for epoch in range(position.epoch, run.config.epochs):
        if run.config.max_steps is not None and position.step >= run.config.max_steps:
            break
        start = position.batch if epoch == position.epoch else 0
        step, done = train_epoch(run, epoch, position.step, start)
        improved = False
        if done == run.sampler.batches_per_epoch():  # the epoch is complete
            metrics = validate(run, epoch, step)
            improved = bool(metrics) and metrics["val_t_err"] < position.best
            position = Position(step, epoch + 1, 0, metrics["val_t_err"] if improved else position.best)
        else:  # stopped by max_steps mid-epoch
            position = Position(step, epoch, done, position.best)
        if run.rank == 0:
            save_checkpoints(run, position, improved)
    finish_run(run)
    return {"step": position.step, **metrics}


@dataclass(frozen=True)
class Position:
    """Where a run stands: the steps taken, the epoch and the batch in it to go on from, and the lowest mean validation
    translation error of a finished epoch."""

    step: int = 0
    epoch: int = 0
    batch: int = 0
    best: float = math.inf


@dataclass(frozen=True)
class Run:
    """What a training run works with: its settings and processes, data, network and optimiser, loaders and log."""

    config: TrainConfig  # as resolved: the network wraps around only where the maps do
    rank: int
    world: int
    device: torch.device
    data: FramePairs
    trained_on: dict[str, Any]  # the checkpoint's record of the training maps and groups
    model: DeepLO
    net: nn.Module  # the model, or its DistributedDataParallel wrapper
    balance: LossBalance
    optimizer: torch.optim.Optimizer
    generator: torch.Generator  # augmentation draws
    sampler: EpochSampler
    loader: Batches
    val_loader: Batches | None
    log: RunLog | None  # rank 0's
    amp: bool
    schedule: LearningRate


def start_run(config: TrainConfig) -> tuple[Run, Position]:
    """The run of ``config`` and where it starts: processes, device, checked data, network, loss weights and optimiser
    (resumed from ``last.pt`` or started from ``init_from``), loaders, log and learning rate."""
    keep_freed_memory()
    rank, world, local_rank = distributed.distributed_env()
    device = resolve_device(config.device, local_rank)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    torch.manual_seed(config.seed)
    data, val, config = training_data(config, rank)
    trained_on = checkpoint.data_record(data.groups, data.projection, data.normals)
    model, balance = DeepLO(config.model).to(device), LossBalance().to(device)
    optimizer = torch.optim.Adam(
        [{"params": model.parameters()}, {"params": balance.parameters(), "weight_decay": 0.0}],
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
    )
    generator = torch.Generator().manual_seed(config.seed + 1_000_003 * rank)
    position = Position()
    if config.resume:
        position = resume(config, model, balance, optimizer, generator)
    elif config.init_from:
        start_from(config, data, model)
    net = (
        DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
        if world > 1
        else model
    )
    sampler = EpochSampler(len(data), config.batch_size, config.seed, rank, world)
    options = {"batch_size": config.batch_size, "workers": config.workers, "pin_memory": device.type == "cuda"}
    loader = Batches(data, sampler, **options)
    val_loader = Batches(val, list(range(rank, len(val), world)), **options) if val else None
    log = RunLog(Path(config.out), config, position.step) if rank == 0 else None
    amp = use_amp(config.amp, device, rank)
    schedule = LearningRate(config, sampler.batches_per_epoch())
    return Run(
        config, rank, world, device, data, trained_on, model, net, balance, optimizer, generator, sampler, loader,
        val_loader, log, amp, schedule,
    ), position  # fmt: skip


def training_data(config: TrainConfig, rank: int) -> tuple[FramePairs, FramePairs | None, TrainConfig]:
    """The training and validation pairs, checked (the same maps; ground truth for ``sup``; a resumed run's settings
    as recorded), and the config resolved for them (the network wraps around only where the maps do)."""
    data = FramePairs(config.train, skips=range(1, config.skip + 1))
    val = FramePairs(config.val) if config.val else None
    if val is not None and (val.projection, val.normals) != (data.projection, data.normals):
        raise ValueError(f"validation groups use other parameters ({val.projection}) than training ({data.projection})")
    config = replace(config, model=replace(config.model, wrap=config.model.wrap and data.projection.wraps))
    if config.resume:
        check_same_run(Path(config.out), config)
    check_supervision(data, config.mode, rank)
    return data, val, config


def resume(
    config: TrainConfig,
    model: DeepLO,
    balance: LossBalance,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
) -> Position:
    """Load the run's ``last.pt`` into the network, the loss weights, the optimiser and the random generators; return
    its position."""
    run_dir = Path(config.out)
    recorded = checkpoint.load_checkpoint(run_dir / "last.pt", config.model)
    check_checkpoint_run(recorded, run_dir)
    model.load_state_dict(recorded["model"])
    balance.load_state_dict(recorded["loss_weights"])
    optimizer.load_state_dict(recorded["optimizer"])
    position = Position(**{field.name: recorded[field.name] for field in fields(Position)})
    checkpoint.restore_rng(recorded["rng"], generator)
    return position


def start_from(config: TrainConfig, data: FramePairs, model: DeepLO) -> None:
    """Load the weights of ``config.init_from`` into the network; its training maps must be the data's (a change of
    projection is stated) unless ``allow_other_maps``."""
    path = Path(config.init_from)
    start = checkpoint.load_checkpoint(path, config.model, exact=False)
    if not config.allow_other_maps:
        checkpoint.check_maps(start, path, data.projection, data.normals, groups_text(data.groups), transfer=True)
    if start.get("left_out"):
        print(f"init_from: {path}: weights of modules this network lacks are left out: {', '.join(start['left_out'])}")
    if start.get("fresh"):
        print(f"init_from: {path}: modules the checkpoint lacks start as initialised: {', '.join(start['fresh'])}")
    model.load_state_dict(start["model"], strict=not start.get("fresh"))


def train_epoch(run: Run, epoch: int, step: int, start: int) -> tuple[int, int]:
    """Train on ``epoch``'s batches from batch ``start`` to its end, or to ``max_steps``, logging every ``log_every``
    steps; return the step count and the batches of the epoch done."""
    run.sampler.set_epoch(epoch, start)
    done = start
    run.net.train()
    bar = tqdm(
        total=run.sampler.batches_per_epoch(), initial=start, desc=f"epoch {epoch}", unit="batch", disable=run.rank != 0
    )
    clock, pairs = time.perf_counter(), 0
    for batch in run.loader:
        loss, terms, size = train_step(run, batch, step, bar)
        step, done, pairs = step + 1, done + 1, pairs + size * run.world
        bar.update()
        stop_point("steps")
        if run.log is not None and (step % run.config.log_every == 0 or step == run.config.max_steps):
            log_step(run, step, epoch, loss, terms, pairs / (time.perf_counter() - clock), bar)
            clock, pairs = time.perf_counter(), 0
        if step == run.config.max_steps:
            break
    bar.close()
    return step, done


def train_step(run: Run, batch: dict[str, Tensor], step: int, bar: tqdm) -> tuple[Tensor, dict[str, Tensor], int]:
    """One optimiser step: targets, augmentation, forward, loss, finiteness check, backward, learning rate, step.
    Returns the loss, its terms and the batch's pair count."""
    batch = with_targets(
        {key: value.to(run.device, non_blocking=True) for key, value in batch.items()}, step, run.config
    )
    if run.config.augmentation.active:
        batch = augment(batch, run.data.projection, run.config.augmentation, run.generator)
    with torch.autocast(run.device.type, dtype=torch.bfloat16, enabled=run.amp):
        t, q = run.net(batch["frame_t"], batch["frame_t1"])
    loss, terms = objective(t.float(), q.float(), batch, run.config, run.balance, run.data.projection)
    check_finite(loss, terms, batch, run.data, step + 1, run.world, bar)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if run.world > 1:
        distributed.average_gradients(run.balance)
    set_learning_rate(run, step)
    run.optimizer.step()
    return loss, terms, len(t)


def set_learning_rate(run: Run, step: int) -> None:
    """The step's learning rate (`LearningRate`) for the network, and for the loss weights scaled by their own peak
    rate (``loss_weight_lr``, default: ``lr``)."""
    scales = (1.0, (run.config.loss_weight_lr or run.config.lr) / run.config.lr)  # the network's, the loss weights'
    for group, scale in zip(run.optimizer.param_groups, scales, strict=True):
        group["lr"] = run.schedule(step) * scale


def log_step(run: Run, step: int, epoch: int, loss: Tensor, terms: dict[str, Tensor], rate: float, bar: tqdm) -> None:
    """Log the step's loss and terms, the loss weights, the gradient norms, the learning rate and the pairs/s
    (``rate``); show the loss on the progress bar."""
    record = {"loss": loss.item(), **{k: v.item() for k, v in terms.items()}}
    record |= {f"s_{k}": v.item() for k, v in run.balance.s.items()} | gradient_norms(run.model)
    run.log.write(step, {**record, "lr": run.schedule(step - 1), "pairs_per_s": rate, "epoch": epoch})
    bar.set_postfix(loss=f"{record['loss']:.3f}", pairs_s=f"{rate:.0f}")


def validate(run: Run, epoch: int, step: int) -> dict[str, float]:
    """The validation metrics at the end of ``epoch`` (none without validation groups), logged."""
    metrics = evaluate(run.model, run.val_loader, run.device, run.amp) if run.val_loader is not None else {}
    if run.log is not None:
        run.log.write(step, {"epoch": epoch, **metrics})
    return metrics


def save_checkpoints(run: Run, position: Position, improved: bool) -> None:
    """Save ``last.pt`` at ``position`` and, where the validation error ``improved``, ``best.pt``."""
    state = checkpoint.training_state(
        run.model, run.balance, run.optimizer, run.generator, asdict(position), run.config, run.trained_on
    )
    checkpoint.save(state, Path(run.config.out) / "last.pt")
    if improved:
        checkpoint.save(state, Path(run.config.out) / "best.pt")


def finish_run(run: Run) -> None:
    """Close the log and, with several processes, wait for all of them and end the process group."""
    if run.log is not None:
        run.log.close()
    if run.world > 1:
        dist.barrier()
        dist.destroy_process_group()


def gradient_norms(model: DeepLO) -> dict[str, float]:
    """The L2 norm of the last backward pass's gradient per block (``grad_vertex_net.stem``, ...,
    ``grad_pose_net.rotation``)."""
    norms: dict[str, list[Tensor]] = {}
    for name, parameter in model.named_parameters():
        if parameter.grad is not None:
            norms.setdefault("grad_" + ".".join(name.split(".")[:2]), []).append(parameter.grad.detach().pow(2).sum())
    return {block: torch.stack(squares).sum().sqrt().item() for block, squares in norms.items()}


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
            kernel=config.icp_kernel,
            scale=config.icp_scale,
            bilinear=config.icp_bilinear,
        )
    terms = {name: value.mean() for name, value in terms.items()}
    return balance(terms), terms
