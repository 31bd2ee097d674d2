"""The ground under each frame, and the tilt between two frames it gives.

A vehicle's roll and pitch between two scans are a tenth of a degree, a tenth of a pixel of a 0.5-1 deg vertex map,
and the network does not read them. The ground reads them directly, as in LeGO-LOAM's two-step registration (the
ground gives roll and pitch, the rest of the scene yaw): the road seen from either frame is one plane, so its
normal turns by the motion's rotation. `ground_planes` fits each frame's plane to its near, level pixels below
the sensor (z up), trimming what stands on the road in a few rounds; `levelling` turns two frames' normals into
the tilt of the motion. The plane's height would give the motion's z too, but a real road is not one plane
40 m across (camber, kerbs, changes of grade), so its height is a biased reading of z; the height is left to the
network.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

NEAR, FAR = 2.0, 40.0  # m, horizontal range of the pixels that may be ground
BELOW = 0.3  # m: ground lies at least this far below the sensor
LEVEL = 0.9  # |normal z| of a pixel that may be ground
BANDS = (0.3, 0.1, 0.05)  # m: each round keeps the pixels within this height of the last round's plane
MIN_POINTS = 200  # fewer ground pixels than this: no plane
MAX_TILT = math.radians(3.0)  # planes further from level, or from each other, are not the same road


def ground_planes(frames: Tensor) -> tuple[Tensor, Tensor]:
    """Each frame's ground from (B, 6, H, W) vertex and normal maps: (B, 3) its unit normal (z > 0) and (B,) whether
    enough ground was found."""
    x, y, z = frames[:, :3].flatten(2).double().unbind(dim=1)  # sums of squares over 10^4 pixels 40 m away
    radius = torch.hypot(x, y)
    candidate = (radius > NEAR) & (radius < FAR) & (z < -BELOW) & (frames[:, 5].flatten(1).abs() > LEVEL)
    height = torch.where(candidate, z, torch.nan).nanmedian(dim=1).values.nan_to_num(0.0)
    plane = torch.stack([torch.zeros_like(height), torch.zeros_like(height), height], dim=1)  # z = a x + b y + c
    design = torch.stack([x, y, torch.ones_like(x)], dim=2)  # (B, N, 3)
    for band in BANDS:
        residual = z - (design @ plane[:, :, None])[..., 0]
        kept = (candidate & (residual.abs() < band)).to(z.dtype)
        normal_matrix = torch.einsum("bni,bn,bnj->bij", design, kept, design) + 1e-6 * torch.eye(
            3, dtype=z.dtype, device=z.device
        )
        plane = torch.linalg.solve(normal_matrix, torch.einsum("bni,bn->bi", design, kept * z))
    normal = torch.stack([-plane[:, 0], -plane[:, 1], torch.ones_like(height)], dim=1)
    length = normal.norm(dim=1)
    found = (kept.sum(dim=1) >= MIN_POINTS) & (length < 1 / math.cos(MAX_TILT))
    return (normal / length[:, None]).to(frames.dtype), found


def levelling(normal_t: Tensor, normal_t1: Tensor, rotation: Tensor, found: Tensor) -> Tensor:
    """(B, 3, 3) the tilt L that turns frame t+1's ground normal, once turned by ``rotation`` (B, 3, 3), onto frame t's:
    the motion's rotation is then ``L rotation``. The rotation about the axis across the two normals, the identity
    where either frame has no ground (``found``) or they differ by more than `MAX_TILT`."""
    turned = (rotation @ normal_t1[:, :, None])[..., 0]
    axis = torch.linalg.cross(turned, normal_t)  # |axis| = sin of the angle between them
    sin, cos = axis.norm(dim=1), (turned * normal_t).sum(dim=1)
    tilted = found & (sin > 0) & (sin < math.sin(MAX_TILT))
    unit = torch.where(tilted[:, None], axis / sin.clamp_min(1e-12)[:, None], 0.0)
    k = torch.zeros_like(rotation)  # the cross-product matrix of the unit axis
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -unit[:, 2], unit[:, 1], -unit[:, 0]
    k = k - k.transpose(1, 2)
    eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device).expand_as(rotation)
    return eye + sin[:, None, None] * k + (1 - cos)[:, None, None] * (k @ k)
