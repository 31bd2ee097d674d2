"""docs/cli.md from the click commands: every stage, its usage and every option with its default.

Regenerate with ``python -m pipelines.cli_docs > docs/cli.md`` (tests/test_docs.py checks that it is current).
"""

from __future__ import annotations

import inspect

import click

from pipelines.cli import main

WIDTH = 100  # the terminal width the help texts are wrapped for (fixed, so the output is the same everywhere)


def render() -> str:
    """The Markdown reference of ``pipe`` and each of its sub-commands, in `pipe --help` order."""
    root = click.Context(
        main, info_name="pipe", **{**main.context_settings, "terminal_width": WIDTH, "max_content_width": WIDTH}
    )
    lines = [
        "# Command-line reference",
        "",
        "Generated from the `pipe` commands by `python -m pipelines.cli_docs > docs/cli.md`; "
        "`pipe STAGE --help` prints the same.",
        "",
    ]
    lines += command_section(main, root, "pipe")
    for name in main.list_commands(root):
        command = main.get_command(root, name)
        lines += command_section(command, click.Context(command, parent=root, info_name=name), f"pipe {name}")
    return "\n".join(lines).rstrip() + "\n"


def command_section(command: click.Command, ctx: click.Context, title: str) -> list[str]:
    """One command's heading, usage, description and options table."""
    usage = " ".join([ctx.command_path, *command.collect_usage_pieces(ctx)])
    lines = [f"## `{title}`", "", "```", usage, "```", "", inspect.cleandoc(command.help or ""), ""]
    records = [param.get_help_record(ctx) for param in command.get_params(ctx)]
    rows = [f"| `{cell(names)}` | {cell(text)} |" for names, text in filter(None, records)]
    return [*lines, "| option | meaning |", "|---|---|", *rows, ""] if rows else lines


def cell(text: str) -> str:
    """Help text as one Markdown table cell."""
    return " ".join(text.split()).replace("|", "\\|")


if __name__ == "__main__":
    print(render(), end="")
