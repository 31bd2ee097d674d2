"""The docs and the README state the present code: docs/cli.md is what `python -m pipelines.cli_docs` renders, every
`pipe` command they quote exists with the options it names, every link between them resolves, the README's test
command is the one CI runs, and both stay within their size budgets."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

from pipelines.cli import COMMANDS, main
from pipelines.cli_docs import render

ROOT = Path(__file__).resolve().parents[1]
CLI_MD = ROOT / "docs" / "cli.md"
README = ROOT / "README.md"
PAGES = sorted((ROOT / "docs").glob("*.md"))
WRITTEN = [README, *(page for page in PAGES if page != CLI_MD)]  # written by hand; cli.md is generated
DOCS_BUDGET = 70_000  # bytes of docs/*.md together, cli.md included
README_BUDGET = 12_000


def test_cli_reference_is_current():
    assert CLI_MD.read_text() == render(), "docs/cli.md is out of date: python -m pipelines.cli_docs > docs/cli.md"


def test_cli_reference_names_every_stage_and_option():
    text = render()
    ctx = click.Context(main)
    for name in COMMANDS:
        assert f"## `pipe {name}`" in text
        options = [param for param in main.get_command(ctx, name).params if isinstance(param, click.Option)]
        assert options and all(f"`{option.opts[0]}" in text for option in options), name


def quoted_commands(text: str) -> list[str]:
    """Every `pipe ...` command of a page: inline code spans and the lines of its code blocks."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, re.DOTALL)
    lines = [line for block in blocks for line in block.replace("\\\n", " ").splitlines()]
    prose = re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.DOTALL)
    spans = [" ".join(span.split()) for span in re.findall(r"`([^`]+)`", prose)]
    commands = [re.sub(r"^time ", "", c.strip()) for c in lines + spans]
    return [c for c in commands if c.startswith("pipe ") or c == "pipe"]


def option_names(command: click.Command, ctx: click.Context) -> set[str]:
    return {name for param in command.get_params(ctx) for name in (*param.opts, *param.secondary_opts)}


@pytest.mark.parametrize("page", WRITTEN, ids=lambda p: p.name)
def test_every_quoted_pipe_command_exists_with_its_options(page):
    ctx = click.Context(main)
    quoted = quoted_commands(page.read_text())
    for line in quoted:
        words = [w for w in shlex.split(line.replace("...", ""), comments=True) if w]
        command, options = main, option_names(main, ctx)
        if len(words) > 1 and not words[1].startswith("-"):
            if words[1].isupper():  # a placeholder: `pipe STAGE --help`
                continue
            assert words[1] in COMMANDS, f"{page.name}: `{line}`: no stage {words[1]}"
            command = main.get_command(ctx, words[1])
            options = option_names(command, click.Context(command, parent=ctx, info_name=words[1]))
        for word in words[2:] if command is not main else words[1:]:
            if word.startswith("--"):
                assert word.split("=")[0] in options, f"{page.name}: `{line}`: no option {word}"


def anchors(text: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    headings = re.findall(r"^#+ (.+)$", re.sub(r"```.*?```", "", text, flags=re.DOTALL), re.MULTILINE)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


@pytest.mark.parametrize("page", [README, *PAGES], ids=lambda p: p.name)
def test_links_resolve(page):
    for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        assert linked.exists(), f"{page.name}: link to {target}: no such file"
        if anchor:
            assert anchor in anchors(linked.read_text()), f"{page.name}: link to {target}: no such heading"


def test_the_readme_test_command_is_the_one_ci_runs():
    quick_start = README.read_text().split("## Quick start", 1)[1]
    commands = re.search(r"```bash\n(.*?)```", quick_start, re.DOTALL).group(1).splitlines()
    assert len(commands) == 2 and commands[0].endswith("pipe demo --out demo")
    test_command = commands[1].split(" && ")
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_command[-2:] == ['pip install ".[test]"', "pytest -q"]
    assert re.search(r'^pip install "\.\[test\]" && .*pytest -q', ci, re.MULTILINE)


def test_docs_and_readme_stay_within_their_budgets():
    assert sum(len(page.read_bytes()) for page in PAGES) <= DOCS_BUDGET
    assert len(README.read_bytes()) <= README_BUDGET
