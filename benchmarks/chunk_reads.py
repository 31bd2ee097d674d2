"""Batched map reads of one local store: deeplo's direct chunk path (`deeplo.io.store.FrameChunks`) against
zarr-python with zarrs' codec pipeline (the ``fast`` extra) and plain zarr-python, in one run.

    python benchmarks/chunk_reads.py --root ../shared/data/kitti-odometry-seq00-frames000011-000060
    python benchmarks/chunk_reads.py --root ROOT --batches 200 --batch-size 16

The store is the catalog's KITTI layout (quantized codec: int16 vertices, float16 normals, one frame a chunk),
written from the real scans under ``ROOT`` (a KITTI ``dataset`` folder). Each batch is ``--batch-size`` random
frames, sorted, both map arrays, into float32 as the training loader wants them. Printed: ms a batch (median
of ``--repeats`` passes over the same batches), wall and CPU, per reader and per count of reading threads
(``--threads``: 0 is one batch after another, 2 the trainer's default loader), and the ratio of each to the
direct path at the same count. zarrs is used where it is installed (run it in an environment with the fast extra).
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import click
import numpy as np
import zarr

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deeplo.io import store  # noqa: E402
from deeplo.io.catalog import layout as catalog_layout, load_catalog  # noqa: E402
from deeplo.io.formats import kitti  # noqa: E402
from deeplo.maps.scan import scan_maps  # noqa: E402

CATALOG = Path(__file__).resolve().parents[1] / "data_catalog.yaml"


def write_store(root: Path, url: str) -> int:
    """The store of sequence 00 under ``root``; returns its frame count."""
    layout = catalog_layout(load_catalog(CATALOG)["kitti"])
    sequence = kitti.open_sequence(root, "00")
    frames = store.FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)
    store.prepare_group(url, "00", layout, frames, {"dataset": "kitti"})
    clouds = [
        scan_maps(kitti.read_scan(path).points, layout.projection, layout.normals) for path in sequence.scan_paths
    ]
    block = layout.frames_per_block
    for start in range(0, len(clouds), block):
        part = clouds[start : start + block]
        store.write_block(
            url, "00", start, {"vertex": np.stack([m[0] for m in part]), "normal": np.stack([m[1] for m in part])}
        )
    store.finalize(url)
    return len(clouds)


def direct_reader(url: str):
    """Batches through `FrameChunks` (stored values into a buffer, then times the step), as `deeplo.training.data`
    reads."""
    readers = [store.FrameChunks(store.open_group(url, "00")[name]) for name in store.MAP_ARRAYS]
    assert all(reader.direct for reader in readers), "the store does not have the direct layout"

    def read(rows: list[int]) -> list[np.ndarray]:
        out = []
        for reader in readers:
            stored = np.empty((len(rows), *reader.shape), reader.dtype)
            reader.read(rows, stored)
            values = stored.astype(np.float32)
            if reader.step != 1.0:
                values *= np.float32(reader.step)
            out.append(values)
        return out

    return read


def zarr_reader(url: str, pipeline: str | None):
    """Batches through zarr-python (``oindex`` of the rows), with the codec pipeline ``pipeline`` (None: zarr's)."""
    with zarr.config.set({"codec_pipeline.path": pipeline} if pipeline else {}):
        arrays = [store.open_group(url, "00")[name] for name in store.MAP_ARRAYS]

    def read(rows: list[int]) -> list[np.ndarray]:
        return [array.oindex[rows].astype(np.float32, copy=False) for array in arrays]

    return read


def timed(read, batches: list[list[int]], repeats: int, threads: int) -> tuple[float, float]:
    """Median wall and CPU ms a batch over ``repeats`` passes (after one untimed pass); ``threads`` > 0: the batches
    of a pass read by that many threads at once, as the trainer's loader (`deeplo.training.data.Batches`) reads
    ahead."""
    pool = ThreadPoolExecutor(threads) if threads else None
    passes = (lambda: list(pool.map(read, batches))) if pool else (lambda: [read(rows) for rows in batches])
    passes()
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        passes()
        walls.append((time.perf_counter() - wall) / len(batches) * 1e3)
        cpus.append((time.process_time() - cpu) / len(batches) * 1e3)
    if pool:
        pool.shutdown()
    return statistics.median(walls), statistics.median(cpus)


@click.command()
@click.option(
    "--root",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    required=True,
    help="KITTI dataset folder whose sequence 00 is written to the store.",
)
@click.option("--batches", type=click.IntRange(min=1), default=100, show_default=True, help="Batches a pass.")
@click.option("--batch-size", type=click.IntRange(min=1), default=16, show_default=True, help="Frames a batch.")
@click.option("--repeats", type=click.IntRange(min=1), default=5, show_default=True, help="Timed passes.")
@click.option(
    "--threads",
    default="0,2",
    show_default=True,
    help="Reading threads to time each reader with (0: one batch after another in the calling thread).",
)
def main(root: Path, batches: int, batch_size: int, repeats: int, threads: str) -> None:
    """Time batched frame reads per reader, in one run."""
    with tempfile.TemporaryDirectory() as folder:
        url = f"{folder}/bench.zarr"
        n = write_store(root, url)
        generator = np.random.default_rng(0)
        rows = [sorted(generator.choice(n, min(batch_size, n), replace=False).tolist()) for _ in range(batches)]
        readers = {"FrameChunks (direct)": (direct_reader(url), None), "zarr-python": (zarr_reader(url, None), None)}
        if importlib.util.find_spec("zarrs") is not None:
            readers["zarr-python + zarrs"] = (zarr_reader(url, store.FAST_PIPELINE), store.FAST_PIPELINE)
        reference = readers["FrameChunks (direct)"][0](rows[0])
        results = {}
        for name, (read, pipeline) in readers.items():
            with zarr.config.set({"codec_pipeline.path": pipeline} if pipeline else {}):  # for reading threads too
                assert all(np.array_equal(a, b) for a, b in zip(read(rows[0]), reference, strict=True)), (
                    name
                )  # the same values
                for count in map(int, threads.split(",")):
                    results[count, name] = timed(read, rows, repeats, count)
    print(
        f"zarr {zarr.__version__}; {n} frames; {batches} batches of {batch_size} frames (vertex + normal) a pass, "
        f"median of {repeats} passes"
    )
    for (count, name), (wall, cpu) in results.items():
        base_wall, base_cpu = results[count, "FrameChunks (direct)"]
        print(
            f"{count} threads  {name:24s} {wall:7.2f} ms wall {cpu:7.2f} ms CPU a batch  "
            f"({wall / base_wall:.2f}x / {cpu / base_cpu:.2f}x the direct path)"
        )


if __name__ == "__main__":
    main()
