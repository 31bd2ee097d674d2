"""`pipe ingest-scans`: any recording KISS-ICP's dataloaders read, to the store `pipe ingest-kitti` writes, on Dask.

The same groups, arrays and resumable blocks as `pipe ingest-kitti` (`deeplo.io.ingest.scans`), so
`pipe train` runs on any of them. Each Dask task opens the dataloader itself and reads its block of scans.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from pipelines import cluster, options


@click.command("ingest-scans", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--dataloader",
    required=True,
    help="KISS-ICP dataloader: kitti, kitti_raw, mulran, nclt, ncd, nuscenes, "
    "ouster, rosbag, mcap, generic, ... (needs the kiss extra).",
)
@click.option("--root", type=click.Path(exists=True, path_type=Path), required=True, help="What the dataloader reads.")
@click.option(
    "--sequences", help="Sequences of a multi-sequence dataset (kitti, kitti_raw, nuscenes, helipr), e.g. 00,01."
)
@click.option("--topic", help="Point-cloud topic of a rosbag / mcap recording.")
@click.option("--out", required=True, help="Store path or fsspec URL.")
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
    dataloader: str,
    root: Path,
    sequences: str | None,
    topic: str | None,
    out: str,
    codec: str | None,
    workers: int,
    scheduler: str | None,
    overwrite: bool,
) -> None:
    """Project the scans of a recording to vertex/normal maps (the catalog's kitti parameters) into STORE/<sequence>."""
    from deeplo.io.catalog import layout as catalog_layout
    from deeplo.io.formats.scans import ScanReadError
    from deeplo.io.ingest.scans import scan_groups, scans_block
    from pipelines.ingest_kitti import ingest_scans

    section = options.catalog(ctx)["kitti"]
    layout = catalog_layout(section)
    if codec:
        layout = replace(layout, codec=replace(layout.codec, name=codec))
    try:
        names = None if sequences is None else options.parse_names(sequences, "--sequences")
        groups = scan_groups(dataloader, root, names, topic)
        ingest_scans("ingest-scans", out, layout, groups, scans_block, workers, scheduler, overwrite)
    except (ScanReadError, RuntimeError, ValueError) as error:
        raise click.ClickException(str(error)) from None
