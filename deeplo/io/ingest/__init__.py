"""Ingest: raw scans (KITTI, any KISS-ICP recording, RobotCar submaps) to vertex and normal maps in a store, on Dask.

One `ingest` runs every source: it prepares the store groups (resuming, or rewriting damaged
blocks), runs a block function on each pending block of frames, and marks the store complete. What
varies is the block function and what its tasks read: `deeplo.io.ingest.kitti`, `deeplo.io.ingest.scans`,
`deeplo.io.ingest.oxford` plan the groups of their source and hold its block function.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from deeplo.io import store
from deeplo.io.ingest.blocks import BlockError, GroupRun, run_blocks
from deeplo.io.store import FrameTable, GroupLayout
from deeplo.runtime import lock

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["GroupRun", "IngestError", "IngestGroup", "frames_done", "ingest"]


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


def ingest(
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    block: Callable[..., dict[str, int]],
    cluster: Callable[[], AbstractContextManager[Client]],
    overwrite: bool = False,
    notice: Callable[[str], None] = print,
    announce: Callable[[int], None] | None = None,
    unit: str = "scans",
) -> dict[str, GroupRun]:
    """Prepare the groups, run ``block(group, start, stop, (url, sources, layout))`` on their pending blocks, finalize.

    Each group's ``STORE/<group>.lock`` is held throughout (`deeplo.runtime.lock.Locked` when another writer holds one).
    ``cluster()`` opens the Dask client, only when there are blocks to do; ``announce`` gets the number of frames to
    do before any block runs. Returns what each group's blocks added up to (none for a group already done).
    """
    try:
        store.check_writable(url)
        for group in groups:
            store.check_group_name(url, group.name)
    except store.StoreError as error:
        raise IngestError(str(error)) from None
    with lock.group_locks(url, [group.name for group in groups], notice):
        _check_existing(url, groups, overwrite)
        pending = {group.name: _prepare(url, layout, group, overwrite, notice) for group in groups}
        if announce is not None:
            announce(sum(stop - start for blocks in pending.values() for start, stop in blocks))
        runs = {}
        busy = [group for group in groups if pending[group.name]]
        if busy:
            with cluster() as client:
                runs = _run(client, url, layout, busy, pending, block, unit)
        store.finalize(url)
    return runs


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


def _run(
    client: Client,
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    pending: dict[str, list[tuple[int, int]]],
    block: Callable[..., dict[str, int]],
    unit: str,
) -> dict[str, GroupRun]:
    """The groups' pending blocks on ``client``; a shared source is scattered once per group."""
    shared = [group for group in groups if group.shared]
    scattered = (
        dict(
            zip(
                (group.name for group in shared),
                client.scatter([group.sources(0, len(group.frames)) for group in shared]),
                strict=True,
            )
        )
        if shared
        else {}
    )
    tasks = [
        (group.name, start, stop, (url, scattered[group.name] if group.shared else group.sources(start, stop), layout))
        for group in groups
        for start, stop in pending[group.name]
    ]
    try:
        return run_blocks(client, block, tasks, unit=unit)
    except BlockError as error:
        raise IngestError(f"{url}/{error}") from None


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
