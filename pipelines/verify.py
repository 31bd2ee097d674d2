"""`pipe verify`: every array of every group of a store is whole (chunks present and decoding, checksums included), its
summary metadata match its groups, and its folder holds nothing but its groups."""

from __future__ import annotations

import click

from pipelines import errors, options


@click.command("verify", context_settings=options.STAGE_SETTINGS)
@options.data_options
@options.storage_options
@errors.one_line_errors
def command(data: str, sequences: str | None) -> None:
    """Check every array of the store's groups (or of --sequences): maps, poses, timestamps, source indices, done flags.

    Also the store's summary metadata and what its folder holds. Exit 1 with each damaged or missing chunk by array and
    frame; rerunning the stage that built the store rewrites damaged map blocks, --overwrite rebuilds a group.
    """
    from deeplo.io import store

    url, names = options.data_groups(data, sequences)
    reports = [_report_group(url, name) for name in names]
    unreadable = [error for _, error in reports if error is not None]
    problems = sum(count for count, _ in reports)
    lines = [
        *(f"{url}: {problem}" for problem in store.summary_damage(url)),
        *(
            f"{entry}: not part of the store (a store's folder holds its groups alone)"
            for entry in store.foreign_entries(url)
        ),
    ]
    for line in lines:
        click.echo(line)
    problems += len(lines)
    if unreadable:  # the first group that cannot be read says why, as every other stage does
        raise click.ClickException(unreadable[0])
    if problems:
        click.echo(
            f"verify: {problems} problem(s) in {url}; rerun the stage that built it to rewrite damaged map "
            "blocks, or rebuild a group with damaged per-frame arrays (--overwrite)",
            err=True,
        )
        raise SystemExit(1)


def _report_group(url: str, name: str) -> tuple[int, str | None]:
    """Print what is damaged in one group (or that it is whole); return the number of problems and why the group
    cannot be read (None where it can)."""
    from deeplo.io import store

    try:
        group = store.stage_group(url, name)
        damage = sorted(
            [*store.table_damage(group), *store.damaged_frames(url, name)], key=lambda d: (d.frame, d.array)
        )
    except store.StoreError as error:
        return 1, str(error)
    done = int(group["done"][:].sum()) if not any(d.array == "done" for d in damage) else "?"
    if not damage:
        click.echo(
            f"{url}/{name}: {done} done frames of {group['done'].shape[0]}, every chunk of every array present "
            "and intact"
        )
        return 0, None
    click.echo(f"{url}/{name}: {len(damage)} damaged or missing chunk(s) ({done} done frames):")
    for item in damage:
        click.echo(f"  {url}/{name}: {item}")
    return len(damage), None
