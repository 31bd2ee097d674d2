"""Test-time refinement: minimise DeepLO's own unsupervised objective of one pair over ``T_t_t1``.

The objective is ``L_icp`` of `deeplo.training.losses` (truncated mean of ``|n_t . (T v_t+1 - v_t)|``
under projective association on the pair's vertex and normal maps). The association is that
module's `associate`, fused with the normal equations into one compiled pass over the points
(eq. 1 in `deeplo.maps.projection`'s float32 arithmetic; chunks of points on `numba.get_num_threads` threads); a test
holds its normal equations to those built from `associate`, so the loss and the solver cannot drift
apart. Its residuals are weighted by the plane weight (below; 0: the loss as it is). ``L_fov`` is
left out: it is zero while no point leaves the image by more than the gate, which holds near any
plausible motion.

Each iteration is a Gauss-Newton step on SE(3) with Levenberg damping:

1. associate the points of frame t+1 under the current ``T`` (transform, project, look up);
2. keep the pairs within the gate; weight each by ``1 / max(|r|, l1_floor)``, the iteratively
   reweighted least squares of the L1 residual the loss uses, times ``|n . v'|^plane_weight``
   (below);
3. solve ``(H + damping diag(H)) xi = -g`` with the Jacobian ``[n, v' x n]`` of the residual
   under a left perturbation ``T <- exp(xi) T``;
4. update ``T``; stop when the step is below ``tolerance`` (0.3 mm, 0.017 deg), once the gate is at its
   final size.

The plane weight: ``|n . v'|`` is the distance of a pair's tangent plane from the sensor, the
range times the cosine of incidence, so far planes seen head-on weigh more than near or grazing
ones. It is an empirical weight, not the loss's: ``plane_weight = 0`` is the loss's own unweighted
mean. 0.5 was chosen on the four generated drives of seeds 21 and 31 (per-pair rotation error 0.0065 ->
0.0040 deg, drift 0.35 -> 0.18 %; the cosine alone gave 0.0048 deg and 0.28 %, the range alone
0.0083 deg); the real KITTI scans' figures are in docs/results.md.

The gate shrinks coarse to fine, halving from ``initial_distance`` to ``max_distance`` (the
training loss's 1 m), so a start half a metre and a few degrees off still finds its pairs.
"""

from __future__ import annotations

import math
from concurrent.futures import Executor, ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from deeplo.geometry.se3 import twist_exp
from deeplo.maps.projection import ProjectionParams, _constants, _pixel


@dataclass(frozen=True)
class RefineParams:
    """Settings of the solver (the objective is the training loss's)."""

    iterations: int = 10
    max_distance: float = 1.0  # m, final association gate (the training loss's)
    initial_distance: float = 4.0  # m, first gate; halved every iteration down to max_distance
    l1_floor: float = 0.01  # m, residuals below it get the same IRLS weight (Huber-like near zero)
    plane_weight: float = 0.5  # pairs weighted by |n . v'| to this power (0: the loss's unweighted mean)
    damping: float = 1e-6  # Levenberg: times diag(H)
    tolerance: float = 3e-4  # stop once the step (m and rad) is below it at the final gate

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ValueError(f"refine iterations must be >= 0, got {self.iterations}")
        if self.plane_weight < 0:
            raise ValueError(f"refine plane_weight must be >= 0, got {self.plane_weight}")
        if not 0 < self.max_distance <= self.initial_distance:
            raise ValueError("refine needs 0 < max_distance <= initial_distance")

    def gate(self, iteration: int) -> float:
        """The association gate (m) of an iteration."""
        return max(self.max_distance, self.initial_distance * 0.5**iteration)


CONSTRAINT_LENGTH = 10.0  # m: a rotation counts as the motion of points this far away in `Registration.constraint`


class Registration(NamedTuple):
    """What `register` reached: the pose, the iterations run and the normal equations at the final gate."""

    pose: np.ndarray  # (4, 4) T_t_t1
    iterations: int
    hessian: np.ndarray  # (6, 6) of the last iteration (zeros where none ran)
    kept: int  # pairs within the gate in the last iteration
    points: int  # valid points of frame t+1
    residual: float  # m, mean |r| of the kept pairs (NaN where none)

    @property
    def inliers(self) -> float:
        """The share of frame t+1's points that found a pair within the gate."""
        return self.kept / max(self.points, 1)

    @property
    def constraint(self) -> float:
        """How well the pairs pin the pose down: the smallest over the largest eigenvalue of the Hessian, its rotation
        in metres at `CONSTRAINT_LENGTH` (0: a direction the pairs do not see)."""
        scale = np.repeat([1.0, 1.0 / CONSTRAINT_LENGTH], 3)
        eigenvalues = np.linalg.eigvalsh(self.hessian * np.outer(scale, scale))
        return float(eigenvalues[0] / eigenvalues[-1]) if eigenvalues[-1] > 0 else 0.0


def refine(
    vertex_t: np.ndarray,
    normal_t: np.ndarray,
    vertex_t1: np.ndarray,
    initial: np.ndarray,
    projection: ProjectionParams,
    params: RefineParams = RefineParams(),
) -> tuple[np.ndarray, int]:
    """``T_t_t1`` (4, 4) float64 minimising ``L_icp`` of (3, H, W) maps, from the ``initial`` guess, and the number
    of iterations run (`register` without its diagnostics)."""
    registration = register(vertex_t, normal_t, vertex_t1, initial, projection, params)
    return registration.pose, registration.iterations


def register(
    vertex_t: np.ndarray,
    normal_t: np.ndarray,
    vertex_t1: np.ndarray,
    initial: np.ndarray,
    projection: ProjectionParams,
    params: RefineParams = RefineParams(),
) -> Registration:
    """The refinement of `refine` with what its last iteration saw: its normal equations, pairs and residual.

    Where fewer than six pairs associate (no overlap), the pose reached so far is returned.
    """
    vertex_t = np.ascontiguousarray(vertex_t, dtype=np.float32)
    normal_t = np.ascontiguousarray(normal_t, dtype=np.float32)
    points = np.asarray(vertex_t1, dtype=np.float32).reshape(3, -1)
    points = np.ascontiguousarray(points[:, np.abs(points).sum(0) > 0])  # the valid points of frame t+1
    constants = (*_constants(projection), projection.wraps)
    pose = np.array(initial, dtype=np.float64)
    iteration, threads = 0, numba.get_num_threads()
    equations = np.zeros((6, 6)), np.zeros(6), 0, 0.0
    with ThreadPoolExecutor(threads) if threads > 1 else nullcontext() as pool:
        while iteration < params.iterations:
            gate = params.gate(iteration)
            equations = normal_equations(vertex_t, normal_t, points, pose, constants, gate, params, pool)
            step = gauss_newton_step(*equations[:3], params)
            iteration += 1
            if step is None:
                break
            pose = twist_exp(step) @ pose
            if gate <= params.max_distance and np.abs(step).max() < params.tolerance:
                break
    hessian, _, kept, residual = equations
    return Registration(pose, iteration, hessian, kept, points.shape[1], residual / kept if kept else math.nan)


def normal_equations(
    vertex_t: np.ndarray,
    normal_t: np.ndarray,
    points: np.ndarray,
    pose: np.ndarray,
    constants: tuple,
    gate: float,
    params: RefineParams,
    pool: Executor | None = None,
) -> tuple[np.ndarray, np.ndarray, int, float]:
    """``H = sum w J J^T`` (6, 6), ``g = sum w J r`` (6,), the number of kept pairs of (3, N) valid float32 points
    under ``pose`` (steps 1-2) and the sum of their ``|r|``, in CHUNKS of points (on ``pool``'s threads when given),
    summed in order."""
    pose32 = pose.astype(np.float32)
    rotation, translation = pose32[:3, :3].copy(), pose32[:3, 3].copy()
    bounds = np.linspace(0, points.shape[1], CHUNKS + 1).astype(np.int64)

    def chunk(k: int) -> np.ndarray:
        return _accumulate(
            points,
            rotation,
            translation,
            vertex_t,
            normal_t,
            *constants,
            np.float32(gate * gate),
            np.float32(params.l1_floor),
            np.float32(params.plane_weight),
            bounds[k],
            bounds[k + 1],
        )

    sums = sum(pool.map(chunk, range(CHUNKS)) if pool else map(chunk, range(CHUNKS)))
    hessian = np.empty((6, 6))
    hessian[_UPPER] = sums[:21]
    hessian.T[_UPPER] = sums[:21]
    return hessian, sums[21:27], int(sums[27]), float(sums[28])


def gauss_newton_step(hessian: np.ndarray, gradient: np.ndarray, kept: int, params: RefineParams) -> np.ndarray | None:
    """The damped Gauss-Newton step ``xi = (rho, phi)`` (6,) of normal equations, None when under six pairs are kept."""
    if kept < 6:
        return None
    return -np.linalg.solve(hessian + params.damping * np.diag(hessian.diagonal()), gradient)


_UPPER = np.triu_indices(6)
CHUNKS = 4  # of points, summed in this order whatever the number of threads: the same result on any machine


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _accumulate(
    points,
    rotation,
    translation,
    vertex,
    normal,
    half_fov_h,
    fov_up,
    res_h,
    res_v,
    wraps,
    gate2,
    l1_floor,
    plane_weight,
    begin,
    end,
):  # pragma: no cover - compiled
    """Points ``begin:end``: transform, project (eq. 1), look up, gate, weight, and sum the pairs' normal equations."""
    height, width = vertex.shape[1], vertex.shape[2]
    sums = np.zeros(29)
    jacobian = np.empty(6)
    for i in range(begin, end):
        x, y, z = points[0, i], points[1, i], points[2, i]
        mx = rotation[0, 0] * x + rotation[0, 1] * y + rotation[0, 2] * z + translation[0]
        my = rotation[1, 0] * x + rotation[1, 1] * y + rotation[1, 2] * z + translation[1]
        mz = rotation[2, 0] * x + rotation[2, 1] * y + rotation[2, 2] * z + translation[2]
        u, v = _pixel(mx, my, mz, half_fov_h, fov_up, res_h, res_v)
        row, column = int(np.floor(v)), int(np.floor(u))
        if wraps:
            column %= width
        if row < 0 or row >= height or column < 0 or column >= width:
            continue
        tx, ty, tz = vertex[0, row, column], vertex[1, row, column], vertex[2, row, column]
        nx, ny, nz = normal[0, row, column], normal[1, row, column], normal[2, row, column]
        if (tx == 0 and ty == 0 and tz == 0) or (nx == 0 and ny == 0 and nz == 0):
            continue
        ox, oy, oz = mx - tx, my - ty, mz - tz
        if not ox * ox + oy * oy + oz * oz < gate2:
            continue
        residual = nx * ox + ny * oy + nz * oz
        weight = 1.0 / max(abs(residual), l1_floor)
        if plane_weight:
            weight *= abs(nx * mx + ny * my + nz * mz) ** plane_weight
        jacobian[0], jacobian[1], jacobian[2] = nx, ny, nz  # dr / d(rho, phi): [n, v' x n]
        jacobian[3], jacobian[4], jacobian[5] = my * nz - mz * ny, mz * nx - mx * nz, mx * ny - my * nx
        k = 0
        for a in range(6):
            for b in range(a, 6):
                sums[k] += weight * jacobian[a] * jacobian[b]
                k += 1
            sums[21 + a] += weight * jacobian[a] * residual
        sums[27] += 1.0
        sums[28] += abs(residual)
    return sums
