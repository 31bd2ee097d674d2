"""`pipe` in-process, as the tests run it: click's CliRunner on `pipelines.cli.main`, the arguments as strings."""

from __future__ import annotations

from click.testing import CliRunner, Result

from pipelines.cli import main


def pipe(*args) -> Result:
    """`pipe ARGS`: its result, a failure included (click catches an exception into it)."""
    return CliRunner().invoke(main, [str(a) for a in args])


def run(*args: object) -> Result:
    """`pipe ARGS`, which must succeed (an exception propagates)."""
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result


def pipe_ok(*args) -> None:
    """`pipe ARGS`, which must succeed; a failure shows the last 2000 characters of a long run's output."""
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output[-2000:]
