"""Integrity: chunks of any array of a group that are missing or do not decode, summary metadata that differ from
the nodes they summarise, and entries of a store's folder that are none of its own, found and named."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import zarr
from zarr.core.sync import sync

from deeplo.io.store.access import names_damaged_metadata, open_group, open_store, stage_group
from deeplo.io.store.layout import MAP_ARRAYS, SPARSE_SHARE, TABLE_ARRAYS, Damage, StoreError, source_digest

REBUILD = "rebuild the group (--overwrite)"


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


def table_damage(group: zarr.Group) -> list[Damage]:
    """Chunks of the per-frame arrays (`TABLE_ARRAYS`, ``occupied`` and ``done``) that are missing where they must exist
    or do not decode, and source indices that differ from the digest the group records."""
    damage = _chunk_damage(group["done"], lambda start, stop: False)  # a missing chunk of done: frames not done yet
    done = np.zeros(group["done"].shape[0], bool) if damage else group["done"][:]
    for name in TABLE_ARRAYS:
        damage += _chunk_damage(group[name], lambda start, stop: True)
    if "occupied" in group:
        damage += _chunk_damage(group["occupied"], lambda start, stop: bool(done[start:stop].any()))
    recorded = group.attrs.get("source_index_digest")
    if (
        recorded
        and not any(d.array == "source_index" for d in damage)
        and source_digest(group["source_index"][:]) != recorded
    ):
        damage.append(
            Damage(
                0, "source_index", "values differ from the digest the group records", group["source_index"].shape[0] - 1
            )
        )
    return sorted(damage, key=lambda d: (d.frame, d.array))


def read_checked(url: str, group: str, node: zarr.Group, name: str) -> np.ndarray:
    """The whole per-frame array ``name`` of a group; `StoreError` naming the array and frames of a chunk that is
    missing or does not decode (zarr would read a missing one as its fill value)."""
    array = node[name]
    damage = _chunk_damage(array, lambda start, stop: name != "done")
    if damage:
        raise StoreError(f"{url}/{group}: {damage[0]}; {REBUILD}")
    return array[:]


def _chunk_damage(array: zarr.Array, required: Callable[[int, int], bool]) -> list[Damage]:
    """The chunks of a per-frame array that are missing though ``required(start, stop)`` for their frames, or that
    do not decode."""
    step, present, damage = (array.shards or array.chunks)[0], _chunk_keys(array), []
    for start in range(0, array.shape[0], step):
        stop = min(start + step, array.shape[0])
        key = array.metadata.encode_chunk_key((start // step, *[0] * (array.ndim - 1)))
        if key not in present:
            if required(start, stop):
                damage.append(Damage(start, array.basename, "chunk missing (zarr would read its fill value)", stop - 1))
        elif problem := decode_problem(array, slice(start, stop)):
            damage.append(Damage(start, array.basename, problem, stop - 1))
    return damage


@names_damaged_metadata
def summary_damage(url: str) -> list[str]:
    """Where the store's summary (consolidated) metadata in its root ``zarr.json`` differ from the nodes' own
    metadata."""
    summary = open_store(url).metadata.consolidated_metadata
    if summary is None:
        return ["the root zarr.json holds no summary (consolidated) metadata"]
    listed = summary.flattened_metadata
    actual = {path: node.metadata for path, node in open_store(url, consolidated=False).members(max_depth=None)}
    problems = [f"{path} is listed but not in the store" for path in sorted(set(listed) - set(actual))]
    problems += [f"{path} is not listed" for path in sorted(set(actual) - set(listed))]
    problems += [
        f"{path} is listed with other metadata than its zarr.json"
        for path in sorted(set(listed) & set(actual))
        if _comparable(listed[path]) != _comparable(actual[path])
    ]
    return [f"summary metadata: {problem}" for problem in problems]


def _comparable(metadata) -> dict:
    """Metadata as compared with their summary: all of an array's, a group's attributes."""
    as_dict = metadata.to_dict()
    return as_dict if as_dict.get("node_type") == "array" else as_dict.get("attributes", {})


def foreign_entries(url: str) -> list[str]:
    """Files and folders in a local store's folder that are none of its own (its groups, ``zarr.json``, writers'
    locks) or in a group's folder that are none of its arrays; none for object stores."""
    local = url.removeprefix("file://")
    if "://" in local:
        return []
    root = Path(local)
    foreign = []
    for entry in sorted(root.iterdir()):
        if entry.name == "zarr.json" or entry.suffix == ".lock" and entry.is_file():
            continue
        if not (entry.is_dir() and (entry / "zarr.json").is_file()):
            foreign.append(str(entry))
            continue
        foreign += [
            str(item)
            for item in sorted(entry.iterdir())
            if item.name != "zarr.json" and not (item.is_dir() and (item / "zarr.json").is_file())
        ]
    return foreign


@names_damaged_metadata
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
            raise StoreError(
                f"{url}/{group}: frame {frame} {name}: chunk does not decode ({chunk_error(error)})"
            ) from None
    return maps


def damage_text(url: str, group: str, damage: Sequence[Damage], limit: int = 5) -> str:
    """One line listing (the first ``limit``) damaged frames of a group."""
    listed = "; ".join(str(d) for d in damage[:limit]) + (
        f"; and {len(damage) - limit} more" if len(damage) > limit else ""
    )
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
