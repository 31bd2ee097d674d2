"""Integrity: done frames whose map chunks are missing or do not decode, found and named."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import zarr
from zarr.core.sync import sync

from deeplo.store.access import open_group, stage_group
from deeplo.store.layout import MAP_ARRAYS, SPARSE_SHARE, Damage, StoreError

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
            if frames and decode_problem(array, slice(frames[0], frames[-1] + 1)):
                damage += [Damage(int(t), name, problem) for t in frames if (problem := decode_problem(array, t))]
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


def damage_text(url: str, group: str, damage: Sequence[Damage], limit: int = 5) -> str:
    """One line listing (the first ``limit``) damaged frames of a group."""
    listed = "; ".join(str(d) for d in damage[:limit]) + (f"; and {len(damage) - limit} more" if len(damage) > limit else "")
    return f"{url}/{group}: {len(damage)} damaged map chunk(s) of done frames: {listed}"


def decode_problem(array: zarr.Array, frames: int | slice) -> str | None:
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
