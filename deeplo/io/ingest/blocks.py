"""Write a block of maps: the ``stop - start`` point clouds of a block task projected to vertex and normal maps.

Each source's block function (`deeplo.io.ingest.kitti`, ...) reads its clouds and hands them here; `pipelines.ingest`
runs the block functions as Dask tasks.
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Iterable, Sequence

import numpy as np

from deeplo.io import store
from deeplo.io.store import GroupLayout
from deeplo.maps.scan import scan_maps_with_stats
from deeplo.runtime.errors import one_line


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
