"""A training run's settings as plain data (no torch here): `TrainConfig`, with `ModelConfig` and `Augmentation`.

Each setting is a `deeplo.config.settings.setting` field: its type, range, choices, default and help live here once,
and `pipe train`'s options, the catalog's recipes (`deeplo.io.catalog`) and the checks of every value derive from them.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

from deeplo.config.model import ModelConfig
from deeplo.config.settings import check, setting, specified
from deeplo.runtime.devices import check_device

MODES = ("sup", "uns", "auto")
FINETUNE = "finetune"  # a recipe's section for runs that start from a checkpoint (--init-from)
SCHEDULES = ("step", "cosine")
DEFAULT_RECIPE = "deeplo"  # `pipe train`'s recipe: deeplo's network and losses (these defaults), the paper's optimiser


@dataclass(frozen=True)
class Augmentation:
    """Which transformations to draw (`deeplo.training.augment`): each with probability 1/2, the turns of both frames
    (``yaw_deg``) and of the second frame alone (``turn_deg``) uniform in +- that many degrees, the scale of the
    scene (``scale``) log-uniform in ``[1 / (1 + scale), 1 + scale]`` (0: off). None by default."""

    reverse: bool = setting(False, "Augment: half the pairs reversed in time (inverse pose).")
    mirror: bool = setting(False, "Augment: half the pairs mirrored left-right (pose mirrored).")
    yaw_deg: float = setting(
        0.0,
        "Augment: both frames turned about the vertical by up to this many degrees (whole pixels; 360 deg images).",
        low=0,
        high=180,
    )
    turn_deg: float = setting(
        0.0,
        "Augment: the second frame alone turned about the vertical by up to this many degrees (another yaw motion).",
        low=0,
        high=180,
    )
    scale: float = setting(
        0.0,
        "Augment: half the pairs' scenes (and translation) scaled by 1/(1+F)..1+F, log-uniform.",
        low=0,
        high=10,
    )

    def __post_init__(self) -> None:
        check(self)

    @property
    def active(self) -> bool:
        return self.reverse or self.mirror or self.yaw_deg > 0 or self.turn_deg > 0 or self.scale > 0


@dataclass
class TrainConfig:
    """Every setting of a run; the paper's optimiser and schedule are the defaults, deeplo's network and losses too."""

    train: list[tuple[str, str]]  # (store url, group) of the training pairs
    val: list[tuple[str, str]] = field(default_factory=list)  # validation groups (pairs with ground truth)
    out: str = "runs/deeplo"
    mode: str = setting(
        "sup",
        "sup: ground truth; uns: the unsupervised loss; auto: per pair, by ground truth.",
        choices=MODES,
        recipe=False,
    )
    recipe: str = setting(
        DEFAULT_RECIPE,
        "Named settings from the catalog (paper, deeplo, quick: deeplo's for CPU budgets); flags override them.",
        recipe=False,
    )
    epochs: int = setting(100, "Epochs.", low=1, high=1_000_000)
    batch_size: int = setting(8, "Pairs a step (per process).", low=1, high=65536)
    lr: float = setting(1e-4, "Peak learning rate.", low=0, low_open=True, high=1.0)
    betas: tuple[float, float] = setting((0.9, 0.99), "Adam's betas, e.g. 0.9,0.99.", low=0, high=1)
    weight_decay: float = setting(1e-5, "Adam's weight decay (not on the loss weights).", low=0, high=1.0)
    schedule: str = setting(
        "step",
        "step: x --lr-gamma every --lr-step-epochs (the paper); cosine: to zero over the run "
        "(--max-steps or --epochs).",
        choices=SCHEDULES,
    )
    lr_step_epochs: int = setting(
        20, "step schedule: multiply the learning rate by --lr-gamma every this many epochs.", low=1, high=1_000_000
    )
    lr_gamma: float = setting(0.5, "step schedule: the factor of each step.", low=0, low_open=True, high=1.0)
    lr_warmup_steps: int = setting(0, "Linear learning-rate ramp over the first steps.", low=0, high=10_000_000)
    loss_weight_lr: float | None = setting(
        None,
        "Peak learning rate of the learned loss weights s, on the same schedule (default: --lr).",
        low=0,
        low_open=True,
        high=1.0,
    )
    warmup_steps: int = setting(
        20,
        "uns/auto from scratch: first steps towards a fixed 1 m forward motion (skipped with --init-from).",
        low=0,
        high=10_000_000,
    )
    rotation_loss: str = setting(
        "euler",
        "Supervised rotation term: L1 on Euler angles (the paper) or on quaternions.",
        choices=("euler", "quaternion"),
    )
    max_distance: float = setting(
        1.0,
        "Association gate of the ICP loss (m); the field-of-view term's margin with --fov-loss gated.",
        low=0,
        low_open=True,
        high=1e4,
    )
    icp_truncate: bool = setting(
        True,
        "ICP mean: a rejected pair counts as the gate; off: the mean over kept pairs (the paper's wording).",
    )
    icp_kernel: str = setting(
        "l1",
        "ICP residuals' cost: l1 or geman-mcclure, r^2/(r^2+c^2), c = --icp-scale.",
        choices=("l1", "geman-mcclure"),
    )
    icp_bilinear: bool = setting(
        False,
        "ICP target: the blend of the four nearest pixels (off: the pixel hit).",
    )
    icp_scale: float = setting(0.02, "Geman-McClure scale c (m).", low=0, low_open=True, high=10.0)
    fov_loss: str = setting(
        "gated",
        "Field-of-view term: gated: smooth; step: the paper's Heaviside count (no gradient).",
        choices=("gated", "step"),
    )
    geometry: bool = setting(
        False,
        "sup/auto: the supervised pairs also train on the unsupervised loss (ICP and field of view), balanced with it.",
    )
    skip: int = setting(1, "Frame skipping: pairs (t, t+k) for k = 1..SKIP.", low=1, high=1000)
    workers: int = setting(
        2,
        "Threads reading batches ahead (0: each batch is read when the step needs it).",
        low=0,
        high=256,
        recipe=False,
    )
    device: str = setting(
        "auto",
        "Where to train: auto (CUDA when present), cpu, cuda (torchrun: each rank's GPU) or cuda:N.",
        recipe=False,
    )
    amp: bool = setting(
        False, "bfloat16 autocast, CUDA only (ignored with a warning elsewhere). Off: fp32, as the paper."
    )
    seed: int = setting(0, "Seed of the weights, the batch order and the augmentation.", recipe=False)
    resume: bool = setting(
        False,
        "Continue the run in --out from its last.pt, with its settings (--epochs and --max-steps may change).",
        recipe=False,
    )
    init_from: str | None = (
        None  # checkpoint to take the weights from (transfer learning; resume reads last.pt instead)
    )
    allow_other_maps: bool = setting(
        False,
        "With --init-from: accept a checkpoint of maps with other normal parameters.",
        recipe=False,
    )
    max_steps: int | None = setting(
        None,
        "Stop after this many optimiser steps in all (0: save the network as initialised, the untrained control).",
        low=0,
        high=1_000_000_000,
        recipe=False,
    )
    log_every: int = setting(10, "Log the training loss every this many steps.", low=1, high=1_000_000, recipe=False)
    augmentation: Augmentation = field(default_factory=Augmentation)
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        check(self)
        check_device(self.device)

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps({**asdict(self), "model": self.model.as_dict()}))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The config `as_dict` wrote (a run's ``config.json``)."""
        values = {**values, **{key: [tuple(g) for g in values.get(key, [])] for key in ("train", "val")}}
        return cls(
            **{
                **values,
                "model": ModelConfig(**values["model"]) if "model" in values else ModelConfig(),
                "augmentation": Augmentation(**values.get("augmentation", {})),
            }
        )


SETTINGS = {
    f.name: cls for cls in (TrainConfig, Augmentation, ModelConfig) for f in specified(cls)
}  # name -> its class
"""Every setting of a run by its (unique) name: `pipe train`'s options and the keys of a catalog recipe."""
RECIPE_KEYS = tuple(name for name, cls in SETTINGS.items() if cls.__dataclass_fields__[name].metadata["spec"].recipe)
