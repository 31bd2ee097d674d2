"""Oxford RobotCar raw formats: LMS scans, timestamps, INS, stereo visual odometry and extrinsics.

A traversal folder ``ROOT/<datetime>/`` holds ``lms_front/<timestamp>.bin`` (one scan each),
``lms_front.timestamps`` (``<timestamp> <chunk>`` a line), ``gps/ins.csv`` and ``vo/vo.csv``;
likewise ``lms_rear``. Timestamps are UNIX microseconds.

Frames: the INS gives ``T_world_ins`` in (northing, easting, down); an extrinsics file gives a
sensor's pose ``T_vehicle_sensor`` in the vehicle (stereo camera) frame, x forward, y right,
z down. A laser's world pose is ``T_world_ins @ inv(T_vehicle_ins) @ T_vehicle_laser``. A
``vo.csv`` row is the motion ``T_destination_source`` of the stereo camera between two of its
frames (destination the earlier), as the SDK's ``build_se3_transform(x, y, z, roll, pitch, yaw)``.

Every reader raises a one-line ``ValueError`` naming the file (and line) of malformed input.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from deeplo.geometry.interpolation import InterpolatedPoses, PoseInterpolator
from deeplo.geometry.se3 import pose_from_euler

SCAN_RECORD_BYTES = 24  # float64 (x, y, reflectance) per point
INS_COLUMNS = (
    "timestamp",
    "ins_status",
    "latitude",
    "longitude",
    "altitude",
    "northing",
    "easting",
    "down",
    "utm_zone",
    "velocity_north",
    "velocity_east",
    "velocity_down",
    "roll",
    "pitch",
    "yaw",
)
_INS_FLOATS = ("northing", "easting", "down", "roll", "pitch", "yaw")
VO_COLUMNS = ("source_timestamp", "destination_timestamp", "x", "y", "z", "roll", "pitch", "yaw")
_EXTRINSICS = resources.files("deeplo").joinpath("resources", "robotcar_extrinsics")

PathLike = str | os.PathLike[str]


def _error(path: PathLike, line: int | None, message: str) -> ValueError:
    return ValueError(f"{path}:{line}: {message}" if line else f"{path}: {message}")


def _parse(path: PathLike, line: int, column: str, text: str, kind: type[int] | type[float]) -> int | float:
    try:
        value = kind(text)
    except ValueError:
        raise _error(path, line, f"{column}: cannot parse {text!r} as {kind.__name__}") from None
    if not math.isfinite(value):
        raise _error(path, line, f"{column}: {text!r} is not finite")
    return value


def _check_increasing(path: PathLike, times: np.ndarray, lines: list[int]) -> None:
    if not len(times):
        raise _error(path, None, "no rows")
    bad = np.flatnonzero(np.diff(times) <= 0)
    if len(bad):
        i = bad[0] + 1
        raise _error(path, lines[i], f"timestamp {times[i]} is not after the previous {times[i - 1]}")


# ----------------------------------------------------------------------------------- scans
def read_scan(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """One LMS scan: ``(N, 3)`` float64 points in the laser frame (z = 0) and ``(N,)`` reflectance.

    The file holds N float64 records ``(x, y, reflectance)`` back to back (the SDK reads it flat,
    reshapes to ``(N, 3)`` and transposes to rows x, y, reflectance).
    """
    size = os.path.getsize(path)
    if size % SCAN_RECORD_BYTES:
        raise _error(
            path,
            None,
            f"size {size} bytes is not a multiple of {SCAN_RECORD_BYTES} (float64 x, y, reflectance records)",
        )
    records = np.fromfile(path, dtype="<f8").reshape(-1, 3)
    points = np.zeros_like(records)
    points[:, :2] = records[:, :2]
    return points, records[:, 2].copy()


def write_scan(path: PathLike, points: np.ndarray, reflectance: np.ndarray) -> None:
    """Write one LMS scan from laser-frame points ``(N, 2|3)`` (z dropped) and ``(N,)`` reflectance."""
    points = np.asarray(points)
    np.column_stack([points[:, 0], points[:, 1], reflectance]).astype("<f8").tofile(path)


@dataclass(frozen=True, eq=False)
class ScanLoader:
    """Loads scan ``index`` of a sensor folder as ``(N, 3)`` laser-frame points (picklable)."""

    directory: Path
    timestamps: np.ndarray

    def __call__(self, index: int) -> np.ndarray:
        return read_scan(self.directory / f"{self.timestamps[index]}.bin")[0]


# ------------------------------------------------------------------------------ timestamps
def read_timestamps(path: PathLike) -> np.ndarray:
    """Scan timestamps (``(N,)`` int64 microseconds, strictly increasing) of a ``.timestamps`` file."""
    times, lines = [], []
    with open(path) as file:
        for number, line in enumerate(file, 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) > 2:
                raise _error(path, number, f"expected '<timestamp> <chunk>', got {line.strip()!r}")
            times.append(_parse(path, number, "timestamp", fields[0], int))
            if len(fields) == 2:
                _parse(path, number, "chunk", fields[1], int)
            lines.append(number)
    times = np.asarray(times, dtype=np.int64)
    _check_increasing(path, times, lines)
    return times


def write_timestamps(path: PathLike, times: np.ndarray, chunk: int = 1) -> None:
    """Write a ``.timestamps`` file, one ``<timestamp> <chunk>`` a line."""
    Path(path).write_text("".join(f"{int(t)} {chunk}\n" for t in times))


# ------------------------------------------------------------------------------------- INS
@dataclass(frozen=True, eq=False)
class InsData:
    """INS rows: times (``(N,)`` int64 us), ``(N, 3)`` (northing, easting, down), ``(N, 3)``
    (roll, pitch, yaw) in radians, and ``(N,)`` ins_status strings."""

    timestamps: np.ndarray
    xyz: np.ndarray
    rpy: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.timestamps)

    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` poses ``T_world_ins``."""
        return pose_from_euler(self.xyz, self.rpy)


def read_ins(path: PathLike) -> InsData:
    """Read ``gps/ins.csv`` (header with the 15 SDK columns, any order; strictly increasing times)."""
    with open(path, newline="") as file:
        reader = csv.reader(file)
        header = [name.strip() for name in next(reader, [])]
        missing = [name for name in INS_COLUMNS if name not in header]
        if missing:
            raise _error(path, 1, f"missing column(s) {', '.join(missing)} in header")
        index = {name: header.index(name) for name in INS_COLUMNS}
        times, status, values, lines = [], [], [], []
        for number, row in enumerate(reader, 2):
            if not row:
                continue
            if len(row) != len(header):
                raise _error(path, number, f"expected {len(header)} fields, got {len(row)}")
            times.append(_parse(path, number, "timestamp", row[index["timestamp"]], int))
            status.append(row[index["ins_status"]].strip())
            values.append([_parse(path, number, name, row[index[name]], float) for name in _INS_FLOATS])
            lines.append(number)
    times = np.asarray(times, dtype=np.int64)
    _check_increasing(path, times, lines)
    values = np.asarray(values, dtype=np.float64)
    return InsData(times, values[:, :3], values[:, 3:], np.asarray(status, dtype=str))


def write_ins(path: PathLike, ins: InsData, utm_zone: str = "30U") -> None:
    """Write ``ins.csv`` with the SDK columns; latitude, longitude, altitude and velocities are 0."""
    rows = [",".join(INS_COLUMNS)]
    for t, s, (n, e, d), (r, p, y) in zip(ins.timestamps, ins.status, ins.xyz, ins.rpy, strict=True):
        rows.append(f"{t},{s},0,0,0,{n:.17g},{e:.17g},{d:.17g},{utm_zone},0,0,0,{r:.17g},{p:.17g},{y:.17g}")
    Path(path).write_text("\n".join(rows) + "\n")


# -------------------------------------------------------------------------------------- VO
@dataclass(frozen=True, eq=False)
class VoData:
    """``vo.csv`` rows: ``source`` and ``destination`` times (``(N,)`` int64 us) and the motion
    ``T_destination_source`` of each row as ``(N, 3)`` translation and ``(N, 3)`` (roll, pitch, yaw)."""

    source: np.ndarray
    destination: np.ndarray
    xyz: np.ndarray
    rpy: np.ndarray

    def __len__(self) -> int:
        return len(self.source)

    def chain(self) -> tuple[np.ndarray, np.ndarray]:
        """Times ``(N+1,)`` and stereo-camera poses ``(N+1, 4, 4)`` relative to the first frame.

        As the SDK's ``interpolate_vo_poses``: the rows are chained in file order, each row's motion
        appended at its source time; the first pose (the identity) is at the first row's
        destination time (where the SDK puts time 0).
        """
        poses = np.empty((len(self) + 1, 4, 4))
        poses[0] = np.eye(4)
        for k, motion in enumerate(pose_from_euler(self.xyz, self.rpy)):
            poses[k + 1] = poses[k] @ motion
        return np.concatenate([self.destination[:1], self.source]), poses

    def poses_at(self, times: np.ndarray) -> InterpolatedPoses:
        """Chained poses at ``times`` (int64 us): linear in translation, slerp in rotation; times outside
        the chain get none (never extrapolated).

        (The SDK's ``interpolate_poses`` floors its interpolation fraction with integer division, so it
        returns the earlier chained pose; deeplo interpolates.) A row may span any time: the chain has no gaps.
        """
        chain_times, poses = self.chain()
        return PoseInterpolator(chain_times, poses, max_gap_us=np.inf)(times)


def read_vo(path: PathLike) -> VoData:
    """Read ``vo/vo.csv``: the SDK's 8-column header, then one motion a row with strictly increasing
    source times, each after its destination time."""
    with open(path, newline="") as file:
        reader = csv.reader(file)
        header = tuple(name.strip() for name in next(reader, []))
        if header != VO_COLUMNS:
            raise _error(path, 1, f"expected header {','.join(VO_COLUMNS)}, got {','.join(header)!r}")
        times, values, lines = [], [], []
        for number, row in enumerate(reader, 2):
            if not row:
                continue
            if len(row) != len(VO_COLUMNS):
                raise _error(path, number, f"expected {len(VO_COLUMNS)} fields, got {len(row)}")
            source, destination = (
                _parse(path, number, name, text, int) for name, text in zip(VO_COLUMNS[:2], row[:2], strict=True)
            )
            if destination >= source:
                raise _error(
                    path, number, f"destination_timestamp {destination} is not before source_timestamp {source}"
                )
            times.append((source, destination))
            values.append(
                [_parse(path, number, name, text, float) for name, text in zip(VO_COLUMNS[2:], row[2:], strict=True)]
            )
            lines.append(number)
    times = np.asarray(times, dtype=np.int64).reshape(-1, 2)
    _check_increasing(path, times[:, 0], lines)
    values = np.asarray(values, dtype=np.float64)
    return VoData(times[:, 0], times[:, 1], values[:, :3], values[:, 3:])


def write_vo(path: PathLike, vo: VoData) -> None:
    """Write ``vo.csv`` with the SDK's header and columns."""
    rows = [",".join(VO_COLUMNS)]
    for s, d, xyz, rpy in zip(vo.source, vo.destination, vo.xyz, vo.rpy, strict=True):
        rows.append(f"{s},{d}," + ",".join(f"{v:.17g}" for v in (*xyz, *rpy)))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(rows) + "\n")


# ------------------------------------------------------------------------------ extrinsics
def read_extrinsics(path: PathLike) -> np.ndarray:
    """``T_vehicle_sensor`` (4x4) from an SDK extrinsics file, one line ``x y z roll pitch yaw``."""
    with open(path) as file:
        fields = file.readline().split()
    if len(fields) != 6:
        raise _error(path, 1, f"expected 6 values 'x y z roll pitch yaw', got {len(fields)}")
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    values = [_parse(path, 1, name, text, float) for name, text in zip(names, fields, strict=True)]
    return pose_from_euler(values[:3], values[3:])


def load_extrinsics(sensor: str, directory: PathLike | None = None) -> np.ndarray:
    """``T_vehicle_sensor`` of ``sensor`` (e.g. ``"lms_front"``, ``"ins"``) from ``directory``
    (default: the SDK copies shipped in ``deeplo/resources/robotcar_extrinsics``)."""
    if directory is not None:
        return read_extrinsics(Path(directory) / f"{sensor}.txt")
    with resources.as_file(_EXTRINSICS.joinpath(f"{sensor}.txt")) as path:
        return read_extrinsics(path)


# ------------------------------------------------------------------------------- traversal
@dataclass(frozen=True)
class Traversal:
    """One traversal folder ``ROOT/<datetime>/``."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    def timestamps(self, sensor: str = "lms_front") -> np.ndarray:
        """The sensor's scan times (int64 us) from ``<sensor>.timestamps``."""
        return read_timestamps(self.path / f"{sensor}.timestamps")

    def ins(self) -> InsData:
        """The rows of ``gps/ins.csv``."""
        return read_ins(self.path / "gps" / "ins.csv")

    def vo(self) -> VoData:
        """The rows of ``vo/vo.csv``."""
        return read_vo(self.path / "vo" / "vo.csv")

    def scan_loader(self, sensor: str, timestamps: np.ndarray) -> ScanLoader:
        """Loader of ``<sensor>/<timestamps[i]>.bin`` by scan index ``i``."""
        return ScanLoader(self.path / sensor, timestamps)
