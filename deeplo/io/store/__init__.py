"""The Zarr (v3) store of vertex and normal maps: one group per sequence or traversal.

Per group, along a first axis of N frames: ``vertex`` (N, 3, H, W) float32, ``normal``
(N, 3, H, W) float16 (quantized codec) or float32 (lossless), ``pose`` (N, 4, 4) float64 ``T_world_sensor`` (NaN without
ground truth), ``timestamp`` (N,) float64 seconds, ``source_index`` (N,) int64 and ``done`` (N,)
bool. Maps have one frame per chunk (the unit a reader fetches, in about a
millisecond). Workers write blocks of ``frames_per_block`` frames; with
``sharded`` a block is one shard file (fewer, larger objects for object stores).

``done`` is written last for each block, which makes a stage resumable: a block
is either fully written and marked, or rewritten on the next run. ``occupied`` (N,) int32
counts each frame's filled pixels, so empty and near-empty frames are known.

Integrity is checked, not assumed: every chunk of every array ends in a crc32c checksum (zarr
v3's ``crc32c`` codec; the per-frame arrays of older groups have none), every map chunk
of a done frame is written (zeros too), and so is every chunk of ``pose``, ``timestamp`` and
``source_index``; `damaged_frames` finds done frames whose map chunks are missing or do not decode,
`table_damage` the same of the per-frame arrays, `summary_damage` summary metadata that differ
from the nodes, `foreign_entries` what a store's folder holds besides its groups. The group
records a digest of the raw inputs it was built from (``inputs``), so a changed input is noticed.

The parts: `layout` (arrays, codecs, errors), `access` (opening by path or fsspec URL), `lifecycle` (create or
resume, write blocks, consolidate), `integrity` (damaged frames), `chunks` (the direct chunk path of local
stores) and `fast` (the zarrs switch).
"""

from __future__ import annotations

from deeplo.io.store.access import (
    EXTRAS,
    check_group,
    check_group_name,
    check_outside_stores,
    check_scheme,
    check_writable,
    enclosing_store,
    open_group,
    open_store,
    partial_group,
    stage_group,
    stored_bytes,
    use_storage_options,
)
from deeplo.io.store.chunks import SHUFFLES, FrameChunks
from deeplo.io.store.fast import FAST_PIPELINE, fast_codecs
from deeplo.io.store.integrity import (
    chunk_error,
    damage_text,
    damaged_frames,
    decode_problem,
    foreign_entries,
    missing_chunks,
    read_checked,
    read_frame,
    sparse,
    sparse_frames,
    summary_damage,
    table_damage,
)
from deeplo.io.store.layout import (
    BLOCK_ARRAYS,
    DAMAGED,
    GROUP_ARRAYS,
    LOSSLESS_LIMIT,
    MAP_ARRAYS,
    MARKER_KEYS,
    MAX_FRAMES,
    MAX_PIXELS,
    PARAMETER_KEYS,
    SPARSE_SHARE,
    TABLE_ARRAYS,
    Damage,
    DamagedChunk,
    FrameTable,
    GroupLayout,
    MapCodec,
    StoreError,
    StoreMismatchError,
    StoreUnavailable,
    jsonable,
    read_layout,
    source_digest,
)
from deeplo.io.store.lifecycle import finalize, input_digest, pending_blocks, prepare_group, write_block

__all__ = [
    "BLOCK_ARRAYS",
    "DAMAGED",
    "EXTRAS",
    "FAST_PIPELINE",
    "GROUP_ARRAYS",
    "LOSSLESS_LIMIT",
    "MAP_ARRAYS",
    "MARKER_KEYS",
    "MAX_FRAMES",
    "MAX_PIXELS",
    "PARAMETER_KEYS",
    "SHUFFLES",
    "SPARSE_SHARE",
    "TABLE_ARRAYS",
    "Damage",
    "DamagedChunk",
    "FrameChunks",
    "FrameTable",
    "GroupLayout",
    "MapCodec",
    "StoreError",
    "StoreMismatchError",
    "StoreUnavailable",
    "check_group",
    "check_group_name",
    "check_outside_stores",
    "check_scheme",
    "check_writable",
    "chunk_error",
    "damage_text",
    "damaged_frames",
    "decode_problem",
    "enclosing_store",
    "fast_codecs",
    "finalize",
    "foreign_entries",
    "input_digest",
    "jsonable",
    "missing_chunks",
    "open_group",
    "open_store",
    "partial_group",
    "pending_blocks",
    "prepare_group",
    "read_checked",
    "read_frame",
    "read_layout",
    "source_digest",
    "sparse",
    "sparse_frames",
    "stage_group",
    "stored_bytes",
    "summary_damage",
    "table_damage",
    "use_storage_options",
    "write_block",
]
