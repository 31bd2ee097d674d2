"""The settings the command line shows, as plain data: no torch, scipy or matplotlib here.

`pipe STAGE --help` builds its options from these (`pipelines.cli`), so they live apart from
the code that uses them: `TrainConfig` (with `ModelConfig` and `Augmentation`) for `deeplo.train`,
the named alignments of `deeplo.evaluate`, the baselines of `deeplo.baselines` and the axes and
default sweep of `deeplo.landscape`. Those modules re-export them.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

MODES = ("sup", "uns", "auto")
SCHEDULES = ("step", "cosine")
ALIGNMENTS = ("none", "se3", "sim3", "posyaw")
BASELINES = ("identity", "constant-velocity", "stereo-vo", "kiss-icp")
AXES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw")
DEFAULT_RANGE = (0.5, 0.5, 0.5, 2.0, 2.0, 2.0)  # +- m, m, m, deg, deg, deg
DEFAULT_STEP = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05)
DEFAULT_SLICES = (("dx", "dy"), ("dpitch", "dyaw"))


@dataclass(frozen=True)
class ModelConfig:
    """Width and depth of the network."""

    width: int = 32  # channels of the first stage; doubled at every later stage
    blocks: tuple[int, ...] = (1, 1, 1, 1)  # basic blocks per stage (each later stage halves H and W)
    feature: int = 1024  # channels of each sub-network's pooled feature
    hidden: int = 512  # PoseNet hidden units
    validity: bool = True  # add the validity masks of both frames as input channels
    wrap: bool = True  # circular padding in azimuth (360 deg images)
    vertex_scale: float = 10.0  # metres per network input unit
    difference: bool = True  # add the per-pixel change between the two frames (vertex in metres, clipped) as input
    difference_clip: float = 5.0  # metres
    match_columns: int = 12  # VertexNet also sees how well the ranges match at column shifts of up to +-this many
    match_step: int = 1  # columns between two shifts (1: every half degree of turn)
    match_tolerance: float = 0.02  # relative range difference of a good match
    align: bool = False  # turn frame t+1 first by the column shift (of those) where the ranges match best (360 deg images)
    align_far: float = 0.0  # align on frame t's pixels beyond this range (m), weighted by cos^2 of azimuth (0: all alike)
    norm: str = "batch"  # batch | group
    normal_norm: str = ""  # NormalNet's normalisation where it differs from ``norm`` (batch | group)
    groups: int = 8  # GroupNorm groups (norm="group")
    heads: str = "split"  # split: translation from VertexNet, rotation from NormalNet (+ VertexNet's feature, no gradient); shared: the paper's sum

    def __post_init__(self) -> None:
        object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))
        if not {self.norm, self.normal_norm or self.norm} <= {"batch", "group"} or self.heads not in ("shared", "split") or self.width % self.groups or not self.blocks or min(self.blocks) < 1:
            raise ValueError(f"model config needs norm batch or group, width divisible by groups and >= 1 block per stage, got {self}")

    def as_dict(self) -> dict:
        return {**asdict(self), "blocks": list(self.blocks)}

    @classmethod
    def recorded(cls, values: dict[str, Any]) -> ModelConfig:
        """The config a checkpoint or ``config.json`` recorded; one from before ``heads`` existed had the paper's sum,
        one that does not name ``match_step`` the step of 2 columns of that time."""
        return cls(**{"heads": "shared", "match_step": 2, **values})


@dataclass(frozen=True)
class Augmentation:
    """Which transformations to draw (`deeplo.augment`): each with probability 1/2, the turns of both frames
    (``yaw_deg``) and of the second frame alone (``turn_deg``) uniform in +- that many degrees, the scale of the
    scene (``scale``) log-uniform in ``[1 / (1 + scale), 1 + scale]`` (0: off). None by default."""

    reverse: bool = False
    mirror: bool = False
    yaw_deg: float = 0.0
    turn_deg: float = 0.0
    scale: float = 0.0

    @property
    def active(self) -> bool:
        return self.reverse or self.mirror or self.yaw_deg > 0 or self.turn_deg > 0 or self.scale > 0


@dataclass
class TrainConfig:
    """Every setting of a run; the paper's optimiser and schedule are the defaults."""

    train: list[tuple[str, str]]  # (store url, group) of the training pairs
    val: list[tuple[str, str]] = field(default_factory=list)  # validation groups (pairs with ground truth)
    out: str = "runs/deeplo"
    mode: str = "sup"  # sup | uns | auto
    recipe: str = "paper"  # the catalog recipe the settings came from (`pipe train --recipe`); paper: these defaults
    epochs: int = 100
    batch_size: int = 8
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.99)
    weight_decay: float = 1e-5
    schedule: str = "step"  # step: x lr_gamma every lr_step_epochs (the paper); cosine: to 0 over the run
    lr_step_epochs: int = 20
    lr_gamma: float = 0.5
    lr_warmup_steps: int = 0  # linear ramp of the learning rate over the first steps
    loss_weight_lr: float | None = None  # peak learning rate of the learned loss weights s (None: lr), same schedule
    warmup_steps: int = 20  # uns/auto from scratch: steps towards a 1 m forward motion first
    rotation_loss: str = "euler"  # euler | quaternion
    max_distance: float = 1.0  # m, projective association gate of L_icp
    geometry: bool = False  # supervised pairs also train on the unsupervised objective (L_icp, L_fov)
    skip: int = 1  # pairs (t, t+k) for k = 1..skip
    workers: int = 2  # threads reading batches ahead (`deeplo.data.Batches`)
    device: str = "auto"  # auto | cpu | cuda
    amp: bool = False  # bfloat16 autocast, on CUDA only (fp32 otherwise, as the paper)
    seed: int = 0
    resume: bool = False  # continue the run in out from its last.pt, with the settings its config.json recorded
    init_from: str | None = None  # checkpoint to take the weights from (transfer learning; resume reads last.pt instead)
    allow_other_maps: bool = False  # init_from a checkpoint trained on maps of other projection/normal parameters
    max_steps: int | None = None
    log_every: int = 10
    augmentation: Augmentation = field(default_factory=Augmentation)
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")

    def as_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps({**asdict(self), "model": self.model.as_dict()}))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """The config `as_dict` wrote (a run's ``config.json``)."""
        values = {**values, **{key: [tuple(g) for g in values.get(key, [])] for key in ("train", "val")}}
        if "betas" in values:
            values["betas"] = tuple(values["betas"])
        return cls(**{**values, "model": ModelConfig.recorded(values["model"]) if "model" in values else ModelConfig(),
                      "augmentation": Augmentation(**values.get("augmentation", {}))})
