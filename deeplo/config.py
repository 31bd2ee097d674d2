"""The settings the command line shows, as plain data: no torch, scipy or matplotlib here.

`pipe STAGE --help` builds its options from these (`pipelines.cli`), so they live apart from
the code that uses them: `TrainConfig` (with `ModelConfig` and `Augmentation`) for `deeplo.train`,
the named alignments of `deeplo.evaluate`, the baselines of `deeplo.baselines` and the axes and
default sweep of `deeplo.landscape`. Those modules re-export them.

Each setting of a run is a `deeplo.settings.setting` field: its type, range, choices, default and help
live here once, and `pipe train`'s options, the catalog's recipes (`deeplo.catalog`) and the checks of
every value are derived from them.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

from deeplo.devices import check_device
from deeplo.settings import check, setting, specified

MODES = ("sup", "uns", "auto")
FINETUNE = "finetune"  # a recipe's section for runs that start from a checkpoint (--init-from)
SCHEDULES = ("step", "cosine")
DEFAULT_RECIPE = "deeplo"  # `pipe train`'s recipe: deeplo's network and losses (these defaults), the paper's optimiser
ALIGNMENTS = ("none", "se3", "sim3", "posyaw")
BASELINES = ("identity", "constant-velocity", "stereo-vo", "kiss-icp", "alignment")
AXES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw")
DEFAULT_RANGE = (0.5, 0.5, 0.5, 2.0, 2.0, 2.0)  # +- m, m, m, deg, deg, deg
DEFAULT_STEP = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05)
DEFAULT_SLICES = (("dx", "dy"), ("dpitch", "dyaw"))


@dataclass(frozen=True)
class ModelConfig:
    """The network (`deeplo.model`): width and depth, its inputs, heads, normalisation, padding and alignment."""

    width: int = setting(32, "Channels of the first network stage; doubled at every later stage.", low=1, high=1024)
    blocks: tuple[int, ...] = setting(
        (1, 1, 1, 1), "Basic blocks per stage (each later stage halves H and W), e.g. 1,1,1,1.", low=1, high=64
    )
    feature: int = setting(1024, "Channels of each sub-network's pooled feature.", low=1, high=65536)
    hidden: int = setting(512, "PoseNet hidden units.", low=1, high=65536)
    validity: bool = setting(True, "Input: the validity masks of both frames as extra channels (the paper: off).")
    wrap: bool = setting(
        True, "Circular padding in azimuth for 360 deg images (off: zero padding; off anyway for narrower images)."
    )
    vertex_scale: float = setting(
        10.0, "Metres per network input unit of the vertex maps.", low=0, low_open=True, high=1e4
    )
    difference: bool = setting(
        True,
        "Input: the per-pixel change between the two frames (vertex in metres, clipped; normals) (the paper: off).",
    )
    difference_clip: float = setting(5.0, "Clip of the vertex change input (m).", low=0, low_open=True, high=1e4)
    match_columns: int = setting(
        12,
        "Input: VertexNet also sees how well the ranges match at column shifts up to +-this many (0: off, the paper).",
        low=0,
        high=360,
    )
    match_step: int = setting(1, "Columns between two match shifts (1: every half degree of turn).", low=1, high=360)
    match_tolerance: float = setting(
        0.02, "Relative range difference of a good column match.", low=0, low_open=True, high=1.0
    )
    align: bool = setting(
        False,
        "Turn frame t+1 first by the whole-column shift where the two range images match best; the network "
        "predicts the rest (360 deg images, needs --match-columns).",
    )
    align_far: float = setting(
        0.0,
        "--align: match only frame t's pixels beyond this range (m), weighted by cos^2 of their azimuth: those "
        "whose bearing the sensor's own forward motion changes least (0: every pixel alike).",
        low=0,
        high=1e4,
    )
    align_motion: float = setting(
        0.0,
        "--align with --align-far: the far points are first moved by each forward step up to +-this many "
        "metres (every 0.25 m) and the best step's match chooses the turn, both then refined to a fraction of "
        "a column and centimetres (0: no move).",
        low=0,
        high=100,
    )
    align_columns: int = setting(
        0, "--align: the turns tried, in columns either way (0: those of --match-columns).", low=0, high=360
    )
    align_forward: bool = setting(
        False,
        "--align with --align-motion: the network sees frame t from the best forward step ahead (along "
        "the chord of the turn) and predicts the rest of the translation (the pose's is the chord's plus "
        "the network's).",
    )
    align_level: bool = setting(
        False,
        "--align: frame t+1 is also tilted onto frame t by their ground planes: the roll and pitch "
        "of the motion (docs/robotcar.md).",
    )
    norm: str = setting("batch", "Normalisation in the residual blocks.", choices=("batch", "group"))
    normal_norm: str = setting(
        "", "NormalNet's normalisation where it differs from --norm (empty: --norm).", choices=("", "batch", "group")
    )
    groups: int = setting(8, "GroupNorm groups (--norm group); must divide --width.", low=1, high=1024)
    heads: str = setting(
        "split",
        "split: translation from VertexNet, rotation from NormalNet (+ VertexNet's feature, no gradient); "
        "shared: the paper's sum of the two features into both heads.",
        choices=("shared", "split"),
    )

    def __post_init__(self) -> None:
        check(self)
        if self.width % self.groups:
            raise ValueError(f"model width {self.width} must be divisible by groups {self.groups}")
        if self.align_forward and not self.align_motion:
            raise ValueError("--align-forward needs --align-motion (the forward steps to try)")
        if self.align_level and not self.align:
            raise ValueError("--align-level needs --align")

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
        "Augment: half the pairs' scenes scaled about the sensor by 1/(1+F)..1+F, log-uniform (the translation with "
        "them).",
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
        "Named settings from the catalog's recipes (paper: the paper's method; deeplo: deeplo's; quick: "
        "deeplo's for short CPU budgets); flags override them.",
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
        "ICP mean: a rejected association counts as the gate (truncated L1); off: the mean over the kept "
        "pairs only (the paper's wording).",
    )
    fov_loss: str = setting(
        "gated",
        "Field-of-view term: gated: tanh of the distance (m) beyond the image past the gate (smooth); "
        "step: the share of points outside, the paper's Heaviside count (no gradient).",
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
        "Continue the run in --out from its last.pt, with its recorded settings (only --epochs and --max-steps "
        "may change).",
        recipe=False,
    )
    init_from: str | None = (
        None  # checkpoint to take the weights from (transfer learning; resume reads last.pt instead)
    )
    allow_other_maps: bool = setting(
        False,
        "With --init-from: accept a checkpoint trained on maps of other normal parameters (a "
        "change of projection alone, e.g. KITTI -> Oxford, is stated and accepted).",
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
                "model": ModelConfig.recorded(values["model"]) if "model" in values else ModelConfig(),
                "augmentation": Augmentation(**values.get("augmentation", {})),
            }
        )


SETTINGS = {
    f.name: cls for cls in (TrainConfig, Augmentation, ModelConfig) for f in specified(cls)
}  # name -> its class
"""Every setting of a run by its (unique) name: `pipe train`'s options and the keys of a catalog recipe."""
RECIPE_KEYS = tuple(name for name, cls in SETTINGS.items() if cls.__dataclass_fields__[name].metadata["spec"].recipe)
