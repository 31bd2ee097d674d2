"""DeepLO's losses (paper Sec. III-C) on batched torch tensors.

Rotations follow `deeplo.geometry.rotations` (quaternions scalar-first, Euler angles ``(roll, pitch,
yaw)`` in deeplo's convention), Euler angles in degrees in the losses.

Supervised (per pair): ``L_t = |t - t_gt|_1`` and ``L_r = |r - r_gt|_1`` on the
Euler angles (differences wrapped to [-180, 180)), or ``|q - q_gt|_1`` with the
sign of ``q_gt`` that is closer (the quaternion ablation of Fig. 6).

Unsupervised (per pair), with ``T = T_t_t1``:

1. transform every valid vertex of frame t+1 into frame t: ``v' = T v_t1``;
2. project it with eq. 1 (azimuth wraps for 360 deg images);
3. look up vertex ``v_t`` and normal ``n_t`` of frame t at that pixel;
4. point-to-plane residual ``|n_t . (v' - v_t)|`` of the associated pairs (both pixels
   hold a point and a normal), rejected when ``|v' - v_t| >= max_distance``: ``L_icp``
   is their mean, a rejected pair counting as ``max_distance`` (truncated L1). Rejected
   pairs carry no gradient either way, but averaging over the kept pairs only (the
   paper's wording, ``truncate=False``) rewards misalignment that rejects pairs: on
   KITTI 00 frames 0-1 that mean has spurious minima 1.4-1.7 m from the ICP pose
   along x, the truncated mean a single basin over +-2 m / +-10 deg (tests).
   ``kernel="geman-mcclure"`` averages ``r^2 / (r^2 + c^2)`` of the residuals ``r`` instead (scale ``c``
   in metres), a rejected pair counting as 1: the pairs that straddle an edge or a mixed
   pixel, residuals of decimetres, then weigh little, and each pair's minimum lies about
   1-2 mm from the true motion where L1's lies up to 7 mm off (docs/method.md);
5. ``L_fov``: the share of transformed points that leave the image. The paper counts
   them with a Heaviside step, which has no gradient. Our surrogate is
   ``tanh(relu(d - max_distance))`` of the distance ``d`` (m) of a point from the
   field of view (``|p| sin`` of the angle beyond the image edge): a point that leaves
   by less than the association gate costs nothing. A plain soft count would be
   biased: under the true forward motion the ground behind the car leaves the
   bottom edge (~4 % of the points for 0.8 m), and ``tanh(pixels outside)`` pulled
   the combined minimum ~0.3 m short of the truth and stalled unsupervised training.
   Points pushed far out (the escape of a degenerate pose) are still penalised.
   ``fov="step"`` is the paper's count as written (``H(d > 0)``, no gradient: the term then
   moves only its learned weight).

Terms are balanced with learned log-variances, ``sum_k L_k exp(-s_k) + s_k``
(`LossBalance`, ``s_k`` starting at -3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from deeplo.geometry.rotations import matrix_to_euler, matrix_to_quaternion, quaternion_to_matrix
from deeplo.maps.projection import ProjectionParams

DEGREES = 180.0 / math.pi
TERMS = ("t", "r", "icp", "fov")


# --- supervised -------------------------------------------------------------------------------


def supervised_terms(t: Tensor, q: Tensor, pose_gt: Tensor, rotation: str = "euler") -> dict[str, Tensor]:
    """Per-pair ``L_t`` (m) and ``L_r`` (deg for ``"euler"``, unitless for ``"quaternion"``), each (B,)."""
    loss_t = (t - pose_gt[:, :3, 3]).abs().sum(-1)
    rotation_gt = pose_gt[:, :3, :3]
    if rotation == "euler":
        difference = (matrix_to_euler(quaternion_to_matrix(q)) - matrix_to_euler(rotation_gt)) * DEGREES
        loss_r = (torch.remainder(difference + 180.0, 360.0) - 180.0).abs().sum(-1)
    elif rotation == "quaternion":
        q_gt = matrix_to_quaternion(rotation_gt)
        loss_r = torch.minimum((q - q_gt).abs().sum(-1), (q + q_gt).abs().sum(-1))
    else:
        raise ValueError(f"rotation loss must be 'euler' or 'quaternion', got {rotation!r}")
    return {"t": loss_t, "r": loss_r}


# --- unsupervised -----------------------------------------------------------------------------


def transform(pose: Tensor, points: Tensor) -> Tensor:
    """Apply (B, 4, 4) poses to (B, 3, N) points."""
    return pose[:, :3, :3] @ points + pose[:, :3, 3:]


def pixel_coordinates(points: Tensor, params: ProjectionParams) -> tuple[Tensor, Tensor]:
    """Continuous ``(u, v)`` (columns, rows) of (B, 3, N) points, eq. 1 (`deeplo.maps.projection`)."""
    x, y, z = points.unbind(1)
    u = (params.fov_h / 2 - torch.atan2(y, x) * DEGREES) / params.res_h
    v = (params.fov_up - torch.atan2(z, torch.hypot(x, y)) * DEGREES) / params.res_v
    return u, v


def outside_distance(points: Tensor, u: Tensor, v: Tensor, params: ProjectionParams) -> Tensor:
    """Distance (m) of (B, 3, N) points from the image's field of view (0 inside), from their pixel coordinates.

    The angle beyond the image edges (rows above/below; columns left/right unless the
    image wraps) times the range: ``|p| sin(angle)``.
    """
    angle = (torch.relu(-v) + torch.relu(v - params.height)) * params.res_v
    if not params.wraps:
        angle = angle + (torch.relu(-u) + torch.relu(u - params.width)) * params.res_h
    return points.norm(dim=1) * torch.sin(torch.deg2rad(angle.clamp(max=90.0)))


def pixel_index(u: Tensor, v: Tensor, params: ProjectionParams) -> tuple[Tensor, Tensor]:
    """Flat pixel index (B, N) of continuous coordinates (floored; columns wrap for 360 deg) and whether it is
    inside."""
    row, column = torch.floor(v).long(), torch.floor(u).long()
    if params.wraps:
        column = torch.remainder(column, params.width)
    inside = (row >= 0) & (row < params.height) & (column >= 0) & (column < params.width)
    return row.clamp(0, params.height - 1) * params.width + column.clamp(0, params.width - 1), inside


def look_up(image: Tensor, pixel: Tensor) -> Tensor:
    """Values (B, C, N) of a (B, C, H, W) image at flat pixel indices (B, N)."""
    flat = image.flatten(2)
    return torch.gather(flat, 2, pixel[:, None, :].expand(-1, flat.shape[1], -1))


@dataclass(frozen=True)
class Association:
    """Steps 1-3: the points of frame t+1 moved into frame t, and what frame t's maps hold at their pixels."""

    moved: Tensor  # (B, 3, N) v' = T v_t+1
    u: Tensor  # (B, N) continuous column of v' (eq. 1)
    v: Tensor  # (B, N) continuous row
    offset: Tensor  # (B, 3, N) v' - v_t
    normal: Tensor  # (B, 3, N) n_t at the pixel of v'
    valid: Tensor  # (B, N) the point of frame t+1 exists
    associated: Tensor  # (B, N) ... and lands in the image on a pixel holding a point and a normal

    @property
    def residual(self) -> Tensor:
        """Signed point-to-plane distance ``n_t . (v' - v_t)`` (B, N)."""
        return (self.normal * self.offset).sum(1)

    def kept(self, max_distance: float) -> Tensor:
        """Associated pairs closer than the gate ``max_distance`` (B, N)."""
        return self.associated & ((self.offset * self.offset).sum(1) < max_distance**2)  # norm(dim=1) is 50x slower


def associate(
    vertex_t: Tensor,
    normal_t: Tensor,
    points_t1: Tensor,
    pose: Tensor,
    params: ProjectionParams,
    bilinear: bool = False,
) -> Association:
    """Projective data association of (B, 3, N) points of frame t+1 (zeros: no point) under ``pose = T_t_t1``.

    With ``bilinear``, a point whose four nearest pixel centres all hold a point and a normal is paired with their
    bilinear blend (the normal renormalised): on a smooth surface that lies where the point lands, not up to half a
    pixel away. Elsewhere it takes the pixel it falls in."""
    moved = transform(pose, points_t1)  # v'_t = T_t_t1 v_t+1
    u, v = pixel_coordinates(moved, params)  # eq. 1
    pixel, inside = pixel_index(u, v, params)
    target, normal = look_up(vertex_t, pixel), look_up(normal_t, pixel)  # projective data association
    if bilinear:
        blended, blended_normal, supported = _blend(torch.cat([vertex_t, normal_t], 1), u, v, params)
        target = torch.where(supported[:, None], blended, target)
        normal = torch.where(supported[:, None], blended_normal, normal)
    valid = _nonzero(points_t1)
    associated = valid & inside & _nonzero(target) & _nonzero(normal)
    return Association(moved, u, v, moved - target, normal, valid, associated)


def _blend(maps: Tensor, u: Tensor, v: Tensor, params: ProjectionParams) -> tuple[Tensor, Tensor, Tensor]:
    """Bilinear blend of (B, 6, H, W) vertex and normal maps at continuous ``(u, v)``: points, unit normals (B, 3, N)
    and where all four pixels hold both (B, N)."""
    left, top = torch.floor(u - 0.5), torch.floor(v - 0.5)  # pixel (r, c) is centred on (c + 0.5, r + 0.5)
    right, bottom = u - 0.5 - left, v - 0.5 - top  # the weights of the right and the lower pixels
    blend, supported = 0.0, torch.ones_like(u, dtype=torch.bool)
    for row_step, column_step in ((0, 0), (0, 1), (1, 0), (1, 1)):
        pixel, inside = pixel_index(left + column_step, top + row_step, params)
        value = look_up(maps, pixel)
        weight = (right if column_step else 1 - right) * (bottom if row_step else 1 - bottom)
        blend = blend + weight[:, None] * value
        supported = supported & inside & _nonzero(value[:, :3]) & _nonzero(value[:, 3:])
    normal = blend[:, 3:] / blend[:, 3:].norm(dim=1, keepdim=True).clamp_min(1e-9)
    return blend[:, :3], normal, supported


def unsupervised_terms(
    vertex_t: Tensor,
    normal_t: Tensor,
    vertex_t1: Tensor,
    pose: Tensor,
    params: ProjectionParams,
    max_distance: float = 1.0,
    truncate: bool = True,
    fov: str = "gated",
    kernel: str = "l1",
    scale: float = 0.02,
    bilinear: bool = False,
) -> dict[str, Tensor]:
    """Per-pair ``L_icp`` (m) and ``L_fov`` (share), each (B,), of ``pose = T_t_t1`` on (B, 3, H, W) maps.

    Pairs farther apart than ``max_distance`` carry no gradient; with ``truncate`` they count
    as ``max_distance`` in the mean (see the module notes), else they are left out of it.
    ``fov``: ``"gated"``, the smooth surrogate; ``"step"``, the paper's Heaviside count.
    ``kernel``: ``"l1"``, the residuals' mean (m); ``"geman-mcclure"``, that of ``r^2 / (r^2 + scale^2)``.
    ``bilinear``: pair each point with the blend of its four nearest pixels where they all hold one (`associate`).
    """
    pairs = associate(vertex_t, normal_t, vertex_t1.flatten(2), pose, params, bilinear)
    residual = pairs.residual.abs()  # point-to-plane
    if kernel == "l1":
        cost, rejected = residual, max_distance
    elif kernel == "geman-mcclure":
        cost, rejected = residual**2 / (residual**2 + scale**2), 1.0
    else:
        raise ValueError(f"ICP kernel must be 'l1' or 'geman-mcclure', got {kernel!r}")
    kept = pairs.kept(max_distance)
    if truncate:
        loss_icp = _masked_mean(torch.where(kept, cost, rejected), pairs.associated)
    else:
        loss_icp = _masked_mean(cost, kept)
    distance = outside_distance(pairs.moved, pairs.u, pairs.v, params)
    if fov == "gated":
        outside = torch.tanh(torch.relu(distance - max_distance))
    elif fov == "step":
        outside = (distance > 0).to(distance.dtype)
    else:
        raise ValueError(f"field-of-view loss must be 'gated' or 'step', got {fov!r}")
    loss_fov = _masked_mean(outside, pairs.valid)
    return {"icp": loss_icp, "fov": loss_fov}


def _nonzero(vectors: Tensor) -> Tensor:
    """(B, N) mask of the non-empty (B, 3, N) vectors (empty pixels hold zeros)."""
    return vectors.abs().sum(1) > 0


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean over the last axis where ``mask`` (0 where nothing is kept)."""
    return torch.where(mask, values, 0.0).sum(-1) / mask.sum(-1).clamp_min(1)


# --- balance ----------------------------------------------------------------------------------


class LossBalance(nn.Module):
    """Learned weighting ``sum_k L_k exp(-s_k) + s_k`` of named loss terms, ``s_k`` starting at ``init``."""

    def __init__(self, names: tuple[str, ...] = TERMS, init: float = -3.0) -> None:
        super().__init__()
        self.s = nn.ParameterDict({name: nn.Parameter(torch.tensor(float(init))) for name in names})

    def forward(self, terms: dict[str, Tensor]) -> Tensor:
        """Balanced total of scalar ``terms`` (any subset of the names)."""
        return sum(loss * torch.exp(-self.s[name]) + self.s[name] for name, loss in terms.items())
