"""`pipe build-oxford-submaps`: RobotCar push-broom scans to 80 m INS-interpolated submaps, as vertex
and normal maps in a Zarr store, on Dask.

The plan of each traversal and the block function are `deeplo.io.ingest.oxford`'s; `pipelines.ingest` runs them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from pipelines import cluster, options

if TYPE_CHECKING:
    from deeplo.io.ingest.oxford import PlannedTraversal
    from pipelines.ingest import GroupRun


@click.command("build-oxford-submaps", context_settings=options.STAGE_SETTINGS)
@click.option(
    "--root",
    type=click.Path(path_type=Path),
    help="Folder of traversal folders ROOT/<datetime>/. Default: catalog oxford.raw_root.",
)
@click.option(
    "--sequences",
    "traversals",
    help="Traversals, e.g. 2014-05-14-13-50-20,2014-06-25-16-22-15. Default: catalog oxford.traversals.",
)
@click.option("--out", help="Store path or fsspec URL. Default: catalog oxford.store.url.")
@click.option("--sensor", help="Push-broom laser whose scans are accumulated. Default: catalog oxford.sensor.")
@click.option(
    "--extrinsics",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder of SDK extrinsics (<sensor>.txt, ins.txt). Default: catalog oxford.extrinsics, else the shipped "
    "copies.",
)
@cluster.dask_options
@options.storage_options
@click.option("--overwrite", is_flag=True, help="Rebuild groups that exist, even when complete.")
@click.pass_context
def command(
    ctx: click.Context,
    root: Path | None,
    traversals: str | None,
    out: str | None,
    sensor: str | None,
    extrinsics: Path | None,
    workers: int,
    scheduler: str | None,
    overwrite: bool,
) -> None:
    """Accumulate push-broom scans into submaps, project them and write them to STORE/<traversal>."""
    section = options.catalog(ctx).get("oxford")
    if section is None:
        raise click.ClickException("the data catalog has no oxford section")
    names = section["traversals"] if traversals is None else options.parse_names(traversals, "--sequences")
    build_submaps(
        section,
        root or Path(section["raw_root"]),
        names,
        out or section["store"]["url"],
        sensor,
        extrinsics,
        workers,
        scheduler,
        overwrite,
    )


def build_submaps(
    section: dict[str, Any],
    root: Path,
    names: list[str],
    url: str,
    sensor: str | None = None,
    extrinsics: Path | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    overwrite: bool = False,
) -> None:
    """The submaps of traversals ``names`` under ``root`` into the store ``url``, with the catalog ``section``'s
    parameters (and its sensor and extrinsics by default), every input checked first."""
    from deeplo.io.catalog import layout as catalog_layout
    from deeplo.io.ingest.oxford import plan_traversal, submap_block
    from deeplo.io.submaps import SubmapParams
    from pipelines.ingest import run_ingest

    sensor = sensor or section["sensor"]
    extrinsics = extrinsics or (Path(section["extrinsics"]) if section["extrinsics"] else None)
    layout = catalog_layout(section)
    params = SubmapParams(**section["submaps"])
    if not root.is_dir():
        raise click.ClickException(f"{root}: RobotCar root folder not found")
    try:  # validate every input before the store is touched
        planned = [
            plan_traversal(root, name, sensor, extrinsics, params, section["ins"], section["types"].get(name, ""))
            for name in names
        ]
    except (ValueError, OSError) as error:
        raise click.ClickException(
            f"{error.filename}: {error.strerror}" if isinstance(error, OSError) else str(error)
        ) from None

    def announce(to_do: int) -> None:
        click.echo(
            f"build-oxford-submaps: {sum(len(t.plan) for t in planned)} submaps from "
            f"{sum(len(t.plan.scan_times) for t in planned)} scans in {len(planned)} traversal(s), {to_do} to do, "
            f"into {url}"
        )

    runs = run_ingest(
        url,
        layout,
        [traversal.group() for traversal in planned],
        submap_block,
        workers,
        scheduler,
        overwrite,
        announce,
        unit="submaps",
    )
    for traversal in planned:
        click.echo(_summary(url, traversal, runs.get(traversal.name)))


def _summary(url: str, traversal: PlannedTraversal, run: GroupRun | None) -> str:
    from deeplo.io import store

    plan, name = traversal.plan, traversal.name
    dropped = plan.dropped
    scans = (
        f"{len(plan.scan_times)} scans: {int(plan.scan_used.sum())} used, {sum(dropped.values())} dropped "
        f"({dropped['outside_ins']} outside the INS, {dropped['ins_gap']} in INS gaps, "
        f"{dropped['bad_ins_status']} bad INS status, {dropped['at_rest']} at rest)"
    )
    if run is None:
        return f"{name}: {len(plan)} submaps already done, nothing rewritten; {scans}"
    counts, submaps = run.counts, run.counts["frames"]
    sparse = len(store.sparse_frames(store.open_store(url, consolidated=False)[name]))
    return (
        f"{name}: {submaps} submaps in {run.seconds:.1f} s ({submaps / run.seconds:.1f} submaps/s), {scans}, "
        f"{store.stored_bytes(url, name) / len(plan) / 1e6:.3f} MB/submap, "
        f"{counts['inside'] / max(counts['points'], 1):.1%} of points inside the FOV, "
        f"{counts['beyond_range']} points beyond the codec's range dropped, {sparse} empty or near-empty submaps"
    )
