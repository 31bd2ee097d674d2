"""NICP-style normal maps from vertex maps.

For every valid pixel, the valid neighbours in a ``rows x cols`` window whose
range differs from the centre's by at most ``range_gate`` metres are collected;
with at least ``min_neighbours`` of them, the normal is the eigenvector of the
smallest eigenvalue of their covariance, oriented towards the sensor (the
origin) and of unit length. Elsewhere the normal is (0, 0, 0). Azimuth wraps
when the image covers a full turn.

The window sums are accumulated a row at a time, one window offset over the whole
row per pass (loops LLVM vectorises). The per-pixel 3x3 eigenproblem is solved
without iterating over the matrix: the smallest root of the characteristic cubic
by Newton's method from 0 (monotone, no trigonometry), then a cross product of two
rows of ``C - lambda_min I``. Batched ``numpy.linalg.eigh`` over a 52 x 720 map
costs ~40 ms, this ~2 ms, and the test suite checks both agree.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class NormalParams:
    """Neighbourhood of the normal estimate."""

    window_rows: int = 5
    window_cols: int = 7
    range_gate: float = 0.5
    min_neighbours: int = 6

    def __post_init__(self) -> None:
        if self.window_rows < 1 or self.window_cols < 1 or self.window_rows % 2 == 0 or self.window_cols % 2 == 0:
            raise ValueError(f"normal window must be odd and positive, got {self.window_rows}x{self.window_cols}")
        if self.range_gate <= 0:
            raise ValueError(f"normal range_gate must be positive, got {self.range_gate}")
        if not 3 <= self.min_neighbours <= self.window_rows * self.window_cols:
            raise ValueError(f"normal min_neighbours must be in [3, window size], got {self.min_neighbours}")

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def compute_normals(vertex: np.ndarray, params: NormalParams, wraps: bool = True, out: np.ndarray | None = None) -> np.ndarray:
    """(3, H, W) float32 normal map of a (3, H, W) vertex map (into ``out`` when given, same shape and dtype)."""
    vertex = np.ascontiguousarray(vertex, dtype=np.float32)
    if out is None:
        out = np.empty_like(vertex)
    elif out.shape != vertex.shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"normal output must be a C-contiguous float32 array of shape {vertex.shape}")
    _normals_kernel(
        vertex,
        params.window_rows // 2,
        params.window_cols // 2,
        np.float32(params.range_gate),
        params.min_neighbours,
        wraps,
        out,
    )
    return out


@numba.njit(cache=True, nogil=True)
def _smallest_eigenvector(c00, c01, c02, c11, c12, c22):  # pragma: no cover - compiled
    """Unit eigenvector of the smallest eigenvalue of a symmetric PSD 3x3 matrix, or zeros."""
    trace = c00 + c11 + c22
    q = trace / 3.0
    a00, a11, a22 = c00 - q, c11 - q, c22 - q
    if a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12) <= 1e-24 * max(trace * trace, 1e-30):
        return 0.0, 0.0, 0.0  # isotropic: no preferred direction
    # det(C - x I) = -x^3 + trace x^2 - minors x + det: positive, falling and convex below the smallest root,
    # so Newton's method from 0 climbs to it monotonically (a few steps; no trigonometry)
    minors = c00 * c11 + c00 * c22 + c11 * c22 - c01 * c01 - c02 * c02 - c12 * c12
    det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
    smallest = 0.0
    for _ in range(100):
        value = ((trace - smallest) * smallest - minors) * smallest + det
        slope = (2.0 * trace - 3.0 * smallest) * smallest - minors
        if slope >= 0.0:
            break  # at a double root (or rounding made det negative): as close as it gets
        step = value / slope
        smallest -= step
        if abs(step) <= 1e-15 * trace:
            break
    # the other two roots: sum trace - smallest, product minors - smallest * (trace - smallest)
    rest = trace - smallest
    product = minors - smallest * rest
    middle = 0.5 * (rest - np.sqrt(max(rest * rest - 4.0 * product, 0.0)))
    if middle - smallest <= 1e-6 * trace:
        return 0.0, 0.0, 0.0  # collinear neighbours (or two equal small axes): the normal is undetermined
    # rows of (C - smallest I); the eigenvector is orthogonal to all of them
    r0 = (c00 - smallest, c01, c02)
    r1 = (c01, c11 - smallest, c12)
    r2 = (c02, c12, c22 - smallest)
    best_x, best_y, best_z, best_norm = 0.0, 0.0, 0.0, 0.0
    for a, b in ((r0, r1), (r0, r2), (r1, r2)):
        x = a[1] * b[2] - a[2] * b[1]
        y = a[2] * b[0] - a[0] * b[2]
        z = a[0] * b[1] - a[1] * b[0]
        norm = x * x + y * y + z * z
        if norm > best_norm:
            best_x, best_y, best_z, best_norm = x, y, z, norm
    if best_norm == 0.0:
        return 0.0, 0.0, 0.0
    scale = 1.0 / np.sqrt(best_norm)
    return best_x * scale, best_y * scale, best_z * scale


SUMS = 10  # per pixel: n, sx, sy, sz, sxx, sxy, sxz, syy, syz, szz of the neighbours' offsets from the centre


@numba.njit(cache=True, nogil=True)
def _normals_kernel(vertex, half_rows, half_cols, range_gate, min_neighbours, wraps, normal):  # pragma: no cover
    """Row by row: the window sums of every pixel of the row, one window offset at a time over the whole row
    (loops LLVM vectorises), then the eigenvector of each pixel's covariance."""
    height, width = vertex.shape[1], vertex.shape[2]
    padded = _padded(vertex, half_cols, wraps)
    sums = np.empty((SUMS, width), np.float32)
    for r in range(height):
        sums[:] = 0.0
        for rr in range(max(0, r - half_rows), min(height, r + half_rows + 1)):
            for dc in range(2 * half_cols + 1):
                _accumulate(padded, r, rr, dc, half_cols, width, range_gate, sums)
        _solve_row(padded, r, half_cols, width, min_neighbours, sums, normal)


@numba.njit(cache=True, nogil=True)
def _padded(vertex, half_cols, wraps):  # pragma: no cover - compiled
    """x, y, z and range of every pixel, ``half_cols`` columns wider on each side: wrapped, or empty."""
    height, width = vertex.shape[1], vertex.shape[2]
    padded = np.zeros((4, height, width + 2 * half_cols), np.float32)
    for r in range(height):
        for c in range(width + 2 * half_cols):
            source = c - half_cols
            if source < 0 or source >= width:
                if not wraps:
                    continue
                source %= width
            x, y, z = vertex[0, r, source], vertex[1, r, source], vertex[2, r, source]
            padded[0, r, c], padded[1, r, c], padded[2, r, c] = x, y, z
            padded[3, r, c] = np.sqrt(x * x + y * y + z * z)
    return padded


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _accumulate(padded, r, rr, dc, half_cols, width, range_gate, sums):  # pragma: no cover - compiled
    """Add the neighbour at row ``rr``, column offset ``dc - half_cols`` to the sums of each pixel of row ``r``."""
    offset, centre = numba.uint64(dc), numba.uint64(half_cols)  # unsigned: no wrap-around test, which stops vectorising
    for c in range(width):
        i, j = numba.uint64(c) + centre, numba.uint64(c) + offset
        neighbour_range = padded[3, rr, j]
        use = neighbour_range > 0 and abs(neighbour_range - padded[3, r, i]) <= range_gate
        weight = np.float32(1.0) if use else np.float32(0.0)
        # offsets from the centre keep the float32 sums well conditioned: on 50 real scans float64 sums (half
        # as fast) gave the same normals to float32 rounding, but for 1 of 1.5 million (grazing, its sign flipped)
        dx = weight * (padded[0, rr, j] - padded[0, r, i])
        dy = weight * (padded[1, rr, j] - padded[1, r, i])
        dz = weight * (padded[2, rr, j] - padded[2, r, i])
        sums[0, c] += weight
        sums[1, c] += dx
        sums[2, c] += dy
        sums[3, c] += dz
        sums[4, c] += dx * dx
        sums[5, c] += dx * dy
        sums[6, c] += dx * dz
        sums[7, c] += dy * dy
        sums[8, c] += dy * dz
        sums[9, c] += dz * dz


@numba.njit(cache=True, nogil=True)
def _solve_row(padded, r, half_cols, width, min_neighbours, sums, normal):  # pragma: no cover - compiled
    """The unit normal, facing the sensor, of each pixel of row ``r`` with a range and enough neighbours."""
    for c in range(width):
        n = np.float64(sums[0, c])
        cx, cy, cz = padded[0, r, c + half_cols], padded[1, r, c + half_cols], padded[2, r, c + half_cols]
        normal[0, r, c] = normal[1, r, c] = normal[2, r, c] = 0.0
        if not padded[3, r, c + half_cols] > 0 or n < min_neighbours:
            continue
        mx, my, mz = sums[1, c] / n, sums[2, c] / n, sums[3, c] / n
        nx, ny, nz = _smallest_eigenvector(
            sums[4, c] / n - mx * mx,
            sums[5, c] / n - mx * my,
            sums[6, c] / n - mx * mz,
            sums[7, c] / n - my * my,
            sums[8, c] / n - my * mz,
            sums[9, c] / n - mz * mz,
        )
        if nx * cx + ny * cy + nz * cz > 0:  # face the sensor at the origin
            nx, ny, nz = -nx, -ny, -nz
        normal[0, r, c] = nx
        normal[1, r, c] = ny
        normal[2, r, c] = nz
