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
rows of ``C - lambda_min I``; each step runs over a whole row of pixels at once,
so that those loops vectorise too. Batched ``numpy.linalg.eigh`` over a 52 x 720
map costs ~40 ms, the whole normal map here ~4 ms (sums ~2, solve ~2), and the test
suite checks both agree.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numba
import numpy as np

from deeplo.config.settings import check, setting


@dataclass(frozen=True)
class NormalParams:
    """Neighbourhood of the normal estimate."""

    window_rows: int = setting(5, "Rows of the neighbourhood window (odd).", low=1, high=31)
    window_cols: int = setting(7, "Columns of the neighbourhood window (odd).", low=1, high=31)
    range_gate: float = setting(
        0.5, "Neighbours farther in range than this (m) are discarded.", low=0, low_open=True, high=100
    )
    min_neighbours: int = setting(6, "Fewest kept neighbours for a normal.", low=3, high=961)

    def __post_init__(self) -> None:
        check(self)
        if self.window_rows % 2 == 0 or self.window_cols % 2 == 0:
            raise ValueError(f"normal window must be odd and positive, got {self.window_rows}x{self.window_cols}")
        if not 3 <= self.min_neighbours <= self.window_rows * self.window_cols:
            raise ValueError(f"normal min_neighbours must be in [3, window size], got {self.min_neighbours}")

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def compute_normals(
    vertex: np.ndarray, params: NormalParams, wraps: bool = True, out: np.ndarray | None = None
) -> np.ndarray:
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


@numba.njit(cache=True, nogil=True, inline="always")
def _invariants(c00, c01, c02, c11, c12, c22):  # pragma: no cover - compiled
    """Trace, sum of principal 2x2 minors and determinant of a symmetric 3x3 matrix, and whether it is isotropic
    (no preferred direction)."""
    trace = c00 + c11 + c22
    q = trace / 3.0
    a00, a11, a22 = c00 - q, c11 - q, c22 - q
    isotropic = a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12) <= 1e-24 * max(
        trace * trace, 1e-30
    )
    minors = c00 * c11 + c00 * c22 + c11 * c22 - c01 * c01 - c02 * c02 - c12 * c12
    det = c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
    return trace, minors, det, isotropic


NEWTON_STEPS = 100  # at most; real neighbourhoods take 3-8 (99%)


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _newton_step(smallest, trace, minors, det):  # pragma: no cover - compiled
    """One step towards the smallest root of det(C - x I) = -x^3 + trace x^2 - minors x + det; whether it is done.

    The cubic is positive, falling and convex below its smallest root, so from 0 the steps climb to it
    monotonically (no trigonometry). Done: the step was tiny, or the slope is no longer negative (at a double
    root, or rounding made det negative: as close as it gets, and the step is not taken).
    """
    value = ((trace - smallest) * smallest - minors) * smallest + det
    slope = (2.0 * trace - 3.0 * smallest) * smallest - minors
    step = value / slope
    rising = slope >= 0.0
    return smallest if rising else smallest - step, rising or abs(step) <= 1e-15 * trace


@numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _eigenvector(c00, c01, c02, c11, c12, c22, trace, minors, smallest):  # pragma: no cover - compiled
    """Unit eigenvector of the eigenvalue ``smallest`` (the smallest) of a symmetric PSD 3x3 matrix, or zeros where
    the two smallest eigenvalues meet (collinear points: no normal)."""
    # the other two roots: sum trace - smallest, product minors - smallest * (trace - smallest)
    rest = trace - smallest
    product = minors - smallest * rest
    middle = 0.5 * (rest - np.sqrt(max(rest * rest - 4.0 * product, 0.0)))
    # rows of (C - smallest I); the eigenvector is orthogonal to all of them: the largest of their cross products
    d00, d11, d22 = c00 - smallest, c11 - smallest, c22 - smallest
    x, y, z = c01 * c12 - c02 * d11, c02 * c01 - d00 * c12, d00 * d11 - c01 * c01  # rows 0, 1
    norm = x * x + y * y + z * z
    x2, y2, z2 = c01 * d22 - c02 * c12, c02 * c02 - d00 * d22, d00 * c12 - c01 * c02  # rows 0, 2
    norm2 = x2 * x2 + y2 * y2 + z2 * z2
    better = norm2 > norm
    x, y, z, norm = (x2, y2, z2, norm2) if better else (x, y, z, norm)
    x2, y2, z2 = d11 * d22 - c12 * c12, c12 * c02 - c01 * d22, c01 * c12 - d11 * c02  # rows 1, 2
    norm2 = x2 * x2 + y2 * y2 + z2 * z2
    better = norm2 > norm
    x, y, z, norm = (x2, y2, z2, norm2) if better else (x, y, z, norm)
    undetermined = middle - smallest <= 1e-6 * trace or norm == 0.0
    scale = 1.0 / np.sqrt(norm)
    return (0.0, 0.0, 0.0) if undetermined else (x * scale, y * scale, z * scale)


@numba.njit(cache=True, nogil=True)
def _smallest_eigenvector(c00, c01, c02, c11, c12, c22):  # pragma: no cover - compiled
    """Unit eigenvector of the smallest eigenvalue of a symmetric PSD 3x3 matrix, or zeros (one matrix; the
    normal kernel runs the same steps over a row of pixels at once)."""
    trace, minors, det, isotropic = _invariants(c00, c01, c02, c11, c12, c22)
    if isotropic:
        return 0.0, 0.0, 0.0
    smallest = 0.0
    for _ in range(NEWTON_STEPS):
        smallest, done = _newton_step(smallest, trace, minors, det)
        if done:
            break
    return _eigenvector(c00, c01, c02, c11, c12, c22, trace, minors, smallest)


SUMS = 10  # per pixel: n, sx, sy, sz, sxx, sxy, sxz, syy, syz, szz of the neighbours' offsets from the centre
SCRATCH = 12  # per pixel of a row being solved: covariance (6), trace, minors, det, smallest root, solvable, active


@numba.njit(cache=True, nogil=True)
def _normals_kernel(vertex, half_rows, half_cols, range_gate, min_neighbours, wraps, normal):  # pragma: no cover
    """Row by row: the window sums of every pixel of the row, one window offset at a time over the whole row
    (loops LLVM vectorises), then the eigenvector of each pixel's covariance."""
    height, width = vertex.shape[1], vertex.shape[2]
    padded = _padded(vertex, half_cols, wraps)
    sums = np.empty((SUMS, width), np.float32)
    work = np.empty((SCRATCH, width), np.float64)
    for r in range(height):
        sums[:] = 0.0
        for rr in range(max(0, r - half_rows), min(height, r + half_rows + 1)):
            for dc in range(2 * half_cols + 1):
                _accumulate(padded, r, rr, dc, half_cols, width, range_gate, sums)
        _solve_row(padded, r, half_cols, width, min_neighbours, sums, work, normal)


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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_row(padded, r, half_cols, width, min_neighbours, sums, work, normal):  # pragma: no cover - compiled
    """The unit normal, facing the sensor, of each pixel of row ``r`` with a range and enough neighbours.

    `_smallest_eigenvector`'s steps, each over the whole row at once (``work``: `SCRATCH` float64 rows), so that the
    loops over pixels keep no branches and vectorise; each pixel's Newton steps stop where they would alone.
    """
    c00, c01, c02, c11, c12, c22, trace, minors, det = (
        work[0],
        work[1],
        work[2],
        work[3],
        work[4],
        work[5],
        work[6],
        work[7],
        work[8],
    )
    smallest, solvable, active = work[9], work[10], work[11]
    for c in range(width):  # the neighbours' covariance
        n = np.float64(sums[0, c])
        mx, my, mz = sums[1, c] / n, sums[2, c] / n, sums[3, c] / n
        c00[c], c01[c], c02[c] = sums[4, c] / n - mx * mx, sums[5, c] / n - mx * my, sums[6, c] / n - mx * mz
        c11[c], c12[c], c22[c] = sums[7, c] / n - my * my, sums[8, c] / n - my * mz, sums[9, c] / n - mz * mz
        trace[c], minors[c], det[c], isotropic = _invariants(c00[c], c01[c], c02[c], c11[c], c12[c], c22[c])
        smallest[c] = 0.0
        solvable[c] = active[c] = (
            1.0 if padded[3, r, c + half_cols] > 0 and n >= min_neighbours and not isotropic else 0.0
        )
    for _ in range(NEWTON_STEPS):
        for c in range(width):
            step, done = _newton_step(smallest[c], trace[c], minors[c], det[c])
            running = active[c] > 0.0
            smallest[c] = step if running else smallest[c]
            active[c] = 1.0 if running and not done else 0.0
        if not active[:width].any():
            break
    for c in range(width):
        cx, cy, cz = padded[0, r, c + half_cols], padded[1, r, c + half_cols], padded[2, r, c + half_cols]
        nx, ny, nz = _eigenvector(c00[c], c01[c], c02[c], c11[c], c12[c], c22[c], trace[c], minors[c], smallest[c])
        flip = -1.0 if nx * cx + ny * cy + nz * cz > 0 else 1.0  # face the sensor at the origin
        normal[0, r, c], normal[1, r, c], normal[2, r, c] = (
            (flip * nx, flip * ny, flip * nz) if solvable[c] > 0.0 else (0.0, 0.0, 0.0)
        )
