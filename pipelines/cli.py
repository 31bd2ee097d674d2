"""`pipe`: the deeplo command line, one sub-command per stage."""

from __future__ import annotations

import os
from pathlib import Path

import click

from pipelines import (build_oxford_submaps, demo, evaluate, figures, infer, ingest_kitti, ingest_scans, make_sample,
                       odometry, train, verify)

CATALOG_ENV = "DEEPLO_CATALOG"


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option(
    "--catalog",
    type=click.Path(dir_okay=False, path_type=Path),
    envvar=CATALOG_ENV,
    help=f"Data catalog (YAML). Default: ${CATALOG_ENV}, else ./data_catalog.yaml, else the checkout's.",
)
@click.version_option(package_name="deeplo")
@click.pass_context
def main(ctx: click.Context, catalog: Path | None) -> None:
    """deeplo: geometry-aware deep LiDAR odometry, from raw scans to metrics."""
    ctx.obj = catalog


for command in (
    make_sample.command,
    ingest_kitti.command,
    build_oxford_submaps.command,
    train.command,
    infer.command,
    evaluate.command,
    *figures.commands,
    demo.command,
    odometry.command,
    ingest_scans.command,
    verify.command,
):
    main.add_command(command)

if __name__ == "__main__":  # pragma: no cover
    main(prog_name=os.path.basename(__file__))
