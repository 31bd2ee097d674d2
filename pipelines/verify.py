"""`pipe verify`: every done frame of a store has its map chunks, and they decode (checksums included)."""

from __future__ import annotations

import click

from pipelines import aliases, errors, options


@aliases.old_spelling("STORE", "--data")
@click.command("verify", context_settings=options.STAGE_SETTINGS)
@options.data_options
@options.storage_options
@errors.one_line_errors
def command(data: str, sequences: str | None) -> None:
    """Check that every done frame of the store (or of --sequences) has its vertex and normal chunks and that they decode.

    Exit 1 with the list of damaged frames; rerunning the stage that built the store rewrites their blocks.
    """
    from deeplo import store

    url, names = options.data_groups(data, sequences)
    root = store.open_store(url, consolidated=False)
    damaged = 0
    for name in names:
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
