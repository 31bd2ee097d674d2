"""A group's life: created or resumed (`prepare_group`), written block by block (`write_block`), then consolidated."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec

import deeplo
from deeplo.io.store.access import check_group, names_damaged_metadata, open_store, partial_group, stage_group
from deeplo.io.store.chunks import FrameChunks
from deeplo.io.store.layout import (
    MAP_ARRAYS,
    PARAMETER_KEYS,
    Damage,
    FrameTable,
    GroupLayout,
    MapCodec,
    StoreError,
    StoreMismatchError,
    jsonable,
)


@names_damaged_metadata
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
        notice(
            f"{url}/{group}: a group left partly created by an interrupted run (no block written yet); creating it "
            "afresh"
        )
    elif group in root and not overwrite:
        _check_resumed(url, group, root[group], wanted, inputs)
        return False
    if group in root and isinstance(root.store, zarr.storage.LocalStore):  # zarr deletes file by file: 1 ms a chunk
        shutil.rmtree(Path(root.store.root) / root.path / group)
    target = root.create_group(group, overwrite=True)
    _create_map_arrays(target, layout, len(frames))
    _create_frame_arrays(target, frames, layout.frames_per_block)
    # the attributes last: a group that has them is complete (`partial_group`), so a creation cut short is redone
    target.attrs.update({**attributes, **wanted, "inputs": dict(inputs or {}), "deeplo_version": deeplo.__version__})
    return True


def _check_resumed(
    url: str, group: str, existing: zarr.Group, wanted: dict[str, Any], inputs: Mapping[str, str] | None
) -> None:
    """The complete group ``existing`` is one deeplo wrote (`check_group`) with the ``wanted`` parameters and, when
    given, the same ``inputs``; `StoreMismatchError` otherwise."""
    try:
        check_group(url, group, existing)
    except StoreError as error:
        raise StoreMismatchError(str(error)) from None
    recorded = dict(existing.attrs)
    for key in PARAMETER_KEYS:
        if recorded.get(key) != jsonable(wanted[key]):
            raise StoreMismatchError(
                f"{url}/{group}: existing group has a different {key} "
                f"({recorded.get(key)!r} vs {jsonable(wanted[key])!r}); rerun with --overwrite to rebuild it"
            )
    if inputs is not None:
        _check_inputs(url, group, recorded.get("inputs"), dict(inputs))


def _create_map_arrays(target: zarr.Group, layout: GroupLayout, n: int) -> None:
    """The vertex and normal arrays of a new group of ``n`` frames: a chunk per frame, a shard per block if sharded."""
    block, height, width = layout.frames_per_block, layout.projection.height, layout.projection.width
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


def _create_frame_arrays(target: zarr.Group, frames: FrameTable, block: int) -> None:
    """The per-frame arrays of a new group, every chunk ending in its crc32c: the table written whole (every chunk,
    fill values too, so that a missing one is damage), ``occupied`` and ``done`` for the blocks to write."""
    n, checked = len(frames), [ZstdCodec(level=0), Crc32cCodec()]
    with zarr.config.set({"array.write_empty_chunks": True}):
        target.create_array(
            "pose", data=np.asarray(frames.pose, dtype=np.float64), chunks=(max(n, 1), 4, 4), compressors=checked
        )
        for name, dtype in (("timestamp", np.float64), ("source_index", np.int64)):
            target.create_array(
                name, data=np.asarray(getattr(frames, name), dtype=dtype), chunks=(max(n, 1),), compressors=checked
            )
    target.create_array("occupied", shape=(n,), dtype="int32", chunks=(block,), fill_value=0, compressors=checked)
    target.create_array("done", shape=(n,), dtype="bool", chunks=(block,), fill_value=False, compressors=checked)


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
        raise StoreMismatchError(
            f"{url}/{group}: the group records no digest of its inputs (built by an older deeplo), "
            "so changed inputs cannot be ruled out; rerun with --overwrite to rebuild it"
        )
    changed = [label for label in dict.fromkeys([*recorded, *wanted]) if recorded.get(label) != wanted.get(label)]
    if changed:
        raise StoreMismatchError(
            f"{url}/{group}: inputs changed since the group was built: {', '.join(changed)}; "
            "rerun with --overwrite to rebuild it"
        )


def pending_blocks(url: str, group: str, damaged: Sequence[Damage] = ()) -> list[tuple[int, int]]:
    """``(start, stop)`` of the blocks of ``group`` not yet marked done, or holding a ``damaged`` frame."""
    target = stage_group(url, group)
    block = int(target.attrs["frames_per_block"])
    done = target["done"][:]
    for damage in damaged:
        done[damage.frame] = False
    blocks = [(start, min(start + block, len(done))) for start in range(0, len(done), block)]
    return [(start, stop) for start, stop in blocks if not done[start:stop].all()]


def write_block(
    url: str, group: str, start: int, maps: dict[str, np.ndarray], occupied: np.ndarray | None = None
) -> int:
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


def finalize(url: str) -> None:
    """Consolidate the store's metadata so readers open it with one request."""
    zarr.consolidate_metadata(url)
