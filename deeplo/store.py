"""The Zarr (v3) store of vertex and normal maps: one group per sequence or traversal.

Per group, along a first axis of N frames: ``vertex`` (N, 3, H, W) float32, ``normal``
(N, 3, H, W) float16 (quantized codec) or float32 (lossless), ``pose`` (N, 4, 4) float64 ``T_world_sensor`` (NaN without ground truth),
``timestamp`` (N,) float64 seconds, ``source_index`` (N,) int64 and ``done`` (N,)
bool. Maps have one frame per chunk (the unit a reader fetches, in about a
millisecond). Workers write blocks of ``frames_per_block`` frames; with
``sharded`` a block is one shard file (fewer, larger objects for object stores).

``done`` is written last for each block, which makes a stage resumable: a block
is either fully written and marked, or rewritten on the next run.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import multiprocessing
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import zarr
from zarr.codecs.numcodecs import FixedScaleOffset
from zarr.codecs import BloscCodec

import deeplo
from deeplo.normals import NormalParams
from deeplo.projection import ProjectionParams

# Quantised maps use numcodecs' fixed-scale codec and readers use consolidated metadata: both work
# with zarr-python (the only reader deeplo needs), which warns about them on every open.
warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr version 3 specification")
warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part in the Zarr format 3")
FAST_PIPELINE = "zarrs.ZarrsCodecPipeline"  # zarr-python's codec pipeline in Rust (`pip install deeplo[fast]`)

MAP_ARRAYS = ("vertex", "normal")
PARAMETER_KEYS = ("projection", "normals", "codec", "frames_per_block", "sharded", "source_index_digest")


class StoreMismatchError(ValueError):
    """An existing group was written with other parameters or frames."""


@dataclass(frozen=True)
class MapCodec:
    """How maps are encoded, then compressed (blosc ``compressor`` at ``level``).

    ``quantized``: vertices as int16 multiples of ``vertex_step`` metres (error at most half a
    step; range +-32767 steps, 128 m at the default step; decoded to float32 by zarr) and unit
    normals as float16 (error under 0.03 deg; zarr needs no filter for them, which makes them
    about 1 ms a frame cheaper to write and read than an int16 filter). ``lossless``: float32.
    """

    name: str = "quantized"
    vertex_step: float = 1.0 / 256.0
    compressor: str = "lz4"
    level: int = 5

    def __post_init__(self) -> None:
        if self.name not in ("quantized", "lossless"):
            raise ValueError(f"codec name must be 'quantized' or 'lossless', got {self.name!r}")
        if self.vertex_step <= 0:
            raise ValueError("codec vertex_step must be positive")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def dtype(self, array_name: str) -> str:
        """The stored dtype of a map array (what a reader gets)."""
        return "float16" if self.name == "quantized" and array_name == "normal" else "float32"

    def on_grid(self, array_name: str, values: np.ndarray) -> np.ndarray:
        """Quantized vertices snapped to their grid, rounding half to even as numcodecs does: then every codec
        pipeline (zarr-python's, zarrs') encodes the same integers. Other arrays as they are."""
        if self.name != "quantized" or array_name != "vertex":
            return values
        snapped = values / np.float32(self.vertex_step)  # one new array, then in place
        np.round(snapped, out=snapped)
        snapped *= np.float32(self.vertex_step)
        return snapped

    def max_abs(self, array_name: str) -> float:
        """Largest vertex magnitude the encoding represents (inf when lossless)."""
        quantized_vertex = self.name == "quantized" and array_name == "vertex"
        return np.iinfo(np.int16).max * self.vertex_step if quantized_vertex else np.inf

    def zarr_codecs(self, array_name: str) -> dict[str, Any]:
        if self.name == "lossless":
            return {"filters": None, "compressors": [self._blosc(typesize=4)]}
        if array_name == "normal":
            return {"filters": None, "compressors": [self._blosc(typesize=2)]}
        quantise = FixedScaleOffset(offset=0, scale=1.0 / self.vertex_step, dtype="<f4", astype="<i2")
        return {"filters": [quantise], "compressors": [self._blosc(typesize=2)]}

    def _blosc(self, typesize: int) -> BloscCodec:
        return BloscCodec(cname=self.compressor, clevel=self.level, shuffle="shuffle", typesize=typesize)


@dataclass(frozen=True)
class GroupLayout:
    """Everything that fixes a group's content: if any of it differs, the group must be rebuilt."""

    projection: ProjectionParams
    normals: NormalParams
    codec: MapCodec
    frames_per_block: int = 32
    sharded: bool = False

    def attributes(self, source_index: np.ndarray) -> dict[str, Any]:
        return {
            "projection": self.projection.as_dict(),
            "normals": self.normals.as_dict(),
            "codec": self.codec.as_dict(),
            "frames_per_block": self.frames_per_block,
            "sharded": self.sharded,
            "source_index_digest": _digest(source_index),
        }


@dataclass(frozen=True)
class FrameTable:
    """The per-frame metadata of a group, known before any map is computed."""

    pose: np.ndarray
    timestamp: np.ndarray
    source_index: np.ndarray

    def __len__(self) -> int:
        return len(self.source_index)


def open_store(url: str, mode: str = "r", consolidated: bool = True) -> zarr.Group:
    """Open a store root by path or fsspec URL.

    Stages pass ``consolidated=False``: consolidated metadata is stale while they run.
    ``file://`` URLs are opened as local paths (fsspec's local file system creates no folders).
    """
    local = url.removeprefix("file://")
    return zarr.open_group(local, mode=mode, use_consolidated=None if consolidated else False)


@contextlib.contextmanager
def fast_codecs() -> Iterator[None]:
    """Arrays opened inside read and write through zarrs, when installed, in worker processes: half the CPU per chunk.

    Only in processes multiprocessing started (Dask's workers, DataLoader workers), which fork no
    children: once zarrs' Rust thread pool runs in a process, the children it forks hang on their
    first read, so a top-level process (a training script, a test run, a threads-only Dask client)
    keeps zarr-python's pipeline. zarrs falls back to it where it cannot (fsspec stores: s3://).
    The store is the same either way.
    """
    if multiprocessing.parent_process() is None or importlib.util.find_spec("zarrs") is None:
        yield
        return
    with zarr.config.set({"codec_pipeline.path": FAST_PIPELINE}):
        yield


def open_group(url: str, group: str) -> zarr.Group:
    """Open one group of a store for reading."""
    root = open_store(url)
    if group not in root:
        raise KeyError(f"{url}: no group {group!r} (has {sorted(root.group_keys())})")
    return root[group]


def prepare_group(
    url: str,
    group: str,
    layout: GroupLayout,
    frames: FrameTable,
    attributes: dict[str, Any],
    overwrite: bool = False,
) -> bool:
    """Create ``url/group`` for ``frames``, or check that the existing one matches.

    Returns True when a new group was created, False when an existing matching group
    is reused (resume). Raises `StoreMismatchError` when it exists with other
    parameters or frames and ``overwrite`` is False; nothing is changed then.
    """
    root = open_store(url, mode="a", consolidated=False)
    wanted = {**layout.attributes(frames.source_index)}
    if group in root and not overwrite:
        existing = dict(root[group].attrs)
        for key in PARAMETER_KEYS:
            if existing.get(key) != _jsonable(wanted[key]):
                raise StoreMismatchError(
                    f"{url}/{group}: existing group has a different {key} "
                    f"({existing.get(key)!r} vs {_jsonable(wanted[key])!r}); rerun with --overwrite to rebuild it"
                )
        return False
    target = root.create_group(group, overwrite=True)
    target.attrs.update({**attributes, **wanted, "deeplo_version": deeplo.__version__})
    n = len(frames)
    block = layout.frames_per_block
    height, width = layout.projection.height, layout.projection.width
    for name in MAP_ARRAYS:
        target.create_array(
            name,
            shape=(n, 3, height, width),
            dtype=layout.codec.dtype(name),
            chunks=(1, 3, height, width),
            shards=(block, 3, height, width) if layout.sharded else None,
            fill_value=0.0,
            dimension_names=("frame", "xyz", "row", "column"),
            **layout.codec.zarr_codecs(name),
        )
    target.create_array("pose", data=np.asarray(frames.pose, dtype=np.float64), chunks=(max(n, 1), 4, 4))
    target.create_array("timestamp", data=np.asarray(frames.timestamp, dtype=np.float64), chunks=(max(n, 1),))
    target.create_array("source_index", data=np.asarray(frames.source_index, dtype=np.int64), chunks=(max(n, 1),))
    target.create_array("done", shape=(n,), dtype="bool", chunks=(block,), fill_value=False)
    return True


def pending_blocks(url: str, group: str) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks of ``group`` not yet marked done."""
    target = open_store(url, consolidated=False)[group]
    block = int(target.attrs["frames_per_block"])
    done = target["done"][:]
    blocks = [(start, min(start + block, len(done))) for start in range(0, len(done), block)]
    return [(start, stop) for start, stop in blocks if not done[start:stop].all()]


def write_block(url: str, group: str, start: int, maps: dict[str, np.ndarray]) -> int:
    """Write a block of maps from a worker, then mark it done. Returns bytes written."""
    target = open_store(url, mode="r+", consolidated=False)[group]
    codec = MapCodec(**target.attrs["codec"])
    stop = start + len(maps["vertex"])
    if start % int(target.attrs["frames_per_block"]):
        raise ValueError(f"block start {start} is not aligned to the blocks of {url}/{group}")
    for name in MAP_ARRAYS:
        peak = float(np.abs(maps[name]).max(initial=0.0))
        if peak > codec.max_abs(name):
            raise ValueError(
                f"{url}/{group}: {name} value {peak:.1f} exceeds the {codec.name} codec's range "
                f"(+-{codec.max_abs(name):.1f}); use a larger step or the lossless codec"
            )
        target[name][start:stop] = codec.on_grid(name, maps[name])
    target["done"][start:stop] = True
    return int(sum(maps[name].nbytes for name in MAP_ARRAYS))


def finalize(url: str) -> None:
    """Consolidate the store's metadata so readers open it with one request."""
    zarr.consolidate_metadata(url)


def read_layout(group: zarr.Group) -> GroupLayout:
    """The projection, normal and codec parameters a group was written with."""
    attrs = group.attrs
    projection = {k: v for k, v in attrs["projection"].items() if k not in ("width", "height")}
    return GroupLayout(
        projection=ProjectionParams(**projection),
        normals=NormalParams(**attrs["normals"]),
        codec=MapCodec(**attrs["codec"]),
        frames_per_block=int(attrs["frames_per_block"]),
        sharded=bool(attrs["sharded"]),
    )


def stored_bytes(url: str, group: str) -> int:
    """Bytes the group's map arrays occupy in the store."""
    target = open_store(url, consolidated=False)[group]
    return int(sum(target[name].nbytes_stored() for name in MAP_ARRAYS))


def _digest(source_index: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(source_index, dtype=np.int64).tobytes()).hexdigest()


def _jsonable(value: Any) -> Any:
    """The value as it reads back from group attributes (JSON round trip)."""
    return json.loads(json.dumps(value))
