"""The DeepLO network (paper Sec. III-B): VertexNet + NormalNet -> features -> PoseNet.

VertexNet sees the vertex maps of both frames, NormalNet their normal maps; each
is a fully convolutional residual network (ResNet basic blocks) ending in a
global average pool of ``feature`` channels. With ``heads="shared"`` (the paper) the two
features are summed and the fully connected PoseNet predicts the translation (metres) and a
unit quaternion in separate heads from the sum.

Split heads (``heads="split"``, the default): the translation head reads VertexNet's feature
and the rotation head NormalNet's plus VertexNet's without its gradient, each through its own
hidden layer, so VertexNet trains for the translation and NormalNet for the rotation; NormalNet
then sees every input, VertexNet's channels (vertices, their change, the column matches) next to
its normals. docs/paper-recipe.md lists every departure from the paper; benchmarks/ablate.py measures each.

Conventions:
- Quaternions are scalar-first ``(w, x, y, z)`` everywhere in deeplo's torch code
  (scipy: ``Rotation.from_quat(q, scalar_first=True)``).
- The pose is ``T_t_t1``: it maps points of frame t+1 into frame t.
- A frame is the 6-channel stack ``(vertex xyz, normal xyz)`` of shape (B, 6, H, W);
  empty pixels are zeros. With ``validity`` on, each sub-network also gets the
  two frames' validity masks (range > 0) as extra channels, so "no return" is not
  confused with "a point at the origin" / "a zero normal".
- Inputs beyond the paper's (``validity``, above; ``difference``, ``match_columns``): each sub-network also gets the
  per-pixel change between the frames (vertices in metres, clipped; normals) where both pixels
  hold a point, and VertexNet how well the two range images match at column shifts of
  +-``match_columns``, every ``match_step`` columns (`column_matches`): a turn is a column shift,
  a step forward a change of range. ``difference=False, match_columns=0, validity=False`` is the
  paper's input (the ``paper`` recipe, docs/paper-recipe.md).
- ``align`` and its settings: before the network, the turn, the forward step and the tilt between the frames are
  read from the maps alone and taken out (`deeplo.network.alignment`); the network predicts the rest.
- Convolutions pad circularly in azimuth (W) and with zeros in elevation (H) when
  the image covers 360 deg (``wrap``). The paper names no padding; its recipe pads with zeros.
- BatchNorm by default (``norm="group"``: GroupNorm; ``normal_norm`` gives NormalNet its own). The paper
  names no normalisation inside its residual blocks; BatchNorm is that of the ResNet basic block, and the
  ``paper`` recipe uses it too. Under DDP each process normalises over its own batch (use a batch of 8 or
  more per GPU).
"""

from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from deeplo.config.model import ModelConfig
from deeplo.geometry.rotations import then_rotate, twist_about_z, yaw_matrix
from deeplo.maps.transform import roll_columns, rotate_frames
from deeplo.network.alignment import (
    alignment,
    column_matches,
    match_shifts,
    moved_by,
    range_image,
    steps_tried,
    turns_tried,
    validity,
)
from deeplo.network.layers import AzimuthConv
from deeplo.network.plane_step import ITERATIONS, Residuals, WeightNet


def normalisation(channels: int, config: ModelConfig) -> nn.Module:
    """BatchNorm, or GroupNorm with ``config.groups`` groups."""
    return nn.BatchNorm2d(channels) if config.norm == "batch" else nn.GroupNorm(config.groups, channels)


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions and a (projected) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int, config: ModelConfig) -> None:
        super().__init__()
        self.conv1 = AzimuthConv(c_in, c_out, 3, stride, config.wrap)
        self.norm1 = normalisation(c_out, config)
        self.conv2 = AzimuthConv(c_out, c_out, 3, 1, config.wrap)
        self.norm2 = normalisation(c_out, config)
        self.shortcut = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), normalisation(c_out, config))

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.norm1(self.conv1(x)), inplace=True)
        y = self.norm2(self.conv2(y))
        return F.relu(y + self.shortcut(x), inplace=True)


class FeatureNet(nn.Module):
    """Fully convolutional residual network: stem (/2), stages (/2 each), 1x1 conv to ``feature``, global mean pool."""

    def __init__(self, c_in: int, config: ModelConfig) -> None:
        super().__init__()
        width = config.width
        self.stem = nn.Sequential(
            AzimuthConv(c_in, width, 3, 2, config.wrap), normalisation(width, config), nn.ReLU(inplace=True)
        )
        layers: list[nn.Module] = []
        c = width
        for stage, n_blocks in enumerate(config.blocks):
            c_out = width * 2**stage
            for block in range(n_blocks):
                layers.append(BasicBlock(c, c_out, 2 if block == 0 else 1, config))
                c = c_out
        self.stages = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Conv2d(c, config.feature, 1, bias=False), normalisation(config.feature, config), nn.ReLU(inplace=True)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.stages(self.stem(x))).mean(dim=(2, 3))


class PoseNet(nn.Module):
    """Fully connected pose regressor with separate translation and quaternion heads (no quaternion head when the
    rotation is the alignment's: ``align_turn``)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(config.feature, config.hidden), nn.ReLU(inplace=True))
        self.rotation_trunk = (
            nn.Sequential(nn.Linear(config.feature, config.hidden), nn.ReLU(inplace=True))
            if config.heads == "split" and not config.align_turn
            else None
        )
        self.translation = nn.Linear(config.hidden, 3)
        self.rotation = None if config.align_turn else nn.Linear(config.hidden, 4)
        for head in filter(None, (self.translation, self.rotation)):  # start at the identity motion
            nn.init.normal_(head.weight, std=1e-3)
            nn.init.zeros_(head.bias)
        if self.rotation is not None:
            with torch.no_grad():
                self.rotation.bias[0] = 1.0

    def forward(self, feature: Tensor, rotation_feature: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``rotation_feature``: the rotation head's own feature (split heads; its own hidden layer too)."""
        h = self.trunk(feature)
        if self.rotation is None:
            return self.translation(h), h.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(len(h), 4)
        q = self.rotation(h if self.rotation_trunk is None else self.rotation_trunk(rotation_feature))
        return self.translation(h), q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)


class DeepLO(nn.Module):
    """``(frame_t, frame_t1) -> (t, q)``: translation (B, 3) and unit quaternion (B, 4, wxyz) of ``T_t_t1``."""

    def __init__(self, config: ModelConfig = ModelConfig()) -> None:
        super().__init__()
        self.config = config
        c_in = 6 + (3 if config.difference else 0) + (2 if config.validity else 0)
        vertex_in = c_in + len(self.shifts)
        self.vertex_net = FeatureNet(vertex_in, config)
        normal_in = c_in + vertex_in if config.heads == "split" else c_in  # split: the rotation's net sees every input
        normal_config = replace(config, norm=config.normal_norm or config.norm)
        split_translation_only = config.heads == "split" and config.align_turn  # NormalNet would feed no head
        self.normal_net = None if split_translation_only else FeatureNet(normal_in, normal_config)
        self.pose_net = PoseNet(config)
        self.weight_net = WeightNet(config.plane_width, config.wrap) if config.plane_step else None

    def forward(self, frame_t: Tensor, frame_t1: Tensor) -> tuple[Tensor, Tensor]:
        if not (self.config.align and self.config.wrap and self.shifts):
            return self.predict(frame_t, frame_t1)
        shift, rotation, translation = alignment(frame_t, frame_t1, self.config)
        frame_t1 = rotate_frames(roll_columns(frame_t1, -shift), rotation)
        if (
            self.config.align_forward
        ):  # T_t_t1 = (the alignment's translation) T_t'_t1, frame t' the sensor of frame t moved by it
            steps = ITERATIONS if self.weight_net is not None else 0  # the plane step (deeplo.network.plane_step)
            for _ in range(steps):
                residuals = Residuals(frame_t, frame_t1, translation, self.config.vertex_scale)
                turn, step = residuals.step(self.weight_net(residuals.inputs))
                turned = yaw_matrix(turn)[:, :3, :3]
                frame_t1 = rotate_frames(frame_t1, turned.detach())
                rotation, translation = turned @ rotation, translation + step
            t, q = self.predict(moved_by(frame_t, translation.detach()), frame_t1)
            t = t + translation
        else:
            t, q = self.predict(frame_t, frame_t1)
        if self.config.align_level:  # roll and pitch: the ground's alone (docs/method.md)
            q = twist_about_z(q)
        return t, then_rotate(q, rotation)

    def predict(self, frame_t: Tensor, frame_t1: Tensor) -> tuple[Tensor, Tensor]:
        """The network's own ``(t, q)`` of the pair as given."""
        c = self.config
        normal = [frame_t[:, 3:], frame_t1[:, 3:]]
        vertex = [frame_t[:, :3] / c.vertex_scale, frame_t1[:, :3] / c.vertex_scale]
        valid_t, valid_t1 = validity(frame_t), validity(frame_t1)
        if c.difference:  # the same information, at the scale of a motion (metres), where both pixels hold a point
            change = (frame_t1 - frame_t) * (valid_t * valid_t1)
            vertex.append(change[:, :3].clamp(-c.difference_clip, c.difference_clip))
            normal.append(change[:, 3:])
        if c.validity:
            vertex += [valid_t, valid_t1]
            normal += [valid_t, valid_t1]
        if self.shifts:
            vertex.append(column_matches(range_image(frame_t), range_image(frame_t1), self.shifts, c.match_tolerance))
        inputs = torch.cat(normal + vertex, dim=1)  # one copy: NormalNet's channels, then VertexNet's
        normal_channels = sum(x.shape[1] for x in normal)
        vertex_input = inputs[:, normal_channels:]
        normal_input = inputs if c.heads == "split" else inputs[:, :normal_channels]
        vertex_feature = self.vertex_net(vertex_input)
        if self.normal_net is None:
            return self.pose_net(vertex_feature)
        normal_feature = self.normal_net(normal_input)
        if c.heads == "split":  # the rotation head reads VertexNet's feature too, but trains NormalNet alone
            return self.pose_net(vertex_feature, normal_feature + vertex_feature.detach())
        return self.pose_net(vertex_feature + normal_feature)

    @property
    def shifts(self) -> tuple[int, ...]:
        """The column shifts of `column_matches` (none without ``match_columns``)."""
        return match_shifts(self.config)

    @property
    def turns(self) -> tuple[int, ...]:
        """The column shifts ``align`` tries (`turns_tried`)."""
        return turns_tried(self.config)

    @property
    def steps(self) -> tuple[float, ...]:
        """The forward steps (m) `best_motion` tries first (`steps_tried`)."""
        return steps_tried(self.config)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
