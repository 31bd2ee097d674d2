"""What every stage shares: the catalog, sequence lists, the Dask client, progress."""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


def catalog(ctx: click.Context) -> dict[str, Any]:
    """The catalog of ``--catalog`` / ``$DEEPLO_CATALOG``, else ./data_catalog.yaml, else the checkout's."""
    defaults = (Path.cwd() / "data_catalog.yaml", Path(__file__).resolve().parents[1] / "data_catalog.yaml")
    path = ctx.find_root().obj or next((p for p in defaults if p.is_file()), None)
    if path is None:
        raise click.ClickException("no data catalog found: pass --catalog FILE or set DEEPLO_CATALOG")
    from deeplo.catalog import CatalogError, load_catalog

    try:
        return load_catalog(path)
    except CatalogError as error:
        raise click.ClickException(str(error)) from None


def parse_sequences(text: str) -> list[str]:
    """``"00,02-04"`` -> ``["00", "02", "03", "04"]`` (width of the first bound kept)."""
    names: list[str] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise click.BadParameter(f"{part!r} is not a sequence number or range like 02-04", param_hint="--sequences")
        first, last = match.group(1), match.group(2) or match.group(1)
        if int(last) < int(first):
            raise click.BadParameter(f"range {part!r} runs backwards", param_hint="--sequences")
        names += [f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1)]
    if not names:
        raise click.BadParameter("no sequence given", param_hint="--sequences")
    return names


def parse_groups(text: str) -> list[str]:
    """Store groups: KITTI sequence numbers and ranges (``09,10``, ``00-02``) and other names (``2014-05-14-13-50-20``)."""
    return [name for part in parse_names(text)
            for name in (parse_sequences(part) if re.fullmatch(r"\d+(-\d+)?", part) else [part])]


def parse_names(text: str) -> list[str]:
    """A comma-separated list of names."""
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise click.BadParameter("no name given")
    return names


def slug(name: str) -> str:
    """A method or group name as a file-name part."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "method"


def dask_options(function):
    """The ``--workers`` and ``--scheduler`` options of a Dask stage."""
    function = click.option(
        "--scheduler",
        envvar=SCHEDULER_ENV,
        help=f"Address of an existing Dask scheduler (tcp://host:8786; also ${SCHEDULER_ENV}). Default: a local cluster.",
    )(function)
    return click.option(
        "--workers", type=click.IntRange(min=1), default=os.cpu_count() or 1, show_default=True,
        help="Worker processes of the local cluster (one thread each).",
    )(function)


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client of the given scheduler, or of a local cluster of ``workers`` single-threaded processes."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            yield client
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            yield client
