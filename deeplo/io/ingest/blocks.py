"""Run block tasks on Dask with a progress bar, and total what they report; write a block of maps.

A task that fails raises `BlockError`, one line naming its group and frames (and, where the task
says, the scan); the client re-raises it as that line, never as Dask's task dump.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from distributed import Client, as_completed
from tqdm import tqdm

from deeplo.io import store
from deeplo.io.store import GroupLayout
from deeplo.maps.scan import scan_maps_with_stats
from deeplo.runtime.errors import one_line
from deeplo.runtime.faults import stop_point


@dataclass
class GroupRun:
    """What the blocks of one store group added up to."""

    counts: Counter = field(default_factory=Counter)
    started: float = field(default_factory=time.perf_counter)
    finished: float | None = None

    @property
    def seconds(self) -> float:
        return (self.finished or time.perf_counter()) - self.started


def run_blocks(
    client: Client,
    function: Callable[..., dict[str, int | float]],
    tasks: list[tuple[str, int, int, Any]],
    unit: str,
) -> dict[str, GroupRun]:
    """Run ``function(group, start, stop, payload)`` for each task; return totals per group.

    Each task returns a dict of counts (it must include ``frames``), which are summed
    per group. Only small arguments and results cross the scheduler: the task reads
    its inputs and writes its block itself.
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


class BlockError(RuntimeError):
    """A block task failed; the message is one line naming the group, frames and cause."""


def write_map_block(
    url: str,
    group: str,
    start: int,
    stop: int,
    clouds: Iterable[np.ndarray],
    layout: GroupLayout,
    names: Sequence[str] | None = None,
) -> Counter:
    """Turn the ``stop - start`` point clouds of a block into vertex and normal maps and write the block.

    Points with a coordinate beyond what the codec stores (`MapCodec.coordinate_limit`) are left out
    of the projection. Returns the counts of ``frames``, ``points``, points ``inside`` the image, points
    ``outside_vertical`` (above or below its field of view) and points ``beyond_range``; each frame's
    filled pixels are written to the store (``occupied``). An error names the frame's ``names`` entry
    (its scan) when given.
    """
    maps = _block_buffers((stop - start, 3, layout.projection.height, layout.projection.width))
    occupied = np.zeros(stop - start, np.int32)
    counts = Counter()
    for i, points in enumerate(clouds):
        try:
            *_, stats = scan_maps_with_stats(
                points,
                layout.projection,
                layout.normals,
                layout.codec.coordinate_limit,
                out=(maps["vertex"][i], maps["normal"][i]),
            )
        except Exception as error:  # noqa: BLE001 - named by its frame's scan
            where = names[i] if names is not None else f"frame {start + i}"
            raise ValueError(f"{where}: {one_line(error)}") from None
        occupied[i] = stats.occupied_pixels
        counts.update(
            frames=1,
            points=stats.points - stats.beyond_limit,
            outside_vertical=stats.outside_vertical,
            inside=stats.inside,
            beyond_range=stats.beyond_limit,
        )
    if counts["frames"] != stop - start:
        raise ValueError(f"{url}/{group}: block [{start}, {stop}) got {counts['frames']} point clouds")
    with store.fast_codecs():  # zarrs in a Dask worker process
        store.write_block(url, group, start, maps, occupied)
    return counts


_BUFFERS = threading.local()


def _block_buffers(shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """This thread's vertex and normal arrays of a block, reused from block to block: fresh ones of 14 MB each were
    page-faulted in for every block, a sixth of a scan's CPU."""
    if getattr(_BUFFERS, "shape", None) != shape:
        _BUFFERS.shape, _BUFFERS.maps = (
            shape,
            {"vertex": np.empty(shape, np.float32), "normal": np.empty(shape, np.float32)},
        )
    return _BUFFERS.maps
