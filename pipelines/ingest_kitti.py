"""`pipe ingest-kitti`: KITTI Velodyne scans to vertex and normal maps in a Zarr store, on Dask (`pipelines.ingest`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import click

from deeplo.runtime.errors import one_line
from pipelines import cluster, errors, options

if TYPE_CHECKING:
    from deeplo.io.ingest import IngestGroup
    from deeplo.io.store import GroupLayout
    from pipelines.ingest import GroupRun


@click.command("ingest-kitti", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--root",
    type=click.Path(path_type=Path),
    help="KITTI `dataset` folder (sequences/, poses/). Default: catalog kitti.raw_root.",
)
@click.option("--sequences", help="Sequences, e.g. 00,02-04. Default: catalog kitti.sequences.")
@click.option("--out", help="Store path or fsspec URL. Default: catalog kitti.store.url.")
@click.option(
    "--codec",
    type=click.Choice(["quantized", "lossless"]),
    help="Map encoding. Default: catalog kitti.store.codec.name.",
)
@cluster.dask_options
@options.storage_options
@click.option("--overwrite", is_flag=True, help="Rebuild groups that exist, even when complete.")
@click.pass_context
def command(
    ctx: click.Context,
    root: Path | None,
    sequences: str | None,
    out: str | None,
    codec: str | None,
    workers: int,
    scheduler: str | None,
    overwrite: bool,
) -> None:
    """Project KITTI scans to vertex/normal maps and write them to STORE/<sequence>."""
    from deeplo.io.catalog import layout as catalog_layout

    section = options.catalog(ctx)["kitti"]
    root = root or Path(section["raw_root"])
    names = (
        section["sequences"] if sequences is None else options.parse_sequences(sequences, options.kitti_sequences(root))
    )
    layout = catalog_layout(section)
    if codec:
        layout = replace(layout, codec=replace(layout.codec, name=codec))
    ingest_kitti(root, names, out or section["store"]["url"], layout, section["sensor"], workers, scheduler, overwrite)


def ingest_kitti(
    root: Path,
    names: list[str],
    url: str,
    layout: GroupLayout,
    sensor: str,
    workers: int,
    scheduler: str | None = None,
    overwrite: bool = False,
) -> None:
    """KITTI sequences ``names`` of the ``dataset`` folder ``root`` into the store ``url``, every input checked
    first."""
    from deeplo.io.formats import kitti
    from deeplo.io.ingest.kitti import kitti_block, kitti_groups

    if not root.is_dir():
        raise click.ClickException(f"{root}: KITTI root folder not found")
    try:  # validate every input before the store is touched
        groups = kitti_groups(root, names, sensor)
    except (kitti.KittiFormatError, OSError) as error:
        raise click.ClickException(one_line(error)) from None
    ingest_scans("ingest-kitti", url, layout, groups, kitti_block, workers, scheduler, overwrite)


def ingest_scans(
    stage: str,
    url: str,
    layout: GroupLayout,
    groups: list[IngestGroup],
    block: Callable[..., dict[str, int]],
    workers: int,
    scheduler: str | None,
    overwrite: bool,
) -> None:
    """`run_ingest` of scan groups, saying what it does and, per group, what it did."""
    from deeplo.io.ingest import frames_done
    from pipelines.ingest import run_ingest

    total = sum(len(group.frames) for group in groups)

    def announce(to_do: int) -> None:
        click.echo(f"{stage}: {total} scans in {len(groups)} sequence(s), {to_do} to do, into {url}")
        errors.on_interrupt(
            lambda: (
                f"{frames_done(url, groups)} of {total} frames are written and kept (marked done); "
                "rerun the same command to resume"
            )
        )

    runs = run_ingest(url, layout, groups, block, workers, scheduler, overwrite, announce)
    for group in groups:
        click.echo(_summary(url, group, runs.get(group.name), layout))


def _summary(url: str, planned: IngestGroup, run: GroupRun | None, layout: GroupLayout) -> str:
    """A group's line: frames, speed, size, points dropped, empty or near-empty frames."""
    from deeplo.io import store

    group = store.open_store(url, consolidated=False)[planned.name]
    sparse = store.sparse_frames(group)
    listed = ", ".join(f"{index:06d}" for index in group["source_index"][:][sparse[:5]]) + (
        ", ..." if len(sparse) > 5 else ""
    )
    empty = (
        f"{len(sparse)} empty or near-empty frames (under {store.SPARSE_SHARE:.0%} of pixels filled: {listed})"
        if len(sparse)
        else "no empty frames"
    )
    n = len(planned.frames)
    if run is None:
        return f"{planned.name}: {n} frames already done, nothing rewritten; {empty}"
    counts, frames = run.counts, run.counts["frames"]
    return (
        f"{planned.name}: {frames} frames in {run.seconds:.1f} s ({frames / run.seconds:.1f} frames/s), "
        f"{store.stored_bytes(url, planned.name) / n / 1e6:.3f} MB/frame, "
        f"{counts['outside_vertical'] / max(counts['points'], 1):.2%} of points outside the vertical FOV, "
        f"{counts['dropped_nonfinite']} non-finite points dropped, {counts['beyond_range']} points beyond the codec's "
        f"+-{layout.codec.coordinate_limit:.0f} m dropped, {empty}"
    )
