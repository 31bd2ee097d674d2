"""docs/cli.md from the click commands: every stage, its description and every option with its default.

Options that three or more commands take with the same help text are listed once, under "Shared options", and named
in each command's section. Regenerate with ``python -m pipelines.cli_docs > docs/cli.md`` (tests/test_docs.py checks
that it is current).
"""

from __future__ import annotations

import inspect
from collections import Counter

import click

from pipelines.cli import main

WIDTH = 100  # the terminal width the help texts are wrapped for (fixed, so the output is the same everywhere)
SHARED_FROM = 3  # an option record (names and help) in at least this many commands is listed once


def render() -> str:
    """The Markdown reference of ``pipe`` and each of its sub-commands, in `pipe --help` order."""
    root = click.Context(
        main, info_name="pipe", **{**main.context_settings, "terminal_width": WIDTH, "max_content_width": WIDTH}
    )
    commands = [(name, main.get_command(root, name)) for name in main.list_commands(root)]
    contexts = {name: click.Context(command, parent=root, info_name=name) for name, command in commands}
    records = {name: options(command, contexts[name]) for name, command in commands}
    counts = Counter(record for rows in records.values() for record in rows)
    shared = [record for record, count in counts.items() if count >= SHARED_FROM]
    usage = " ".join(["pipe", *main.collect_usage_pieces(root)])
    lines = [
        "# Command-line reference",
        "",
        "Generated from the `pipe` commands by `python -m pipelines.cli_docs > docs/cli.md`; `pipe STAGE --help` "
        f"prints the same. Usage: `{usage}`; each command takes `-h, --help`.",
        "",
        f"`pipe` {inspect.cleandoc(main.help or '')}",
        "",
        *rows(options(main, root)),
        "",
        "## Shared options",
        "",
        "Each command's section names those it takes.",
        "",
        *rows(shared),
    ]
    for name, command in commands:
        lines += ["", f"## `pipe {name}`", ""]
        pieces = command.collect_usage_pieces(contexts[name])
        if pieces != ["[OPTIONS]"]:
            lines += [f"Usage: `{' '.join([contexts[name].command_path, *pieces])}`", ""]
        lines += [inspect.cleandoc(command.help or "")]
        own = [record for record in records[name] if record not in shared]
        common = [f"`{record[0].split()[0].rstrip(',')}`" for record in records[name] if record in shared]
        if common:
            lines += ["", "Shared: " + ", ".join(common) + "."]
        if own:
            lines += ["", *rows(own)]
    return "\n".join(lines).rstrip() + "\n"


def options(command: click.Command, ctx: click.Context) -> list[tuple[str, str]]:
    """Each option's (names, help) as `--help` prints it, without the help option itself."""
    help_names = set(command.get_help_option_names(ctx))
    params = [param for param in command.get_params(ctx) if not help_names & set(getattr(param, "opts", []))]
    return [(names, " ".join(text.split())) for names, text in filter(None, (p.get_help_record(ctx) for p in params))]


def rows(records: list[tuple[str, str]]) -> list[str]:
    """Options as a Markdown list, one line each."""
    return [f"- `{names}`: {text}" if text else f"- `{names}`" for names, text in records]


if __name__ == "__main__":
    print(render(), end="")
