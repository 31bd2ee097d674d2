"""The network's settings (`deeplo.network.model`): width and depth, inputs, heads, normalisation, padding,
alignment."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from deeplo.config.settings import check, setting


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
        "Turn frame t+1 first by the column shift where the range images match best (needs --match-columns).",
    )
    align_far: float = setting(
        0.0,
        "--align: match only frame t's pixels beyond this range (m), weighted by cos^2 of azimuth (0: all).",
        low=0,
        high=1e4,
    )
    align_motion: float = setting(
        0.0,
        "--align-far: far points first moved by each forward step up to +-this many m (0: off).",
        low=0,
        high=100,
    )
    align_columns: int = setting(
        0, "--align: the turns tried, in columns either way (0: those of --match-columns).", low=0, high=360
    )
    align_forward: bool = setting(
        False,
        "--align-motion: the network sees frame t from the best forward step and predicts the rest.",
    )
    align_level: bool = setting(
        False,
        "--align: frame t+1 is also tilted onto frame t by their ground planes (roll and pitch).",
    )
    align_turn: bool = setting(
        False,
        "--align-level: the rotation is the alignment's alone (turn and tilt); the network predicts the translation.",
    )
    plane_step: bool = setting(
        False,
        "--align-forward: two point-to-plane steps read the rest of the translation and turn, pixels weighted by "
        "WeightNet.",
    )
    plane_width: int = setting(16, "--plane-step: WeightNet's channels.", low=1, high=1024)
    norm: str = setting("batch", "Normalisation in the residual blocks.", choices=("batch", "group"))
    normal_norm: str = setting(
        "", "NormalNet's normalisation where it differs from --norm (empty: --norm).", choices=("", "batch", "group")
    )
    groups: int = setting(8, "GroupNorm groups (--norm group); must divide --width.", low=1, high=1024)
    heads: str = setting(
        "split",
        "split: translation from VertexNet, rotation from NormalNet; shared: the paper's sum into both heads.",
        choices=("shared", "split"),
    )

    def __post_init__(self) -> None:
        check(self)
        if self.width % self.groups:
            raise ValueError(f"model width {self.width} must be divisible by groups {self.groups}")
        if self.align_forward and not self.align_motion:
            raise ValueError("--align-forward needs --align-motion (the forward steps to try)")
        if self.plane_step and not (self.align and self.align_forward):
            raise ValueError("--plane-step needs --align and --align-forward (or --no-plane-step too)")
        if self.align_level and not self.align:
            raise ValueError("--align-level needs --align (or --no-align-level too)")
        if self.align_turn and not self.align_level:
            raise ValueError("--align-turn needs --align-level, the ground's roll and pitch (or --no-align-turn too)")

    def as_dict(self) -> dict:
        return {**asdict(self), "blocks": list(self.blocks)}
