"""Run block tasks on Dask with a progress bar, and total what they report; write a block of maps."""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from distributed import Client, as_completed
from tqdm import tqdm

from deeplo import store
from deeplo.maps import maps_from_points
from deeplo.store import GroupLayout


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
        client.submit(function, group, start, stop, payload, pure=False): group
        for group, start, stop, payload in tasks
    }
    remaining = Counter(futures.values())
    with tqdm(total=sum(stop - start for _, start, stop, _ in tasks), unit=unit, smoothing=0.1) as bar:
        for future in as_completed(futures):
            group = futures[future]
            counts = future.result()
            runs[group].counts.update(counts)
            remaining[group] -= 1
            if not remaining[group]:
                runs[group].finished = time.perf_counter()
            bar.update(counts["frames"])
    return dict(runs)


def write_map_block(url: str, group: str, start: int, stop: int, clouds: Iterable[np.ndarray], layout: GroupLayout) -> Counter:
    """Turn the ``stop - start`` point clouds of a block into vertex and normal maps and write the block.

    Returns the counts of ``frames``, ``points``, points ``inside`` the image and points
    ``outside_vertical`` (above or below its field of view).
    """
    shape = (stop - start, 3, layout.projection.height, layout.projection.width)
    maps = {"vertex": np.empty(shape, np.float32), "normal": np.empty(shape, np.float32)}
    counts = Counter()
    for points in clouds:
        i = counts["frames"]
        maps["vertex"][i], maps["normal"][i], stats = maps_from_points(points, layout)
        counts.update(frames=1, points=stats.points, outside_vertical=stats.outside_vertical,
                      inside=stats.points - stats.outside_vertical - stats.outside_horizontal)
    if counts["frames"] != stop - start:
        raise ValueError(f"{url}/{group}: block [{start}, {stop}) got {counts['frames']} point clouds")
    with store.fast_codecs():  # zarrs in a Dask worker process
        store.write_block(url, group, start, maps)
    return counts
