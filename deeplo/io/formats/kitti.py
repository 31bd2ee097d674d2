"""KITTI Odometry raw files: Velodyne scans, ``calib.txt``, ``times.txt``, ``poses/XX.txt``.

Layout under the ``dataset`` root: ``sequences/XX/velodyne/NNNNNN.bin`` (float32
x, y, z, reflectance), ``sequences/XX/calib.txt`` (``P0``..``P3``, ``Tr``
velo->cam0), ``sequences/XX/times.txt`` and ``poses/XX.txt`` (camera-0 poses,
12 numbers a line, only for sequences 00-10). Scan ``NNNNNN.bin`` belongs to line
NNNNNN of ``times.txt`` and of the poses file, so a folder may hold any subset.
Every reader raises `KittiFormatError` naming the file (and line) on bad input: numbers that are not
finite, a pose or ``Tr`` whose rotation is not orthonormal with determinant +1 (to
`deeplo.io.formats.checks.ROTATION_TOLERANCE`), timestamps that do not strictly increase, a scan not
named by six digits.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deeplo.io.formats.checks import first_not_increasing, rotation_problem

POINT_BYTES = 16


class KittiFormatError(ValueError):
    """A KITTI file is missing or malformed."""


@dataclass(frozen=True)
class Scan:
    """One Velodyne scan with its non-finite points removed."""

    points: np.ndarray  # (N, 4) float32 x, y, z, reflectance
    dropped_nonfinite: int


@dataclass(frozen=True)
class KittiSequence:
    """The files of one sequence, validated, and its per-scan metadata."""

    name: str
    scan_paths: tuple[Path, ...]
    scan_indices: np.ndarray  # (N,) int64, NNNNNN of each scan
    timestamps: np.ndarray  # (N,) float64 seconds
    poses_velo: np.ndarray  # (N, 4, 4) float64, NaN without ground truth
    velo_to_cam: np.ndarray  # (4, 4) Tr
    calib: dict[str, list[float]]


def read_scan(path: Path) -> Scan:
    """Read a ``.bin`` scan; non-finite points are dropped and counted."""
    size = path.stat().st_size
    if size % POINT_BYTES:
        raise KittiFormatError(
            f"{path}: size {size} bytes is not a multiple of {POINT_BYTES} (x, y, z, reflectance float32)"
        )
    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    if np.isfinite(points).all():  # the common case, 25x cheaper than the per-point mask
        return Scan(points, 0)
    finite = np.isfinite(points).all(axis=1)
    return Scan(np.ascontiguousarray(points[finite]), int((~finite).sum()))


ELEVATION_CORRECTION_DEG = 0.205


def correct_elevation(points: np.ndarray, degrees: float = ELEVATION_CORRECTION_DEG) -> np.ndarray:
    """KITTI's scans with every point raised by ``degrees`` of elevation (about the axis ``p x z``).

    The odometry scans' HDL-64E intrinsics leave the elevation of every beam about 0.2 deg low
    (Deschaud, IMLS-SLAM, ICRA 2018), which tilts the ground scan-to-scan registration sees and
    biases its motion. KISS-ICP's KITTI dataloader applies the same correction. Columns beyond
    xyz are kept.
    """
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    horizontal = np.hypot(x, y)
    cos, sin = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    # Rodrigues about the unit axis (p x z) / |p x z|, perpendicular to p: p cos + (axis x p) sin
    scale = cos - np.divide(z * sin, horizontal, out=np.zeros_like(z), where=horizontal > 0)
    corrected = points.copy()
    corrected[:, 0], corrected[:, 1] = x * scale, y * scale
    corrected[:, 2] = z * cos + horizontal * sin
    return corrected


def read_calib(path: Path) -> dict[str, list[float]]:
    """Read ``calib.txt`` into ``{key: numbers}``: finite numbers, and ``Tr`` there with 12 numbers, a rigid motion."""
    if not path.is_file():
        raise KittiFormatError(f"{path}: calibration file not found")
    calib: dict[str, list[float]] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, values = line.partition(":")
        try:
            calib[key.strip()] = [float(v) for v in values.split()]
        except ValueError:
            raise KittiFormatError(f"{path}:{number}: expected 'KEY: numbers', got {line[:60]!r}") from None
        if not sep:
            raise KittiFormatError(f"{path}:{number}: expected 'KEY: numbers', got {line[:60]!r}")
        if not np.isfinite(calib[key.strip()]).all():
            raise KittiFormatError(f"{path}:{number}: non-finite number (nan or inf) in {key.strip()!r}")
    if "Tr" not in calib:
        raise KittiFormatError(f"{path}: no 'Tr' (Velodyne to camera-0) line")
    if len(calib["Tr"]) != 12:
        raise KittiFormatError(f"{path}: 'Tr' has {len(calib['Tr'])} numbers, expected 12")
    problem = rotation_problem(np.reshape(calib["Tr"], (3, 4))[:, :3])
    if problem:
        raise KittiFormatError(f"{path}: 'Tr' (Velodyne to camera 0) is no rigid motion: its {problem}")
    return calib


def calibration_tr(calib: dict[str, list[float]]) -> np.ndarray:
    """The 4x4 ``Tr`` (Velodyne -> camera 0) of a calibration."""
    transform = np.eye(4)
    transform[:3, :4] = np.reshape(calib["Tr"], (3, 4))
    return transform


def read_times(path: Path) -> np.ndarray:
    """Read ``times.txt`` (one float of seconds a line, finite and strictly increasing)."""
    if not path.is_file():
        raise KittiFormatError(f"{path}: times file not found")
    times, numbers = [], []
    for number, line in enumerate(path.read_text().split("\n"), start=1):
        if not line.strip():
            continue
        try:
            times.append(float(line))
        except ValueError:
            raise KittiFormatError(f"{path}:{number}: expected one number, got {line[:60]!r}") from None
        if not np.isfinite(times[-1]):
            raise KittiFormatError(f"{path}:{number}: timestamp {line.strip()!r} is not finite")
        numbers.append(number)
    times = np.asarray(times)
    late = first_not_increasing(times)
    if late is not None:
        raise KittiFormatError(
            f"{path}:{numbers[late]}: timestamp {float(times[late])!r} is not after the previous line's "
            f"{float(times[late - 1])!r} (times must strictly increase)"
        )
    return times


def read_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI poses file into ``(poses (N, 4, 4), frames (N,))``.

    A line is a row-major 3x4 pose (12 numbers), optionally preceded by its frame index
    (13 numbers, as kitti-odom-eval writes predictions that skip frames); without the
    index the frames are ``0..N-1``. Blank lines are ignored.
    """
    path = Path(path)
    if not path.is_file():
        raise KittiFormatError(f"{path}: poses file not found")
    rows: list[list[float]] = []
    columns = None
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        where = f"{path}:{number}"
        if len(fields) not in (12, 13) or (columns is not None and len(fields) != columns):
            raise KittiFormatError(f"{where}: expected 12 numbers (or a frame index and 12), got {len(fields)}")
        columns = len(fields)
        try:
            values = [float(field) for field in fields]
        except ValueError:
            raise KittiFormatError(f"{where}: not a number in {line.strip()[:60]!r}") from None
        if not np.isfinite(values).all():
            raise KittiFormatError(f"{where}: non-finite number (nan or inf) in {line.strip()[:60]!r}")
        if columns == 13 and not (values[0].is_integer() and values[0] >= 0 and (not rows or values[0] > rows[-1][0])):
            raise KittiFormatError(f"{where}: frame index {fields[0]!r} is not a non-negative integer above the last")
        problem = rotation_problem(np.reshape(values[-12:], (3, 4))[:, :3])
        if problem:
            raise KittiFormatError(
                f"{where}: pose of frame {int(values[0]) if columns == 13 else len(rows)}: {problem}"
            )
        rows.append(values)
    if not rows:
        raise KittiFormatError(f"{path}: no poses")
    table = np.asarray(rows, dtype=np.float64)
    frames = table[:, 0].astype(np.int64) if columns == 13 else np.arange(len(table))
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    poses[:, :3, :] = table[:, -12:].reshape(-1, 3, 4)
    return poses, frames


def cam_to_velo(poses_cam: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Camera-0 poses to Velodyne poses: ``inv(Tr) @ T_cam @ Tr`` (``Tr``: velo -> cam0, 3x4 or 4x4).

    KITTI's ``Tr`` is rigid only to about 1e-7, so the exact matrix inverse is used:
    `velo_to_cam` then returns the poses file to machine precision.
    """
    tr = _homogeneous(tr)
    return np.linalg.inv(tr) @ poses_cam @ tr


def velo_to_cam(poses_velo: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Velodyne poses to camera-0 poses: ``Tr @ T_velo @ inv(Tr)``."""
    tr = _homogeneous(tr)
    return tr @ poses_velo @ np.linalg.inv(tr)


def _homogeneous(tr: np.ndarray) -> np.ndarray:
    tr = np.asarray(tr, dtype=np.float64)
    return np.vstack([tr[:3], [0.0, 0.0, 0.0, 1.0]])


def open_sequence(root: Path, sequence: str) -> KittiSequence:
    """Find and validate the files of one sequence without reading its scans."""
    sequence_dir = root / "sequences" / sequence
    velodyne = sequence_dir / "velodyne"
    if not sequence_dir.is_dir():
        raise KittiFormatError(f"{sequence_dir}: sequence folder not found")
    if not velodyne.is_dir():
        raise KittiFormatError(f"{velodyne}: velodyne folder not found")
    scan_paths = tuple(sorted(velodyne.glob("*.bin")))
    if not scan_paths:
        raise KittiFormatError(f"{velodyne}: no .bin scans")
    indices = np.array([_scan_index(p) for p in scan_paths], dtype=np.int64)
    for path in scan_paths:
        try:
            size = path.stat().st_size
        except OSError as error:  # a dangling or self-looping symbolic link, a file that went away
            raise KittiFormatError(f"{path}: cannot be read ({error.strerror or error})") from None
        if size % POINT_BYTES:
            raise KittiFormatError(
                f"{path}: size {size} bytes is not a multiple of {POINT_BYTES} (x, y, z, reflectance float32)"
            )
    calib = read_calib(sequence_dir / "calib.txt")
    tr = calibration_tr(calib)
    times_path = sequence_dir / "times.txt"
    times = read_times(times_path)
    _require_lines(times_path, len(times), indices)
    poses_path = root / "poses" / f"{sequence}.txt"
    if poses_path.is_file():
        poses_cam, _ = read_poses(poses_path)
        _require_lines(poses_path, len(poses_cam), indices)
        poses_velo = cam_to_velo(poses_cam[indices], tr)
    else:
        poses_velo = np.full((len(indices), 4, 4), np.nan)
    return KittiSequence(sequence, scan_paths, indices, times[indices], poses_velo, tr, calib)


def _scan_index(path: Path) -> int:
    """The frame number of a scan named ``NNNNNN.bin`` (six digits: one name per frame)."""
    if not (len(path.stem) == 6 and path.stem.isdigit()):
        raise KittiFormatError(f"{path}: scan name is not a six-digit frame number NNNNNN.bin")
    return int(path.stem)


def _require_lines(path: Path, count: int, indices: np.ndarray) -> None:
    if indices.max() >= count:
        raise KittiFormatError(f"{path}: {count} lines, but scan {indices.max():06d} needs line {indices.max() + 1}")
