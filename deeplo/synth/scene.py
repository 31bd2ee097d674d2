"""A synthetic street of analytic primitives and the rays cast against it (`deeplo.synth.raycast`).

The scene is a flat ground plane ``z = 0`` plus three primitive kinds, all
standing upright in the world frame (metres):

- boxes: yaw-rotated, axis-aligned in z (buildings, whose vertical faces are the
  facades, and parked cars);
- vertical cylinders with end caps (poles, tree trunks);
- spheres (tree crowns).

:meth:`Scene.cast` intersects arbitrary rays with all of them, so a spinning
HDL-64E and a push-broom 2-D scanner can be simulated against the same street.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from deeplo.synth.raycast import cast_rays

GROUND, FACADE, CAR, POLE, TREE = 0, 1, 2, 3, 4
NO_HIT = -1
# Diffuse reflectance per label (index = label), in KITTI's [0, 1] intensity scale.
REFLECTANCE = np.array([0.30, 0.45, 0.70, 0.55, 0.20])

MAX_RANGE = 80.0
CLEARANCE = 2.0  # free half-width around the path (m)
BUILDING_CLEARANCE = 5.0  # no facade closer to the path, also where it bends (m)
ONCOMING_LANE = 3.0  # the vehicle keeps right: everything on its left is one lane further out (m)


@dataclass(frozen=True)
class Boxes:
    """Upright boxes: centre (K, 3), half extents (K, 3) in the box frame, yaw (K,), label (K,)."""

    centre: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    label: np.ndarray


@dataclass(frozen=True)
class Cylinders:
    """Vertical capped cylinders: axis xy (K, 2), radius (K,), z range (K, 2), label (K,)."""

    xy: np.ndarray
    radius: np.ndarray
    z: np.ndarray
    label: np.ndarray


@dataclass(frozen=True)
class Spheres:
    """Spheres: centre (K, 3), radius (K,), label (K,)."""

    centre: np.ndarray
    radius: np.ndarray
    label: np.ndarray


@dataclass(frozen=True)
class Hits:
    """First hits of N rays: ``range`` (inf: no hit), unit ``normal`` facing the ray, ``label`` (-1: no hit)."""

    range: np.ndarray
    normal: np.ndarray
    label: np.ndarray


@dataclass(frozen=True)
class Scene:
    """Ground plane z = 0 plus boxes, cylinders and spheres."""

    boxes: Boxes
    cylinders: Cylinders
    spheres: Spheres

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float = MAX_RANGE) -> Hits:
        """First hit of each ray ``origins + t * directions`` with ``0 < t <= max_range``.

        ``origins`` is (N, 3) or a shared (3,); ``directions`` is (N, 3) (normalised here).
        Only primitives within ``max_range`` of the origins' bounding box are tested, so
        cast one sweep (or a short stretch of path) per call.
        """
        directions = np.asarray(directions, dtype=np.float64)
        directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        origins = np.ascontiguousarray(np.broadcast_to(np.asarray(origins, dtype=np.float64), directions.shape))
        lo, hi = origins[:, :2].min(axis=0) - max_range, origins[:, :2].max(axis=0) + max_range
        box_radius = _box_radius(self.boxes)
        b = _near(self.boxes.centre[:, :2], box_radius, lo, hi)
        c = _near(self.cylinders.xy, self.cylinders.radius, lo, hi)
        s = _near(self.spheres.centre[:, :2], self.spheres.radius, lo, hi)
        distance, normal, label = cast_rays(
            origins, directions, float(max_range),
            self.boxes.centre[b], self.boxes.half[b], np.cos(self.boxes.yaw[b]), np.sin(self.boxes.yaw[b]),
            box_radius[b], self.boxes.label[b],
            self.cylinders.xy[c], self.cylinders.radius[c], self.cylinders.z[c], self.cylinders.label[c],
            self.spheres.centre[s], self.spheres.radius[s], self.spheres.label[s],
        )  # fmt: skip
        return Hits(range=distance, normal=normal, label=label)


def reflectance(hits: Hits, directions: np.ndarray) -> np.ndarray:
    """Noise-free intensity in [0, 1]: label reflectance scaled by the incidence angle; 0 for no hit."""
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    cos_incidence = np.abs(np.einsum("ij,ij->i", hits.normal, directions))
    value = REFLECTANCE[hits.label] * (0.4 + 0.6 * cos_incidence)
    return np.where(hits.label >= 0, value, 0.0).astype(np.float32)


# --------------------------------------------------------------------------- street layout


def build_street(path_xy: np.ndarray, seed: int) -> Scene:
    """Street scene around a 2-D vehicle path (N, 2), deterministic for ``seed``.

    Both sides get building blocks (facades 6-15 m from the path, 6-20 m high, with
    gaps), parked cars at the kerb, poles and trees; the left side lies one
    ``ONCOMING_LANE`` further out. The street extends 100 m past both path ends;
    nothing comes within ``CLEARANCE`` of the path, no building within ``BUILDING_CLEARANCE``.
    """
    rng = np.random.default_rng(seed)
    points, tangents = _resample(np.asarray(path_xy, dtype=np.float64), extend=100.0)
    length = _STEP * (len(points) - 1)
    buildings, cars, cylinders, spheres = [], [], [], []
    for sign, shift in ((-1.0, 0.0), (1.0, ONCOMING_LANE)):
        side = _Side(points, tangents, sign, shift)
        buildings.append(_buildings(rng, side, length))
        cars.append(_cars(rng, side, length))
        cyl, sph = _furniture(rng, side, length)
        cylinders.append(cyl)
        spheres.append(sph)
    buildings = _keep_boxes_clear(_concat(buildings), points, BUILDING_CLEARANCE)
    cars = _keep_boxes_clear(_concat(cars), points, CLEARANCE)
    cars = _subset(cars, ~_overlaps_boxes(_footprint_points(cars), buildings, 0.2))
    boxes = _concat([buildings, cars])
    cylinders, spheres = _concat(cylinders), _concat(spheres)
    keep_cyl = _clear_of_path(cylinders.xy, cylinders.radius, points)
    keep_cyl &= ~_overlaps_boxes(cylinders.xy[:, None], boxes, cylinders.radius + 0.2)
    keep_sph = _clear_of_path(spheres.centre[:, :2], spheres.radius, points)
    keep_sph &= ~_overlaps_boxes(spheres.centre[:, None], boxes, spheres.radius + 0.2)
    keep_cyl, keep_sph = _whole_trees(cylinders, keep_cyl, keep_sph)
    return Scene(boxes, _subset(cylinders, keep_cyl), _subset(spheres, keep_sph))


class _Side(NamedTuple):
    """One side of the street: the resampled path, its tangents, the side (+1 left, -1 right) and its shift."""

    points: np.ndarray
    tangents: np.ndarray
    sign: float
    shift: float


_STEP = 0.5  # m between resampled path points


def _resample(path_xy: np.ndarray, extend: float) -> tuple[np.ndarray, np.ndarray]:
    """Path extended along its end tangents, resampled every ``_STEP`` m: points and unit tangents."""
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    path_xy = path_xy[np.concatenate([[True], seg > 1e-9])]
    if len(path_xy) < 2:
        raise ValueError("the path needs at least two distinct points")
    start = path_xy[0] - extend * _unit(path_xy[1] - path_xy[0])
    end = path_xy[-1] + extend * _unit(path_xy[-1] - path_xy[-2])
    path_xy = np.vstack([start, path_xy, end])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1))])
    grid = np.arange(0.0, s[-1], _STEP)
    points = np.column_stack([np.interp(grid, s, path_xy[:, 0]), np.interp(grid, s, path_xy[:, 1])])
    tangents = np.gradient(points, axis=0)
    return points, tangents / np.linalg.norm(tangents, axis=1, keepdims=True)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _slots(rng: np.random.Generator, length: float, size: np.ndarray, gap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints (arc length) and sizes of objects laid end to end with gaps, those within ``length``."""
    start = rng.uniform(0.0, gap[0]) + np.concatenate([[0.0], np.cumsum(size + gap)[:-1]])
    keep = start + size < length
    return start[keep] + size[keep] / 2, size[keep]


def _place(side: _Side, s: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xy at arc length ``s``, ``offset`` (+ the side's shift) off the path, and the path's yaw there."""
    i = np.clip(np.round(s / _STEP).astype(int), 0, len(side.points) - 1)
    t = side.tangents[i]
    left = np.column_stack([-t[:, 1], t[:, 0]])
    return side.points[i] + side.sign * (offset[:, None] + side.shift) * left, np.arctan2(t[:, 1], t[:, 0])


def _buildings(rng: np.random.Generator, side: _Side, length: float) -> Boxes:
    """Blocks 6-35 m long, 8-20 m deep, 6-20 m high, set back 6-15 m, with 1-8 m gaps (a fifth 12-30 m)."""
    n = int(length / 7) + 2
    big_gap = rng.random(n) < 0.2
    s, size = _slots(
        rng, length, rng.uniform(6, 35, n), np.where(big_gap, rng.uniform(12, 30, n), rng.uniform(1, 8, n))
    )
    k = len(s)
    setback, depth, height = rng.uniform(6, 15, k), rng.uniform(8, 20, k), rng.uniform(6, 20, k)
    xy, yaw = _place(side, s, setback + depth / 2)
    centre = np.column_stack([xy, height / 2])
    half = np.column_stack([size / 2, depth / 2, height / 2])
    return Boxes(centre, half, yaw, np.full(k, FACADE, np.int8))


def _cars(rng: np.random.Generator, side: _Side, length: float) -> Boxes:
    """Parked cars (~4.5 x 1.8 x 1.5 m) 3.5-4 m off the path, in rows broken by 6-30 m gaps."""
    n = int(length / 5) + 2
    parked = rng.random(n) < 0.6
    s, size = _slots(
        rng, length, rng.uniform(4.2, 4.8, n), np.where(parked, rng.uniform(0.8, 2.5, n), rng.uniform(6, 30, n))
    )
    k = len(s)
    width, height = rng.uniform(1.7, 1.9, k), rng.uniform(1.4, 1.6, k)
    xy, yaw = _place(side, s, rng.uniform(3.5, 4.0, k))
    bottom = 0.15  # ground clearance
    centre = np.column_stack([xy, bottom + (height - bottom) / 2])
    half = np.column_stack([size / 2, width / 2, (height - bottom) / 2])
    return Boxes(centre, half, yaw + np.radians(rng.uniform(-3, 3, k)), np.full(k, CAR, np.int8))


def _furniture(rng: np.random.Generator, side: _Side, length: float) -> tuple[Cylinders, Spheres]:
    """Poles and trees on the pavement; tree ``j`` is cylinder ``j`` of label TREE and sphere ``j``."""
    n = int(length / 8) + 2
    s, _ = _slots(rng, length, np.zeros(n), rng.uniform(8, 30, n))
    k = len(s)
    is_tree = rng.random(k) < 0.6
    xy, _ = _place(side, s, rng.uniform(5.2, 5.8, k))
    radius = np.where(is_tree, rng.uniform(0.12, 0.25, k), rng.uniform(0.08, 0.15, k))
    top = np.where(is_tree, rng.uniform(2.0, 3.5, k), rng.uniform(4.0, 9.0, k))
    label = np.where(is_tree, TREE, POLE).astype(np.int8)
    crown = rng.uniform(1.2, 2.5, k)[is_tree]
    centre = np.column_stack([xy[is_tree], top[is_tree] + 0.6 * crown])
    cylinders = Cylinders(xy, radius, np.column_stack([np.zeros(k), top]), label)
    return cylinders, Spheres(centre, crown, np.full(len(crown), TREE, np.int8))


def _concat(parts: list):
    """Concatenate primitive sets of one kind field by field."""
    return type(parts[0])(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(parts[0])))


def _subset(prims, keep: np.ndarray):
    """The primitives selected by a boolean mask."""
    return type(prims)(*(getattr(prims, f.name)[keep] for f in fields(prims)))


def _box_radius(boxes: Boxes) -> np.ndarray:
    """Radius of each box's footprint circumcircle."""
    return np.hypot(boxes.half[:, 0], boxes.half[:, 1])


def _box_distance(points: np.ndarray, boxes: Boxes, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Distance of ``points[i]`` to ``boxes[j]``: footprint distance for (P, 2) points, 3-D for (P, 3)."""
    d = points[i, :2] - boxes.centre[j, :2]
    c, s = np.cos(boxes.yaw[j]), np.sin(boxes.yaw[j])
    local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    if points.shape[1] == 3:
        local = np.column_stack([local, points[i, 2] - boxes.centre[j, 2]])
    outside = np.maximum(np.abs(local) - boxes.half[j, : local.shape[1]], 0.0)
    return np.linalg.norm(outside, axis=1)


def _pairs(points: np.ndarray, boxes: Boxes, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (point, box) whose xy distance to the box centre is below reach + box radius."""
    if len(points) == 0 or len(boxes.yaw) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    reach = reach + _box_radius(boxes).max()
    pairs = cKDTree(points[:, :2]).sparse_distance_matrix(cKDTree(boxes.centre[:, :2]), reach, output_type="ndarray")
    return pairs["i"].astype(int), pairs["j"].astype(int)


def _keep_boxes_clear(boxes: Boxes, path: np.ndarray, clearance: float) -> Boxes:
    """Boxes whose footprint stays ``clearance`` away from every path sample."""
    i, j = _pairs(path, boxes, clearance)
    blocked = np.zeros(len(boxes.yaw), bool)
    blocked[j[_box_distance(path, boxes, i, j) < clearance]] = True
    return _subset(boxes, ~blocked)


def _footprint_points(boxes: Boxes) -> np.ndarray:
    """Centre and four footprint corners of each box, (K, 5, 2)."""
    corners = np.array([[0, 0], [1, 1], [1, -1], [-1, 1], [-1, -1]], float)
    local = corners[None] * boxes.half[:, None, :2]
    c, s = np.cos(boxes.yaw)[:, None], np.sin(boxes.yaw)[:, None]
    world = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], axis=-1)
    return world + boxes.centre[:, None, :2]


def _overlaps_boxes(points: np.ndarray, boxes: Boxes, margin: np.ndarray | float) -> np.ndarray:
    """(K,) flags: object k has one of its points ``points[k]`` (K, M, 2 or 3) within ``margin[k]`` of a box."""
    k, m, d = points.shape
    flat = points.reshape(-1, d)
    margin = np.repeat(np.broadcast_to(margin, k), m)
    i, j = _pairs(flat, boxes, float(margin.max(initial=0.0)))
    near = np.zeros(len(flat), bool)
    near[i[_box_distance(flat, boxes, i, j) < margin[i]]] = True
    return near.reshape(k, m).any(axis=1)


def _clear_of_path(xy: np.ndarray, radius: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Circles staying ``CLEARANCE`` away from every path sample."""
    return cKDTree(path).query(xy)[0] - radius >= CLEARANCE


def _whole_trees(cylinders: Cylinders, keep_cyl: np.ndarray, keep_sph: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep a tree only with both its trunk and its crown (trunks are the TREE cylinders, in crown order)."""
    tree = cylinders.label == TREE
    whole = keep_cyl[tree] & keep_sph
    keep_cyl = keep_cyl.copy()
    keep_cyl[tree] = whole
    return keep_cyl, whole


def _near(xy: np.ndarray, radius: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Primitives whose xy circle reaches the rectangle [lo, hi]."""
    gap = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
    return np.hypot(gap[:, 0], gap[:, 1]) <= radius
