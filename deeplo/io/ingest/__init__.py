"""Ingest: raw scans (KITTI, any KISS-ICP recording, RobotCar submaps) to vertex and normal maps in a store.

The library's part of an ingest: `deeplo.io.ingest.kitti`, `deeplo.io.ingest.scans` and `deeplo.io.ingest.oxford`
plan the store groups of their source and hold its block function, which turns frames [start, stop) into maps written
to the store (`deeplo.io.ingest.blocks`); `check_groups` and `prepare_groups` create or resume the groups and name
their pending blocks, damaged ones included. `pipelines.ingest` runs the pending blocks on Dask.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from deeplo.io import store
from deeplo.io.store import FrameTable, GroupLayout

__all__ = ["IngestError", "IngestGroup", "check_groups", "frames_done", "prepare_groups"]


class IngestError(ValueError):
    """The store cannot take the groups, or a block task failed: one line naming the store, group and cause."""


@dataclass(frozen=True)
class IngestGroup:
    """One store group to write: its frames, attributes, input digest, and what a block task reads its scans from."""

    name: str
    frames: FrameTable
    attributes: dict[str, Any]
    inputs: dict[str, str]  # `store.input_digest` of what the group is built from
    sources: Callable[[int, int], Any]  # (start, stop) -> what the block task reads frames [start, stop) from
    shared: bool = False  # ``sources(0, n)`` serves every block: sent to the workers once (a submap plan), not per task
    checked: tuple[str, ...] = ()  # attributes a complete group in the store must have the same, to be resumed


def check_groups(url: str, groups: list[IngestGroup]) -> None:
    """The store ``url`` can be written and takes the groups' names; `IngestError` otherwise."""
    try:
        store.check_writable(url)
        for group in groups:
            store.check_group_name(url, group.name)
    except store.StoreError as error:
        raise IngestError(str(error)) from None


def prepare_groups(
    url: str, layout: GroupLayout, groups: list[IngestGroup], overwrite: bool, notice: Callable[[str], None]
) -> dict[str, list[tuple[int, int]]]:
    """Create or resume each group (`store.prepare_group`); the ``(start, stop)`` of its pending blocks, by name.

    A complete group whose ``checked`` attributes differ from those it is built with now is refused, unless
    ``overwrite``; blocks holding damaged frames are pending again (``notice`` says so).
    """
    _check_existing(url, groups, overwrite)
    return {group.name: _prepare(url, layout, group, overwrite, notice) for group in groups}


def _prepare(
    url: str, layout: GroupLayout, group: IngestGroup, overwrite: bool, notice: Callable[[str], None]
) -> list[tuple[int, int]]:
    """Create or resume ``group`` (`store.prepare_group`); its pending blocks, damaged ones included."""
    try:
        store.prepare_group(
            url,
            group.name,
            layout,
            group.frames,
            group.attributes,
            overwrite=overwrite,
            inputs=group.inputs,
            notice=notice,
        )
        damage = store.damaged_frames(url, group.name)
    except (store.StoreMismatchError, store.StoreError) as error:
        raise IngestError(str(error)) from None
    except OSError as error:
        raise IngestError(f"{url}: cannot write the store ({error.strerror or error})") from None
    if damage:
        notice(store.damage_text(url, group.name, damage) + "; rewriting their blocks")
    return store.pending_blocks(url, group.name, damage)


def _check_existing(url: str, groups: list[IngestGroup], overwrite: bool) -> None:
    """Refuse to resume a complete group whose ``checked`` attributes differ from those it is built with now."""
    if overwrite or not any(group.checked for group in groups):
        return
    try:
        root = store.open_store(url, consolidated=False)
    except store.StoreError:
        return
    for group in groups:
        if group.name not in root or store.partial_group(root[group.name]):  # none, or one to create afresh
            continue
        existing = root[group.name].attrs
        for key in group.checked:
            wanted = json.loads(json.dumps(group.attributes[key]))
            if existing.get(key) != wanted:
                raise IngestError(
                    f"{url}/{group.name}: existing group has a different {key} ({existing.get(key)!r} "
                    f"vs {wanted!r}); rerun with --overwrite to rebuild it"
                )


def frames_done(url: str, groups: list[IngestGroup]) -> int:
    """Frames of ``groups`` written and marked done so far."""
    root = store.open_store(url, consolidated=False)
    return sum(int(root[group.name]["done"][:].sum()) for group in groups)
