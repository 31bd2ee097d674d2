"""The Zarr (v3) store of vertex and normal maps: one group per sequence or traversal.

Per group, along a first axis of N frames: ``vertex`` (N, 3, H, W) float32, ``normal``
(N, 3, H, W) float16 (quantized codec) or float32 (lossless), ``pose`` (N, 4, 4) float64 ``T_world_sensor`` (NaN without ground truth),
``timestamp`` (N,) float64 seconds, ``source_index`` (N,) int64 and ``done`` (N,)
bool. Maps have one frame per chunk (the unit a reader fetches, in about a
millisecond). Workers write blocks of ``frames_per_block`` frames; with
``sharded`` a block is one shard file (fewer, larger objects for object stores).

``done`` is written last for each block, which makes a stage resumable: a block
is either fully written and marked, or rewritten on the next run. ``occupied`` (N,) int32
counts each frame's filled pixels, so empty and near-empty frames are known.

Integrity is checked, not assumed: map chunks end in a crc32c checksum (zarr v3's
``crc32c`` codec), every map chunk of a done frame is written (zeros too), and
`damaged_frames` finds done frames whose chunks are missing or do not decode. The group
records a digest of the raw inputs it was built from (``inputs``), so a changed input is noticed.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import multiprocessing
import os
import shutil
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import fsspec
import google_crc32c
import numpy as np
import zarr
from numcodecs import Blosc, blosc
from zarr.codecs import BloscCodec, Crc32cCodec
from zarr.codecs.numcodecs import FixedScaleOffset
from zarr.core.sync import sync

import deeplo
from deeplo.half import to_float16
from deeplo.normals import NormalParams
from deeplo.projection import ProjectionParams
from deeplo.settings import check, setting

# Quantised maps use numcodecs' fixed-scale codec and readers use consolidated metadata: both work
# with zarr-python (the only reader deeplo needs), which warns about them on every open.
warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr version 3 specification")
warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part in the Zarr format 3")
warnings.filterwarnings("ignore", message=r"Object at .*\.lock is not recognized")  # writers' locks (`deeplo.lock`)
FAST_PIPELINE = "zarrs.ZarrsCodecPipeline"  # zarr-python's codec pipeline in Rust (`pip install deeplo[fast]`)

MAP_ARRAYS = ("vertex", "normal")
PARAMETER_KEYS = ("projection", "normals", "codec", "frames_per_block", "sharded", "source_index_digest")
MARKER_KEYS = (*PARAMETER_KEYS, "deeplo_version")  # written last when a group is created: it is complete
GROUP_ARRAYS = (*MAP_ARRAYS, "pose", "timestamp", "source_index", "done")  # every group has them ("occupied" came later)
MAX_FRAMES = 10_000_000  # frames of one group: 11 days of scans at 10 Hz; store metadata claiming more are damaged
MAX_PIXELS = 1 << 24  # pixels of one map (KITTI's: 52 x 720)
DAMAGED = "the store's metadata are damaged: rebuild the group (--overwrite)"
SPARSE_SHARE = 0.01  # a frame with fewer filled pixels than this share of the image is near-empty
LOSSLESS_LIMIT = 1e6  # metres: larger coordinates are corrupt (no LiDAR measures 1000 km), dropped before projection
SHUFFLES = {"noshuffle": Blosc.NOSHUFFLE, "shuffle": Blosc.SHUFFLE, "bitshuffle": Blosc.BITSHUFFLE}  # blosc configuration names
EXTRAS = {"s3": "s3", "gs": "gcs", "gcs": "gcs", "az": "azure", "abfs": "azure"}  # URL scheme -> fsspec package hint


class StoreError(ValueError):
    """A store or group is missing, unreadable or damaged."""


class StoreMismatchError(ValueError):
    """An existing group was written with other parameters, frames or inputs."""


@dataclass(frozen=True)
class Damage:
    """A done frame whose map chunk is missing or does not decode."""

    frame: int
    array: str
    problem: str

    def __str__(self) -> str:
        return f"frame {self.frame} {self.array}: {self.problem}"


@dataclass(frozen=True)
class MapCodec:
    """How maps are encoded, then compressed (blosc ``compressor`` at ``level``).

    ``quantized``: vertices as int16 multiples of ``vertex_step`` metres (error at most half a
    step; range +-32767 steps, 128 m at the default step; decoded to float32 by zarr) and unit
    normals as float16 (error under 0.03 deg; zarr needs no filter for them, which makes them
    about 1 ms a frame cheaper to write and read than an int16 filter). ``lossless``: float32.
    """

    name: str = setting("quantized", "quantized (int16 vertices, float16 normals) or lossless (float32).", choices=("quantized", "lossless"))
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
    """Open a store root by path or fsspec URL; `StoreError` when there is none to read or its scheme's package is missing.

    Stages pass ``consolidated=False``: consolidated metadata is stale while they run.
    ``file://`` URLs are opened as local paths (fsspec's local file system creates no folders).
    """
    local = url.removeprefix("file://")
    check_scheme(local)
    try:
        return zarr.open_group(local, mode=mode, use_consolidated=None if consolidated else False)
    except (FileNotFoundError, zarr.errors.GroupNotFoundError, zarr.errors.NodeTypeValidationError):
        raise StoreError(f"{url}: no zarr store there") from None


def check_scheme(url: str) -> None:
    """`StoreError` naming what to install when the URL's scheme has no fsspec file system here."""
    scheme = url.split("://", 1)[0] if "://" in url else "file"
    try:
        fsspec.get_filesystem_class(scheme)
    except (ImportError, ValueError):
        extra = EXTRAS.get(scheme)
        hint = f"pip install 'deeplo[{extra}]'" if extra == "s3" else f"install the fsspec package for {scheme}:// ({extra or scheme}fs)"
        raise StoreError(f"{url}: {scheme}:// stores need a package that is not installed: {hint}") from None


def check_writable(url: str) -> None:
    """Refuse an output store path that cannot become a store: one line naming the path and why.

    A `StoreError`. Local paths only (an object store answers for itself): not a file, not a non-empty folder
    that is no zarr store, not under a file, and in a folder this user may write.
    """
    check_scheme(url)
    if "://" in url.removeprefix("file://"):
        return
    path = Path(url.removeprefix("file://"))
    if path.is_file():
        raise StoreError(f"{path}: is a file, not a store folder")
    if path.is_dir():
        if not (path / "zarr.json").is_file() and any(p.suffix != ".lock" for p in path.iterdir()):  # a lock: a first run cut short
            raise StoreError(f"{path}: a non-empty folder that is not a zarr store; give a new or empty folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise StoreError(f"{path}: no permission to write there")
        return
    parent = next(p for p in path.parents if p.exists())
    if not parent.is_dir():
        raise StoreError(f"{path}: cannot be created, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise StoreError(f"{path}: cannot be created, no permission to write in {parent}")


def use_storage_options(options: Mapping[str, Any], protocol: str = "s3") -> None:
    """Keyword arguments for the file system of ``protocol:// `` stores (s3fs: endpoint_url, key, secret, anon, ...),
    for this process and the processes it starts (Dask's local workers, DataLoader workers: through ``FSSPEC_S3``)."""
    merged = {**fsspec.config.conf.get(protocol, {}), **options}
    fsspec.config.conf[protocol] = merged
    os.environ[f"FSSPEC_{protocol.upper()}"] = json.dumps(merged)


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
    """Open one group of a store for reading; `StoreError` naming the store when it is not there, or when it is not
    the group deeplo writes (`check_group`)."""
    root = open_store(url)
    if group not in root:
        raise StoreError(f"{url}: no group {group!r} (has {sorted(root.group_keys())})")
    return check_group(url, group, root[group])


def stage_group(url: str, group: str) -> zarr.Group:
    """A group as a running stage reads it (no consolidated metadata), checked (`check_group`)."""
    root = open_store(url, consolidated=False)
    if group not in root:
        raise StoreError(f"{url}: no group {group!r} (has {sorted(root.group_keys())})")
    return check_group(url, group, root[group])


def partial_group(node: zarr.Group) -> bool:
    """Whether a group lacks the arrays or the attributes deeplo writes (last) when it creates one: a creation cut short."""
    return not all(key in node.attrs for key in MARKER_KEYS) or not all(name in node for name in GROUP_ARRAYS)


def check_group(url: str, group: str, node: zarr.Group) -> zarr.Group:
    """The group when its arrays have the shapes and chunks deeplo writes, read from their metadata before anything is
    allocated; else `StoreError` naming the array and what is wrong (a damaged or foreign ``zarr.json``)."""
    where = f"{url}/{group}"
    if partial_group(node):
        raise StoreError(f"{where}: a group left partly created (arrays or attributes missing); "
                         "rerun the stage that builds it to finish it")
    try:
        projection, block = node.attrs["projection"], int(node.attrs["frames_per_block"])
        height, width = int(projection["height"]), int(projection["width"])
    except (KeyError, TypeError, ValueError):
        raise StoreError(f"{where}: attributes projection and frames_per_block are not what deeplo writes; {DAMAGED}") from None
    n = node["done"].shape[0] if node["done"].ndim == 1 else -1
    if not 0 <= n <= MAX_FRAMES or not 1 <= block <= MAX_FRAMES or not 0 < height * width <= MAX_PIXELS:
        raise StoreError(f"{where}: metadata claim {n} frames of {height} x {width} pixels in blocks of {block}, "
                         f"beyond what deeplo writes (at most {MAX_FRAMES} frames of {MAX_PIXELS} pixels); {DAMAGED}")
    image, first = (3, height, width), max(n, block, 1)  # no chunk or shard spans more than a group's frames
    wanted = {**{name: (n, *image) for name in MAP_ARRAYS}, "pose": (n, 4, 4), "timestamp": (n,), "source_index": (n,),
              "occupied": (n,), "done": (n,)}
    for name, shape in wanted.items():
        if name not in node:
            continue  # groups built before ``occupied``
        array = node[name]
        chunked = len(array.chunks) == len(shape) and array.chunks[1:] == shape[1:] and 1 <= array.chunks[0] <= first \
            and (name not in MAP_ARRAYS or array.chunks[0] == 1)
        sharded = array.shards is None or (array.shards[1:] == shape[1:] and 1 <= array.shards[0] <= first)
        if array.shape != shape or not chunked or not sharded:
            raise StoreError(f"{where}/{name}: shape {array.shape} in chunks {array.chunks} is not what deeplo writes "
                             f"(shape {shape}); {DAMAGED}")
    return node


def prepare_group(
    url: str,
    group: str,
    layout: GroupLayout,
    frames: FrameTable,
    attributes: dict[str, Any],
    overwrite: bool = False,
    inputs: Mapping[str, str] | None = None,
    notice: Callable[[str], None] = print,
) -> bool:
    """Create ``url/group`` for ``frames``, or check that the existing one matches.

    The arrays are created first and the attributes last, so a creation cut short at any point leaves a group
    `partial_group` finds; it is created afresh (``notice`` says so). An existing group whose metadata are not what
    deeplo writes (`check_group`) is refused.

    ``inputs`` (`input_digest`) is recorded and, on a rerun, compared with what the group records.
    Returns True when a new group was created, False when an existing matching group
    is reused (resume). Raises `StoreMismatchError` when it exists with other
    parameters, frames or inputs and ``overwrite`` is False; nothing is changed then.
    """
    root = open_store(url, mode="a", consolidated=False)
    wanted = {**layout.attributes(frames.source_index)}
    if group in root and not overwrite and partial_group(root[group]):
        notice(f"{url}/{group}: a group left partly created by an interrupted run (no block written yet); creating it afresh")
    elif group in root and not overwrite:
        try:
            check_group(url, group, root[group])
        except StoreError as error:
            raise StoreMismatchError(str(error)) from None
        existing = dict(root[group].attrs)
        for key in PARAMETER_KEYS:
            if existing.get(key) != _jsonable(wanted[key]):
                raise StoreMismatchError(
                    f"{url}/{group}: existing group has a different {key} "
                    f"({existing.get(key)!r} vs {_jsonable(wanted[key])!r}); rerun with --overwrite to rebuild it"
                )
        if inputs is not None:
            _check_inputs(url, group, existing.get("inputs"), dict(inputs))
        return False
    if group in root and isinstance(root.store, zarr.storage.LocalStore):  # zarr deletes file by file: 1 ms a chunk
        shutil.rmtree(Path(root.store.root) / root.path / group)
    target = root.create_group(group, overwrite=True)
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
    target.create_array("occupied", shape=(n,), dtype="int32", chunks=(block,), fill_value=0)
    target.create_array("done", shape=(n,), dtype="bool", chunks=(block,), fill_value=False)
    # the attributes last: a group that has them is complete (`partial_group`), so a creation cut short is redone
    target.attrs.update({**attributes, **wanted, "inputs": dict(inputs or {}), "deeplo_version": deeplo.__version__})
    return True


def input_digest(files: Mapping[str, Path | None], scans: Mapping[str, Sequence[Path]]) -> dict[str, str]:
    """What a group is built from: sha1 of each named file's content ("absent" when None or missing),
    and per named set of scans one sha1 of their names, sizes and modification times."""
    digest = {}
    for label, path in files.items():
        digest[label] = hashlib.sha1(path.read_bytes()).hexdigest() if path is not None and path.is_file() else "absent"
    for label, paths in scans.items():
        stats = [(p.name, (st := os.stat(p)).st_size, st.st_mtime_ns) for p in paths]
        digest[label] = hashlib.sha1(json.dumps(stats).encode()).hexdigest()
    return digest


def _check_inputs(url: str, group: str, recorded: dict[str, str] | None, wanted: dict[str, str]) -> None:
    if recorded is None:
        raise StoreMismatchError(f"{url}/{group}: the group records no digest of its inputs (built by an older deeplo), "
                                 "so changed inputs cannot be ruled out; rerun with --overwrite to rebuild it")
    changed = [label for label in dict.fromkeys([*recorded, *wanted]) if recorded.get(label) != wanted.get(label)]
    if changed:
        raise StoreMismatchError(f"{url}/{group}: inputs changed since the group was built: {', '.join(changed)}; "
                                 "rerun with --overwrite to rebuild it")


def pending_blocks(url: str, group: str, damaged: Sequence[Damage] = ()) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks of ``group`` not yet marked done, or holding a ``damaged`` frame."""
    target = stage_group(url, group)
    block = int(target.attrs["frames_per_block"])
    done = target["done"][:]
    for damage in damaged:
        done[damage.frame] = False
    blocks = [(start, min(start + block, len(done))) for start in range(0, len(done), block)]
    return [(start, stop) for start, stop in blocks if not done[start:stop].all()]


def write_block(url: str, group: str, start: int, maps: dict[str, np.ndarray], occupied: np.ndarray | None = None) -> int:
    """Write a block of maps (every chunk, empty ones too) and the frames' ``occupied`` pixel counts from a worker,
    then mark it done. Returns bytes written."""
    with zarr.config.set({"array.write_empty_chunks": True}):  # a done frame's chunks always exist
        target = open_store(url, mode="r+", consolidated=False)[group]
        codec = MapCodec(**target.attrs["codec"])
        stop = start + len(maps["vertex"])
        if start % int(target.attrs["frames_per_block"]):
            raise ValueError(f"block start {start} is not aligned to the blocks of {url}/{group}")
        for name in MAP_ARRAYS:
            peak = max(float(maps[name].max(initial=0.0)), -float(maps[name].min(initial=0.0)))  # no |values| copy
            if peak > codec.max_abs(name):
                raise ValueError(
                    f"{url}/{group}: {name} value {peak:.1f} exceeds the {codec.name} codec's range "
                    f"(+-{codec.max_abs(name):.1f}); use a larger step or the lossless codec"
                )
            chunks = FrameChunks(target[name])  # which quantises itself when it writes the chunks
            chunks.write(start, maps[name] if chunks.direct else codec.on_grid(name, maps[name]))
        if occupied is not None and "occupied" in target:
            target["occupied"][start:stop] = occupied
        target["done"][start:stop] = True
    return int(sum(maps[name].nbytes for name in MAP_ARRAYS))


def sparse(occupied: np.ndarray, pixels: int) -> np.ndarray:
    """Which frames are empty or near-empty: fewer filled pixels than `SPARSE_SHARE` of the image's ``pixels``."""
    return np.asarray(occupied) < SPARSE_SHARE * pixels


def sparse_frames(group: zarr.Group) -> np.ndarray:
    """The done frames of a group flagged empty or near-empty (none for groups that predate ``occupied``)."""
    if "occupied" not in group:
        return np.zeros(0, np.int64)
    pixels = int(np.prod(group["vertex"].shape[2:]))
    return np.flatnonzero(group["done"][:] & sparse(group["occupied"][:], pixels))


def missing_chunks(group: zarr.Group, frames: np.ndarray) -> list[Damage]:
    """The ``frames`` (done ones) whose map chunk is not in the store (zarr would read them as zeros)."""
    damage = []
    for name in MAP_ARRAYS:
        array = group[name]
        present = _chunk_keys(array)
        damage += [Damage(int(t), name, "chunk missing") for t in frames if _chunk_key(array, int(t)) not in present]
    return sorted(damage, key=lambda d: (d.frame, d.array))


def _chunk_key(array: zarr.Array, frame: int) -> str:
    """The key (relative to the array) of the chunk, or shard, holding a frame of a map array."""
    return array.metadata.encode_chunk_key((frame // (array.shards or array.chunks)[0], 0, 0, 0))


def _chunk_present(array: zarr.Array, frame: int) -> bool:
    store, path = array.store_path.store, array.store_path.path
    return sync(store.exists(f"{path}/{_chunk_key(array, frame)}"))


def damaged_frames(url: str, group: str) -> list[Damage]:
    """Done frames of ``url/group`` whose map chunks are missing or do not decode (checksum, truncation)."""
    target = stage_group(url, group)
    done = np.flatnonzero(target["done"][:])
    damage = missing_chunks(target, done)
    missing = {(d.frame, d.array) for d in damage}
    block = int(target.attrs["frames_per_block"])
    for name in MAP_ARRAYS:
        array = target[name]
        for start in range(0, array.shape[0], block):
            frames = [t for t in done[(done >= start) & (done < start + block)] if (t, name) not in missing]
            if frames and _decode_problem(array, slice(frames[0], frames[-1] + 1)):
                damage += [Damage(int(t), name, problem) for t in frames if (problem := _decode_problem(array, t))]
    return sorted(damage, key=lambda d: (d.frame, d.array))


def read_frame(url: str, group: str, frame: int, names: Sequence[str] = MAP_ARRAYS) -> list[np.ndarray]:
    """The maps ``names`` of one frame; `StoreError` naming store, group and frame when a done frame's chunk
    is missing or does not decode."""
    node = open_group(url, group)
    done = bool(node["done"][frame])
    maps = []
    for name in names:
        array = node[name]
        if done and not _chunk_present(array, frame):
            raise StoreError(f"{url}/{group}: frame {frame} {name}: chunk missing (zarr would read zeros)")
        try:
            maps.append(array[frame])
        except Exception as error:  # noqa: BLE001 - any decoding failure is damage
            raise StoreError(f"{url}/{group}: frame {frame} {name}: chunk does not decode ({chunk_error(error)})") from None
    return maps


class DamagedChunk(StoreError):
    """A map chunk that a reader needs is missing or does not decode; ``damage`` names the frame."""

    def __init__(self, damage: Damage) -> None:
        super().__init__(str(damage))
        self.damage = damage


class FrameChunks:
    """The frames of one map array as stored (int16 quanta, float16 or float32), with ``step``: value = stored * step.

    For the layout deeplo writes to a local disk (one frame a chunk, unsharded, codecs [fixedscaleoffset to int16
    at a power-of-two scale,] bytes little-endian, blosc, crc32c) chunk files are read and written here: a read
    checks the crc32c and blosc-decompresses into the caller's buffer (about 0.15 ms of CPU a chunk, where
    zarr-python's codec pipeline spends about 1.3 ms around the same work), a write encodes as zarr does. Any
    other layout (sharded, object stores, other codecs) goes through zarr, decoded (``step`` 1). Either way
    the values and bytes are zarr-python's (tested).
    """

    def __init__(self, array: zarr.Array) -> None:
        self.array = array
        self.name = array.basename
        self.folder, self.step, self.dtype = _direct_layout(array) or (None, 1.0, np.dtype(array.dtype))
        self.shape = tuple(array.shape[1:])

    @property
    def direct(self) -> bool:
        """Whether chunks are decoded here, not by zarr."""
        return self.folder is not None

    def read(self, rows: Sequence[int], out: np.ndarray) -> None:
        """Stored values of ``rows`` into ``out`` ``(len(rows), *shape)`` of `dtype`; `DamagedChunk` names the first
        frame whose chunk is missing or does not decode."""
        if self.folder is None:
            out[...] = self._zarr_read(rows)
            return
        for row, target in zip(rows, out):
            try:
                with open(f"{self.folder}/{self.array.metadata.encode_chunk_key((row, 0, 0, 0))}", "rb") as file:
                    data = memoryview(file.read())
            except FileNotFoundError:
                raise DamagedChunk(Damage(row, self.name, "chunk missing")) from None
            problem = _chunk_problem(data, target.nbytes)
            if problem:
                raise DamagedChunk(Damage(row, self.name, f"chunk does not decode ({problem})"))
            blosc.decompress(data[:-4], target)

    def write(self, start: int, values: np.ndarray) -> None:
        """Frames ``start, start + 1, ...`` of the array from float32 ``values``, every chunk (zeros too), as zarr
        writes them: the same bytes (tested), each chunk file replaced whole."""
        if self.folder is None:
            self.array[start: start + len(values)] = values
            return
        blosc_config = self.array.metadata.to_dict()["codecs"][-2]["configuration"]
        compressor = Blosc(cname=blosc_config["cname"], clevel=blosc_config["clevel"], blocksize=blosc_config["blocksize"],
                           shuffle=SHUFFLES[blosc_config["shuffle"]], typesize=blosc_config["typesize"])
        for row, frame in enumerate(values, start):
            if self.step != 1.0:
                stored = np.round(frame / np.float32(self.step)).astype(self.dtype)
            else:
                stored = to_float16(frame) if self.dtype == np.float16 else frame.astype(self.dtype)
            compressed = compressor.encode(stored)
            path = f"{self.folder}/{self.array.metadata.encode_chunk_key((row, 0, 0, 0))}"
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(f"{path}.partial", "wb") as file:
                file.write(compressed)
                file.write(google_crc32c.value(compressed).to_bytes(4, "little"))
            os.replace(f"{path}.partial", path)

    def _zarr_read(self, rows: Sequence[int]) -> np.ndarray:
        try:
            return self.array.oindex[list(rows)]
        except Exception:  # noqa: BLE001 - find the frame whose chunk it is
            for row in rows:
                if problem := _decode_problem(self.array, row):
                    raise DamagedChunk(Damage(row, self.name, problem)) from None
            raise


def _direct_layout(array: zarr.Array) -> tuple[str, float, np.dtype] | None:
    """``(folder, step, stored dtype)`` of an array whose chunks `FrameChunks` decodes itself, else None."""
    store = array.store_path.store
    metadata = array.metadata.to_dict()
    codecs = [codec["name"] for codec in metadata["codecs"]]
    if (not isinstance(store, zarr.storage.LocalStore) or array.shards is not None or array.chunks != (1, *array.shape[1:])
            or codecs[-3:] != ["bytes", "blosc", "crc32c"] or metadata["codecs"][-3]["configuration"]["endian"] != "little"):
        return None
    folder = f"{store.root}/{array.store_path.path}"
    if codecs[:-3] == [] and array.dtype in (np.float16, np.float32):
        return folder, 1.0, np.dtype(array.dtype)
    if codecs[:-3] == ["numcodecs.fixedscaleoffset"] and array.dtype == np.float32:
        quantise = metadata["codecs"][0]["configuration"]
        scale = float(quantise["scale"])
        if quantise["astype"] == "<i2" and quantise["offset"] == 0 and scale > 0 and np.log2(scale).is_integer():
            return folder, 1.0 / scale, np.dtype(np.int16)  # a power-of-two step: stored * step is exact in float32
    return None


def _chunk_problem(data: memoryview, nbytes: int) -> str | None:
    """Why a chunk (a blosc frame, then its crc32c) does not decode to ``nbytes`` bytes, or None when it does."""
    if len(data) < 20 or google_crc32c.value(data[:-4]) != int.from_bytes(data[-4:], "little"):
        return "crc32c checksum mismatch"
    size, compressed = int.from_bytes(data[4:8], "little"), int.from_bytes(data[12:16], "little")  # blosc's header
    if (size, compressed) != (nbytes, len(data) - 4):
        return f"blosc frame of {compressed} bytes holding {size}, not {len(data) - 4} holding {nbytes}"
    return None


def damage_text(url: str, group: str, damage: Sequence[Damage], limit: int = 5) -> str:
    """One line listing (the first ``limit``) damaged frames of a group."""
    listed = "; ".join(str(d) for d in damage[:limit]) + (f"; and {len(damage) - limit} more" if len(damage) > limit else "")
    return f"{url}/{group}: {len(damage)} damaged map chunk(s) of done frames: {listed}"


def _decode_problem(array: zarr.Array, frames: int | slice) -> str | None:
    """Why the chunks of ``frames`` do not decode, or None when they do."""
    try:
        array[frames]
    except Exception as error:  # noqa: BLE001 - any decoding failure (checksum, blosc, truncation) is damage
        return f"chunk does not decode ({chunk_error(error)})"
    return None


def chunk_error(error: BaseException) -> str:
    """A decoding error in a few words (crc32c mismatch, a blosc failure, ...)."""
    text = str(error).splitlines()[0] if str(error) else ""
    if "checksum" in text:
        return "crc32c checksum mismatch"
    return f"{type(error).__name__}: {text[:80]}" if text else type(error).__name__


def _chunk_keys(array: zarr.Array) -> set[str]:
    """The chunk keys of an array present in its store (relative to the array)."""
    store, path = array.store_path.store, array.store_path.path

    async def keys() -> set[str]:
        return {key.removeprefix(f"{path}/") async for key in store.list_prefix(f"{path}/c")}

    return sync(keys())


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
    """Bytes the group's map arrays occupy in the store. A local store's are its files' sizes: zarr lists and sizes
    one chunk at a time (0.3 ms a frame, serial after an ingest's parallel blocks)."""
    target = open_store(url, consolidated=False)[group]
    total = 0
    for name in MAP_ARRAYS:
        array = target[name]
        store = array.store_path.store
        local = isinstance(store, zarr.storage.LocalStore)
        total += _folder_bytes(f"{store.root}/{array.store_path.path}") if local else array.nbytes_stored()
    return total


def _folder_bytes(folder: str) -> int:
    with os.scandir(folder) as entries:
        return sum(_folder_bytes(entry.path) if entry.is_dir(follow_symlinks=False) else entry.stat().st_size
                   for entry in entries)


def _digest(source_index: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(source_index, dtype=np.int64).tobytes()).hexdigest()


def _jsonable(value: Any) -> Any:
    """The value as it reads back from group attributes (JSON round trip)."""
    return json.loads(json.dumps(value))
