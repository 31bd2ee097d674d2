"""Point-cloud files deeplo reads itself: KITTI ``.bin``, ``.ply`` (ASCII and binary) and ``.pcd``, one scan a file,
and a folder of them as a `ScanSequence` (what KISS-ICP's ``generic`` dataloader reads, without its chain of
optional mesh libraries).

``.ply`` is parsed here (numpy; the vertex element's x, y, z); ``.pcd`` goes through ``pypcd4`` (the ``kiss`` extra),
which reads its ASCII, binary and LZF-compressed encodings. Points come back as (M, 3) float64 in the file's frame.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deeplo.io.formats.scans import ScanReadError, ScanSequence

CLOUD_SUFFIXES = (".bin", ".ply", ".pcd")
PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
PLY_ORDER = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}
PCD_INSTALL = "pip install 'deeplo[kiss]'"


def read_cloud(path: str | Path) -> np.ndarray:
    """The (M, 3) float64 points of one ``.bin``, ``.ply`` or ``.pcd`` file; `ScanReadError` naming it otherwise."""
    path = Path(path)
    readers = {".bin": _read_bin, ".ply": _read_ply, ".pcd": _read_pcd}
    if path.suffix.lower() not in readers:
        raise ScanReadError(f"{path}: not a point-cloud file deeplo reads ({', '.join(CLOUD_SUFFIXES)})")
    try:
        return readers[path.suffix.lower()](path)
    except OSError as error:
        raise ScanReadError(f"{path}: cannot be read ({error.strerror or error})") from None


def cloud_folder(root: str | Path) -> ScanSequence:
    """The point-cloud files of folder ``root`` as one sequence, in natural name order (``2.ply`` before ``10.ply``);
    the suffix of the first file names the format (as KISS-ICP's generic dataloader). No timestamps, no ground truth."""
    root = Path(root)
    if not root.is_dir():
        raise ScanReadError(f"{root}: not a folder of point-cloud files")
    files = _natural_order(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in CLOUD_SUFFIXES)
    if not files:
        raise ScanReadError(f"{root}: no {', '.join(CLOUD_SUFFIXES)} files in it")
    files = tuple(p for p in files if p.suffix.lower() == files[0].suffix.lower())
    count = len(files)
    return ScanSequence(
        root.name,
        str(root),
        np.arange(count),
        np.full(count, np.nan),
        np.full((count, 4, 4), np.nan),
        _FileReader(files),
    )


@dataclass(frozen=True)
class _FileReader:
    """Scan ``k`` of a list of point-cloud files (picklable, for Dask workers)."""

    paths: tuple[Path, ...]

    def __call__(self, k: int) -> np.ndarray:
        return read_cloud(self.paths[k])


def _natural_order(paths: Iterable[Path]) -> list[Path]:
    return sorted(paths, key=lambda p: [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", p.name)])


def _read_bin(path: Path) -> np.ndarray:
    """KITTI's layout: float32 x, y, z, reflectance."""
    values = np.fromfile(path, dtype="<f4")
    if values.size % 4:
        raise ScanReadError(f"{path}: {values.size} float32 values, not a multiple of 4 (x, y, z, reflectance)")
    return values.reshape(-1, 4)[:, :3].astype(np.float64)


def _read_ply(path: Path) -> np.ndarray:
    """The x, y, z of a PLY file's vertex element (the first element: every other is skipped)."""
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ScanReadError(f"{path}: no PLY header (a file starting 'ply' and ending its header with 'end_header')")
    body = data[data.index(b"\n", end) + 1 :]
    encoding, count, dtype = _ply_vertex_layout(path, data[:end].decode("ascii", "replace").splitlines())
    if encoding == "ascii":
        rows = body.decode("ascii", "replace").split("\n", count)[:count]
        vertex = np.loadtxt(rows, dtype=np.float64, ndmin=2)[:, [dtype.names.index(axis) for axis in "xyz"]]
    else:
        if len(body) < count * dtype.itemsize:
            raise ScanReadError(
                f"{path}: {count} vertices of {dtype.itemsize} bytes announced, {len(body)} bytes follow"
            )
        records = np.frombuffer(body, dtype=dtype, count=count)
        vertex = np.column_stack([records[axis].astype(np.float64) for axis in "xyz"])
    return vertex.reshape(-1, 3)


def _ply_vertex_layout(path: Path, header: list[str]) -> tuple[str, int, np.dtype]:
    """``(encoding, vertex count, record dtype)`` from a PLY header's lines; the vertex element must come first."""
    fields = [line.split() for line in header[1:] if line.strip() and not line.startswith(("comment", "obj_info"))]
    formats = [f[1] for f in fields if f[0] == "format" and len(f) > 1]
    elements = [k for k, f in enumerate(fields) if f[0] == "element"]
    if not formats or formats[0] not in PLY_ORDER:
        raise ScanReadError(f"{path}: PLY format {formats[:1]} is none of {', '.join(PLY_ORDER)}")
    if not elements or fields[elements[0]][1:2] != ["vertex"]:
        raise ScanReadError(f"{path}: the first PLY element is not 'vertex'")
    following = (elements[1:] + [len(fields)])[0]
    properties = [f for f in fields[elements[0] + 1 : following] if f[0] == "property"]
    if any(f[1] == "list" or f[1] not in PLY_TYPES for f in properties) or not {"x", "y", "z"} <= {
        f[-1] for f in properties
    }:
        raise ScanReadError(
            f"{path}: the PLY vertex needs scalar x, y and z properties, has {[' '.join(f[1:]) for f in properties]}"
        )
    order = PLY_ORDER[formats[0]] or "="
    dtype = np.dtype([(f[2], order + PLY_TYPES[f[1]]) for f in properties])
    return formats[0], int(fields[elements[0]][2]), dtype


def _read_pcd(path: Path) -> np.ndarray:
    try:
        from pypcd4 import PointCloud
    except ImportError:
        raise ScanReadError(f"{path}: reading .pcd files needs pypcd4: {PCD_INSTALL}") from None
    try:
        cloud = PointCloud.from_path(path)
    except (ValueError, KeyError, IndexError, TypeError) as error:
        raise ScanReadError(f"{path}: not a PCD file pypcd4 reads ({type(error).__name__}: {error})") from None
    if not {"x", "y", "z"} <= set(cloud.fields):
        raise ScanReadError(f"{path}: the PCD file has fields {list(cloud.fields)}, no x, y and z")
    return cloud.numpy(("x", "y", "z")).astype(np.float64).reshape(-1, 3)
