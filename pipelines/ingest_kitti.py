"""`pipe ingest-kitti`: KITTI Velodyne scans to vertex and normal maps in a Zarr store, on Dask."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import click

from pipelines import common

if TYPE_CHECKING:
    from deeplo.store import GroupLayout


def ingest_block(group: str, start: int, stop: int, payload: tuple[str, list[str], GroupLayout]) -> dict[str, int]:
    """Read, project and estimate normals for one block of scans, and write it (runs on a worker)."""
    from deeplo.formats import kitti
    from pipelines.blocks import write_map_block

    url, paths, layout = payload
    scans = [kitti.read_scan(Path(path)) for path in paths]
    counts = write_map_block(url, group, start, stop, (scan.points for scan in scans), layout)
    counts["dropped_nonfinite"] = sum(scan.dropped_nonfinite for scan in scans)
    return counts


@click.command("ingest-kitti")
@click.option("--root", type=click.Path(path_type=Path), help="KITTI `dataset` folder (sequences/, poses/). Default: catalog kitti.raw_root.")
@click.option("--sequences", help="Sequences, e.g. 00,02-04. Default: catalog kitti.sequences.")
@click.option("--out", help="Store path or fsspec URL. Default: catalog kitti.store.url.")
@click.option("--codec", type=click.Choice(["quantized", "lossless"]), help="Map encoding. Default: catalog kitti.store.codec.name.")
@common.dask_options
@click.option("--overwrite", is_flag=True, help="Rebuild groups that exist, even when complete.")
@click.pass_context
def command(ctx: click.Context, root: Path | None, sequences: str | None, out: str | None, codec: str | None,
            workers: int, scheduler: str | None, overwrite: bool) -> None:
    """Project KITTI scans to vertex/normal maps and write them to STORE/<sequence>."""
    from deeplo import store
    from deeplo.catalog import layout as catalog_layout
    from deeplo.formats import kitti
    from deeplo.store import FrameTable
    from pipelines.blocks import run_blocks

    section = common.catalog(ctx)["kitti"]
    root = root or Path(section["raw_root"])
    names = common.parse_sequences(sequences) if sequences else section["sequences"]
    url = out or section["store"]["url"]
    layout = catalog_layout(section)
    if codec:
        layout = replace(layout, codec=replace(layout.codec, name=codec))
    if not root.is_dir():
        raise click.ClickException(f"{root}: KITTI root folder not found")
    try:  # validate every input before the store is touched
        opened = [kitti.open_sequence(root, name) for name in names]
    except kitti.KittiFormatError as error:
        raise click.ClickException(str(error)) from None

    tasks = []
    for sequence in opened:
        frames = FrameTable(sequence.poses_velo, sequence.timestamps, sequence.scan_indices)
        attributes = {"dataset": "kitti", "sensor": section["sensor"], "source": str(root / "sequences" / sequence.name),
                      "calibration": sequence.calib, "velo_to_cam": sequence.velo_to_cam.tolist()}
        try:
            store.prepare_group(url, sequence.name, layout, frames, attributes, overwrite=overwrite)
        except store.StoreMismatchError as error:
            raise click.ClickException(str(error)) from None
        paths = [str(p) for p in sequence.scan_paths]
        tasks += [(sequence.name, start, stop, (url, paths[start:stop], layout))
                  for start, stop in store.pending_blocks(url, sequence.name)]

    click.echo(f"ingest-kitti: {sum(len(s.scan_paths) for s in opened)} scans in {len(opened)} sequence(s), "
               f"{sum(b - a for _, a, b, _ in tasks)} to do, into {url}")
    if tasks:
        with common.dask_client(workers, scheduler) as client:
            runs = run_blocks(client, ingest_block, tasks, unit="scans")
    else:
        runs = {}
    store.finalize(url)
    for sequence in opened:
        run = runs.get(sequence.name)
        if run is None:
            click.echo(f"{sequence.name}: {len(sequence.scan_paths)} frames already done, nothing rewritten")
            continue
        counts, frames = run.counts, run.counts["frames"]
        click.echo(
            f"{sequence.name}: {frames} frames in {run.seconds:.1f} s ({frames / run.seconds:.1f} frames/s), "
            f"{store.stored_bytes(url, sequence.name) / len(sequence.scan_paths) / 1e6:.3f} MB/frame, "
            f"{counts['outside_vertical'] / max(counts['points'], 1):.2%} of points outside the vertical FOV, "
            f"{counts['dropped_nonfinite']} non-finite points dropped"
        )
