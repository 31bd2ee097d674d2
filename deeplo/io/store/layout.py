"""The layout of a group: its arrays, how maps are encoded (`MapCodec`), what fixes its content (`GroupLayout`),
its per-frame metadata (`FrameTable`), and the errors a store raises."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec, Crc32cCodec
from zarr.codecs.numcodecs import FixedScaleOffset

from deeplo.config.settings import check, setting
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams

MAP_ARRAYS = ("vertex", "normal")

PARAMETER_KEYS = ("projection", "normals", "codec", "frames_per_block", "sharded", "source_index_digest")

MARKER_KEYS = (*PARAMETER_KEYS, "deeplo_version")  # written last when a group is created: it is complete

GROUP_ARRAYS = (
    *MAP_ARRAYS,
    "pose",
    "timestamp",
    "source_index",
    "done",
)  # every group has them ("occupied" came later)

TABLE_ARRAYS = ("pose", "timestamp", "source_index")  # written whole when a group is created: every chunk exists

BLOCK_ARRAYS = ("occupied", "done")  # written with each block of maps: a chunk exists once its block is done

MAX_FRAMES = 10_000_000  # frames of one group: 11 days of scans at 10 Hz; store metadata claiming more are damaged

MAX_PIXELS = 1 << 24  # pixels of one map (KITTI's: 52 x 720)

DAMAGED = "the store's metadata are damaged: rebuild the group (--overwrite)"

SPARSE_SHARE = 0.01  # a frame with fewer filled pixels than this share of the image is near-empty

LOSSLESS_LIMIT = 1e6  # metres: larger coordinates are corrupt (no LiDAR measures 1000 km), dropped before projection


class StoreError(ValueError):
    """A store or group is missing, unreadable or damaged."""


class StoreUnavailable(StoreError):
    """A store's object storage does not answer, or refuses the credentials."""


class StoreMismatchError(ValueError):
    """An existing group was written with other parameters, frames or inputs."""


@dataclass(frozen=True)
class Damage:
    """A chunk of an array that is missing or does not decode: the frame it holds (or frames ``frame..last``)."""

    frame: int
    array: str
    problem: str
    last: int | None = None  # the chunk's last frame, where it holds several

    def __str__(self) -> str:
        frames = (
            f"frames {self.frame}-{self.last}"
            if self.last is not None and self.last > self.frame
            else f"frame {self.frame}"
        )
        return f"{frames} {self.array}: {self.problem}"


class DamagedChunk(StoreError):
    """A map chunk that a reader needs is missing or does not decode; ``damage`` names the frame."""

    def __init__(self, damage: Damage) -> None:
        super().__init__(str(damage))
        self.damage = damage


@dataclass(frozen=True)
class MapCodec:
    """How maps are encoded, then compressed (blosc ``compressor`` at ``level``).

    ``quantized``: vertices as int16 multiples of ``vertex_step`` metres (error at most half a
    step; range +-32767 steps, 128 m at the default step; decoded to float32 by zarr) and unit
    normals as float16 (error under 0.03 deg; zarr needs no filter for them, which makes them
    about 1 ms a frame cheaper to write and read than an int16 filter). ``lossless``: float32.
    """

    name: str = setting(
        "quantized",
        "quantized (int16 vertices, float16 normals) or lossless (float32).",
        choices=("quantized", "lossless"),
    )
    vertex_step: float = setting(1.0 / 256.0, "Metres a quantized vertex step.", low=0, low_open=True, high=1.0)
    compressor: str = setting("lz4", "The blosc compressor.", choices=("blosclz", "lz4", "lz4hc", "zlib", "zstd"))
    level: int = setting(5, "The blosc compression level.", low=0, high=9)

    def __post_init__(self) -> None:
        check(self)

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

    @property
    def coordinate_limit(self) -> float:
        """Largest point coordinate (m, per axis) a stage keeps: the quantized range, or `LOSSLESS_LIMIT`."""
        return min(self.max_abs("vertex"), LOSSLESS_LIMIT)

    def zarr_codecs(self, array_name: str) -> dict[str, Any]:
        """Filters and compressors of a map array; every chunk ends in its crc32c."""
        if self.name == "lossless":
            return {"filters": None, "compressors": self._compressors(typesize=4)}
        if array_name == "normal":
            return {"filters": None, "compressors": self._compressors(typesize=2)}
        quantise = FixedScaleOffset(offset=0, scale=1.0 / self.vertex_step, dtype="<f4", astype="<i2")
        return {"filters": [quantise], "compressors": self._compressors(typesize=2)}

    def _compressors(self, typesize: int) -> list:
        blosc = BloscCodec(cname=self.compressor, clevel=self.level, shuffle="shuffle", typesize=typesize)
        return [blosc, Crc32cCodec()]


@dataclass(frozen=True)
class GroupLayout:
    """Everything that fixes a group's content: if any of it differs, the group must be rebuilt."""

    projection: ProjectionParams
    normals: NormalParams
    codec: MapCodec
    frames_per_block: int = setting(32, "Frames one worker task writes (and marks done) at once.", low=1, high=1024)
    sharded: bool = setting(False, "One shard file a block and array (object stores) instead of one file a frame.")

    def __post_init__(self) -> None:
        check(self)

    def attributes(self, source_index: np.ndarray) -> dict[str, Any]:
        return {
            "projection": self.projection.as_dict(),
            "normals": self.normals.as_dict(),
            "codec": self.codec.as_dict(),
            "frames_per_block": self.frames_per_block,
            "sharded": self.sharded,
            "source_index_digest": source_digest(source_index),
        }


@dataclass(frozen=True)
class FrameTable:
    """The per-frame metadata of a group, known before any map is computed."""

    pose: np.ndarray
    timestamp: np.ndarray
    source_index: np.ndarray

    def __len__(self) -> int:
        return len(self.source_index)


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


def source_digest(source_index: np.ndarray) -> str:
    """The sha1 of a group's source indices, which `GroupLayout.attributes` records."""
    return hashlib.sha1(np.ascontiguousarray(source_index, dtype=np.int64).tobytes()).hexdigest()


def jsonable(value: Any) -> Any:
    """The value as it reads back from group attributes (JSON round trip)."""
    return json.loads(json.dumps(value))
