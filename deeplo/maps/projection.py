"""Spherical projection of a point cloud to a vertex map (DeepLO eq. 1).

``u = (f_h/2 - atan2(y, x)) / d_h`` and ``v = (f_up - atan2(z, sqrt(x^2 + y^2))) / d_v``
(angles in degrees), floored to integers. Row 0 is the highest elevation, column
0 is azimuth +180 deg, straight ahead (+x) is the centre column. Points outside
the image are dropped; when several points fall into one pixel the nearest
(smallest range) wins and its real xyz is kept. A 360 deg image wraps in azimuth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numba
import numpy as np

from deeplo.config.settings import check, setting


@dataclass(frozen=True)
class ProjectionParams:
    """Field of view and pixel size of the spherical image, in degrees."""

    fov_h: float = setting(360.0, "Horizontal field of view (deg).", low=0, low_open=True, high=360)
    fov_up: float = setting(2.0, "Elevation of the top edge (deg).", low=-90, high=90)
    fov_down: float = setting(24.0, "Depression of the bottom edge (deg).", low=-90, high=90)
    res_h: float = setting(0.5, "Degrees of azimuth a column.", low=0.01, high=10)
    res_v: float = setting(0.5, "Degrees of elevation a row.", low=0.01, high=10)

    def __post_init__(self) -> None:
        check(self)
        if self.fov_up + self.fov_down <= 0:
            raise ValueError("projection needs fov_up + fov_down > 0")

    @property
    def width(self) -> int:
        return int(round(self.fov_h / self.res_h))

    @property
    def height(self) -> int:
        return int(round((self.fov_up + self.fov_down) / self.res_v))

    @property
    def wraps(self) -> bool:
        """Whether column 0 and column W-1 are neighbours (a full turn of azimuth)."""
        return abs(self.fov_h - 360.0) < 1e-9

    def as_dict(self) -> dict[str, float | int]:
        return {**asdict(self), "width": self.width, "height": self.height}


@dataclass(frozen=True)
class ProjectionStats:
    """What happened to the points of one scan."""

    points: int
    outside_vertical: int
    outside_horizontal: int
    occupied_pixels: int
    beyond_limit: int = 0  # points with a coordinate beyond `project`'s ``limit``

    @property
    def share_outside_vertical(self) -> float:
        return self.outside_vertical / self.points if self.points else 0.0

    @property
    def inside(self) -> int:
        """Points that landed in the image."""
        return self.points - self.outside_vertical - self.outside_horizontal - self.beyond_limit

    @property
    def share_inside(self) -> float:
        return self.inside / self.points if self.points else 0.0


def pixel_coordinates(points: np.ndarray, params: ProjectionParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous image coordinates ``(u, v)`` of (N, 3+) points (before flooring).

    float32 points: in float32, exactly the coordinates `project` floors; float64 points: in float64.
    """
    if points.dtype == np.float64:
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        u = (params.fov_h / 2 - np.degrees(np.arctan2(y, x))) / params.res_h
        v = (params.fov_up - np.degrees(np.arctan2(z, np.sqrt(x * x + y * y)))) / params.res_v
        return u, v
    xyz = np.asarray(points, dtype=np.float32)
    u, v = np.empty(len(xyz), np.float32), np.empty(len(xyz), np.float32)
    _coordinates(xyz, *_constants(params), u, v)
    return u, v


def project(
    points: np.ndarray, params: ProjectionParams, out: np.ndarray | None = None, limit: float = np.inf
) -> tuple[np.ndarray, ProjectionStats]:
    """Project (N, 3+) points to a (3, H, W) float32 vertex map, nearest point per pixel.

    Empty pixels hold (0, 0, 0). Points at the origin are ignored, and so are points with a coordinate
    beyond +-``limit`` (counted: what a store's codec cannot hold). ``out``: a C-contiguous (3, H, W)
    float32 array to fill (overwritten) instead of a new one.
    """
    shape = (3, params.height, params.width)
    if out is None:
        out = np.empty(shape, np.float32)
    elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"projection output must be a C-contiguous float32 array of shape {shape}")
    xyz = np.asarray(points, dtype=np.float32)
    outside_v, outside_h, occupied, beyond = _scatter_nearest(
        xyz, *_constants(params), params.wraps, np.float32(min(limit, np.finfo(np.float32).max)), out
    )
    return out, ProjectionStats(len(xyz), int(outside_v), int(outside_h), int(occupied), int(beyond))


def _constants(params: ProjectionParams) -> tuple[np.float32, ...]:
    """Eq. 1's constants in float32, the precision of the arithmetic: f_h / 2, f_up, d_h, d_v."""
    return tuple(np.float32(value) for value in (params.fov_h / 2, params.fov_up, params.res_h, params.res_v))


# float32 constants of `_atan2` (Cephes' atanf) and of eq. 1
_ATANF = tuple(np.float32(c) for c in (8.05374449538e-2, -1.38776856032e-1, 1.99777106478e-1, -3.33329491539e-1))
_TAN_PI_8, _PI_4, _PI_2, _PI = (np.float32(c) for c in (np.tan(np.pi / 8), np.pi / 4, np.pi / 2, np.pi))
_ONE, _TINY, _DEGREES = np.float32(1.0), np.float32(1e-30), np.float32(180.0 / np.pi)


@numba.njit(cache=True, nogil=True, inline="always")
def _atan2(y, x):  # pragma: no cover - compiled
    """float32 ``atan2`` without branches or calls, so that loops over points vectorise.

    Cephes' ``atanf`` after reduction to [0, tan(pi/8)]: within 2e-7 relative of the exact value,
    float32 precision (numpy's float32 ``arctan2`` and libm's differ from each other as much).
    """
    ax, ay = abs(x), abs(y)
    a = min(ax, ay) / max(max(ax, ay), _TINY)
    reduced = a > _TAN_PI_8
    a = (a - _ONE) / (a + _ONE) if reduced else a
    z = a * a
    r = (((_ATANF[0] * z + _ATANF[1]) * z + _ATANF[2]) * z + _ATANF[3]) * z * a + a
    r = r + _PI_4 if reduced else r
    r = _PI_2 - r if ay > ax else r
    r = _PI - r if x < 0 else r
    return -r if y < 0 else r


@numba.njit(cache=True, nogil=True, inline="always")
def _pixel(x, y, z, half_fov_h, fov_up, res_h, res_v):  # pragma: no cover - compiled
    """Eq. 1 for one float32 point: continuous ``(u, v)``."""
    u = (half_fov_h - _atan2(y, x) * _DEGREES) / res_h
    v = (fov_up - _atan2(z, np.sqrt(x * x + y * y)) * _DEGREES) / res_v
    return u, v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _coordinates(xyz, half_fov_h, fov_up, res_h, res_v, u, v):  # pragma: no cover - compiled
    for i in range(xyz.shape[0]):
        u[i], v[i] = _pixel(xyz[i, 0], xyz[i, 1], xyz[i, 2], half_fov_h, fov_up, res_h, res_v)  # as `_pixels`


CHUNK = 2048  # points per vectorised pass of `_scatter_nearest`


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pixels(x, y, z, m, half_fov_h, fov_up, res_h, res_v, rows, columns, squared):  # pragma: no cover - compiled
    """Pixel rows, columns and squared ranges of the first ``m`` points of planar x, y, z (a loop LLVM vectorises)."""
    for k in range(m):
        u, v = _pixel(x[k], y[k], z[k], half_fov_h, fov_up, res_h, res_v)
        rows[k] = np.int32(np.floor(v))
        columns[k] = np.int32(np.floor(u))
        squared[k] = x[k] * x[k] + y[k] * y[k] + z[k] * z[k]


@numba.njit(cache=True, nogil=True)
def _scatter_nearest(points, half_fov_h, fov_up, res_h, res_v, wraps, limit, vertex):  # pragma: no cover - compiled
    """Chunks of points: copied to planar x, y, z, their pixels at once, then nearest wins (against the squared
    range of the pixel's point so far)."""
    height, width = vertex.shape[1], vertex.shape[2]
    vertex[:] = 0.0
    flat = vertex.reshape(3, height * width)
    x, y, z = np.empty(CHUNK, np.float32), np.empty(CHUNK, np.float32), np.empty(CHUNK, np.float32)
    rows, columns = np.empty(CHUNK, np.int32), np.empty(CHUNK, np.int32)
    squared = np.empty(CHUNK, np.float32)
    nearest = np.zeros(height * width, np.float32)  # squared range of each pixel's point, 0: none yet
    outside_v = 0
    outside_h = 0
    occupied = 0
    beyond = 0
    n = points.shape[0]
    for begin in range(0, n, CHUNK):
        m = min(CHUNK, n - begin)
        for k in range(m):
            x[k], y[k], z[k] = points[begin + k, 0], points[begin + k, 1], points[begin + k, 2]
        _pixels(x, y, z, m, half_fov_h, fov_up, res_h, res_v, rows, columns, squared)
        for k in range(m):
            squared_range, r, c = squared[k], rows[k], columns[k]
            if not squared_range > 0:
                continue
            if max(abs(x[k]), abs(y[k]), abs(z[k])) > limit:
                beyond += 1
                continue
            if r < 0 or r >= height:
                outside_v += 1
                continue
            if wraps:
                if c < 0 or c >= width:  # only at azimuth -180 deg and its rounding: no integer division a point
                    c %= width
            elif c < 0 or c >= width:
                outside_h += 1
                continue
            pixel = r * width + c
            held = nearest[pixel]
            if held == 0:
                occupied += 1
            elif squared_range >= held:
                continue
            nearest[pixel] = squared_range
            flat[0, pixel] = x[k]
            flat[1, pixel] = y[k]
            flat[2, pixel] = z[k]
    return outside_v, outside_h, occupied, beyond
