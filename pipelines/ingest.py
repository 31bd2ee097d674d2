"""The ingest runner: the pending blocks of store groups as Dask tasks, with a progress bar, totalled per group.

`deeplo.io.ingest` plans and prepares the groups and holds each source's block function; here the groups' locks are
held while the blocks are submitted to a Dask client and their counts collected. A task that fails is one line naming
its group and frames (and, where the task says, the scan), never Dask's task dump.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import click
from distributed import as_completed
from tqdm import tqdm

from deeplo.io import store
from deeplo.io.ingest import IngestError, IngestGroup, check_groups, prepare_groups
from deeplo.io.store import GroupLayout
from deeplo.runtime import lock
from deeplo.runtime.errors import one_line
from deeplo.runtime.faults import stop_point
from pipelines import cluster

if TYPE_CHECKING:
    from distributed import Client

Block = Callable[..., dict[str, int]]  # block(group, start, stop, (url, sources, layout)) -> counts, ``frames`` among
Task = tuple[str, int, int, Any]  # (group, start, stop, payload)


@dataclass
class GroupRun:
    """What the blocks of one store group added up to."""

    counts: Counter = field(default_factory=Counter)
    started: float = field(default_factory=time.perf_counter)
    finished: float | None = None

    @property
    def seconds(self) -> float:
        return (self.finished or time.perf_counter()) - self.started


class BlockError(RuntimeError):
    """A block task failed; the message is one line naming the group, frames and cause."""


def run_ingest(
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    block: Block,
    workers: int,
    scheduler: str | None,
    overwrite: bool,
    announce: Callable[[int], None],
    unit: str = "scans",
) -> dict[str, GroupRun]:
    """`ingest` on a Dask cluster of ``workers`` (or ``scheduler``'s); its refusals as one line."""
    try:
        return ingest(
            url,
            layout,
            groups,
            block,
            lambda: cluster.dask_client(workers, scheduler),
            overwrite,
            notice=click.echo,
            announce=announce,
            unit=unit,
        )
    except (IngestError, lock.Locked) as error:
        raise click.ClickException(str(error)) from None


def ingest(
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    block: Block,
    dask_client: Callable[[], AbstractContextManager[Client]],
    overwrite: bool = False,
    notice: Callable[[str], None] = print,
    announce: Callable[[int], None] | None = None,
    unit: str = "scans",
) -> dict[str, GroupRun]:
    """Prepare the groups, run ``block(group, start, stop, (url, sources, layout))`` on their pending blocks, finalize.

    Each group's ``STORE/<group>.lock`` is held throughout (`deeplo.runtime.lock.Locked` when another writer holds one).
    ``dask_client()`` opens the Dask client, only when there are blocks to do; ``announce`` gets the number of frames
    to do before any block runs. Returns what each group's blocks added up to (none for a group already done).
    """
    check_groups(url, groups)
    with lock.group_locks(url, [group.name for group in groups], notice):
        pending = prepare_groups(url, layout, groups, overwrite, notice)
        if announce is not None:
            announce(sum(stop - start for blocks in pending.values() for start, stop in blocks))
        runs = {}
        busy = [group for group in groups if pending[group.name]]
        if busy:
            with dask_client() as client:
                try:
                    runs = run_blocks(client, block, _tasks(client, url, layout, busy, pending), unit=unit)
                except BlockError as error:
                    raise IngestError(f"{url}/{error}") from None
        store.finalize(url)
    return runs


def _tasks(
    client: Client,
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    pending: dict[str, list[tuple[int, int]]],
) -> list[Task]:
    """The groups' pending blocks as tasks; a shared source is scattered to the workers once per group."""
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
    return [
        (group.name, start, stop, (url, scattered[group.name] if group.shared else group.sources(start, stop), layout))
        for group in groups
        for start, stop in pending[group.name]
    ]


def run_blocks(client: Client, function: Block, tasks: list[Task], unit: str) -> dict[str, GroupRun]:
    """Run ``function(group, start, stop, payload)`` for each task on ``client``; return totals per group.

    Each task returns a dict of counts (it must include ``frames``), which are summed
    per group. Only small arguments and results cross the scheduler: the task reads
    its inputs and writes its block itself. The first task to fail cancels the rest (`BlockError`).
    """
    runs: dict[str, GroupRun] = defaultdict(GroupRun)
    for group, *_ in tasks:
        runs[group]  # start every group's clock now
    futures = {
        client.submit(function, group, start, stop, payload, pure=False): (group, start, stop)
        for group, start, stop, payload in tasks
    }
    remaining = Counter(group for group, _, _ in futures.values())
    with tqdm(total=sum(stop - start for _, start, stop, _ in tasks), unit=unit, smoothing=0.1) as bar:
        for future in as_completed(futures):
            group, start, stop = futures[future]
            try:
                counts = future.result()
            except Exception as error:  # noqa: BLE001 - whatever a task raised, as one line
                client.cancel(list(futures))
                raise BlockError(f"{group} frames {start}-{stop - 1}: {one_line(error)}") from None
            runs[group].counts.update(counts)
            remaining[group] -= 1
            if not remaining[group]:
                runs[group].finished = time.perf_counter()
            bar.update(counts["frames"])
            stop_point("blocks")
    return dict(runs)
