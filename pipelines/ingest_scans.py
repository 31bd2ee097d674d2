"""`pipe ingest-scans`: any recording KISS-ICP's dataloaders read, to the store `pipe ingest-kitti` writes, on Dask.

The same groups, arrays and resumable blocks as `pipe ingest-kitti` (its `ingest` runs them):
vertex and normal maps, poses where the dataloader has ground truth (NaN otherwise), timestamps
where it has them (NaN otherwise) and the scan order as ``source_index``, so `pipe train` runs on
any of them. Each Dask task opens the dataloader itself and reads its block of scans.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from pipelines import common


def ingest_block(group: str, start: int, stop: int, payload: tuple[str, tuple[str, str, str | None, str | None], Any]) -> dict[str, int]:
    """Read scans [start, stop) through the dataloader, project them and write the block (runs on a worker)."""
    from deeplo.formats.kiss import open_dataloader
    from pipelines.blocks import write_map_block

    url, (dataloader, root, sequence, topic), layout = payload
    scans = open_dataloader(dataloader, Path(root), sequence, topic)
    return write_map_block(url, group, start, stop, (scans.read(k) for k in range(start, stop)), layout)


@click.command("ingest-scans")
@click.option("--dataloader", required=True, help="KISS-ICP dataloader: kitti, kitti_raw, mulran, nclt, ncd, nuscenes, "
                                                  "ouster, rosbag, mcap, generic, ... (needs the kiss extra).")
@click.option("--root", type=click.Path(exists=True, path_type=Path), required=True, help="What the dataloader reads.")
@click.option("--sequences", help="Sequences of a multi-sequence dataset (kitti, kitti_raw, nuscenes, helipr), e.g. 00,01.")
@click.option("--topic", help="Point-cloud topic of a rosbag / mcap recording.")
@click.option("--out", required=True, help="Store path or fsspec URL.")
@click.option("--codec", type=click.Choice(["quantized", "lossless"]), help="Map encoding. Default: catalog kitti.store.codec.name.")
@common.dask_options
@common.storage_options
@click.option("--overwrite", is_flag=True, help="Rebuild groups that exist, even when complete.")
@click.pass_context
def command(ctx: click.Context, dataloader: str, root: Path, sequences: str | None, topic: str | None, out: str,
            codec: str | None, workers: int, scheduler: str | None, overwrite: bool) -> None:
    """Project the scans of a recording to vertex/normal maps (the catalog's kitti parameters) into STORE/<sequence>."""
    from deeplo import store
    from deeplo.catalog import layout as catalog_layout
    from deeplo.formats.kiss import open_dataloader
    from deeplo.formats.scans import ScanReadError
    from deeplo.store import FrameTable
    from pipelines.ingest_kitti import IngestGroup, ingest

    section = common.catalog(ctx)["kitti"]
    layout = catalog_layout(section)
    if codec:
        layout = replace(layout, codec=replace(layout.codec, name=codec))
    try:
        names = common.parse_names(sequences) if sequences else [None]
        opened = [open_dataloader(dataloader, root, name, topic) for name in names]  # all checked before any write
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        inputs = store.input_digest({}, {f"{root} (file names, sizes or modification times)": files})
        groups = [IngestGroup(scans.name, FrameTable(scans.ground_truth, scans.timestamps, scans.frames),
                              {"dataset": dataloader, "sensor": dataloader, "source": str(root), "dataloader": dataloader},
                              inputs, lambda start, stop, name=name: (dataloader, str(root), name, topic))
                  for scans, name in zip(opened, names)]
        ingest("ingest-scans", out, layout, groups, ingest_block, workers, scheduler, overwrite)
    except (ScanReadError, RuntimeError, ValueError) as error:
        raise click.ClickException(str(error)) from None
