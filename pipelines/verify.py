"""`pipe verify`: every done frame of a store has its map chunks, and they decode (checksums included)."""

from __future__ import annotations

import click

from deeplo import store
from pipelines import common


@click.command("verify")
@click.argument("url", metavar="STORE")
@click.option("--group", "groups", help="Groups to check, e.g. 00,02-04. Default: every group.")
@common.storage_options
@common.one_line_errors
def command(url: str, groups: str | None) -> None:
    """Check that every done frame of STORE (or of --group) has its vertex and normal chunks and that they decode.

    Exit 1 with the list of damaged frames; rerunning the stage that built the store rewrites their blocks.
    """
    root = store.open_store(url, consolidated=False)
    names = common.parse_groups(groups) if groups else sorted(root.group_keys())
    damaged = 0
    for name in names:
        if name not in root:
            raise click.ClickException(f"{url}: no group {name!r} (has {sorted(root.group_keys())})")
        damage = store.damaged_frames(url, name)
        done = int(root[name]["done"][:].sum())
        if damage:
            click.echo(f"{url}/{name}: {len(damage)} damaged map chunk(s) of {done} done frames:")
            for item in damage:
                click.echo(f"  {url}/{name}: {item}")
        else:
            click.echo(f"{url}/{name}: {done} done frames of {root[name]['done'].shape[0]}, every map chunk present and intact")
        damaged += len(damage)
    if damaged:
        click.echo(f"verify: {damaged} damaged map chunk(s); rerun the stage that built {url} to rewrite their blocks", err=True)
        raise SystemExit(1)
