"""Old spellings of options, kept for one release: hidden from help, each use one line on stderr naming the new one.

``@old_spelling("--workers", "--dask-workers")`` over a command (or over the options of a function that becomes
one) adds ``--workers`` as a hidden option that fills ``--dask-workers``; an old spelling without dashes (``STORE``)
is a positional argument. Given both ways at once, the command refuses with a usage error.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import click
from click.core import ParameterSource

Target = TypeVar("Target", bound=Callable[..., Any])


class _HiddenArgument(click.Argument):
    """A positional argument left out of the usage line."""

    def get_usage_pieces(self, ctx: click.Context) -> list[str]:
        return []


def old_spelling(old: str, new: str) -> Callable[[Target], Target]:
    """Decorator: ``old`` (an option, or a positional argument when it has no dashes) fills option ``new``."""

    def decorate(target: Target) -> Target:
        params = (
            target.params if isinstance(target, click.Command) else target.__dict__.setdefault("__click_params__", [])
        )
        option = next(param for param in params if new in param.opts)
        params.append(_alias(old, option))
        return target

    return decorate


def _alias(old: str, option: click.Parameter) -> click.Parameter:
    """The hidden parameter ``old``; ``option`` takes its value, as if given on the command line."""
    new, key, name = option.opts[0], f"old spelling of {option.name}", f"old_{option.name}"

    def take(ctx: click.Context, param: click.Parameter, value: Any) -> None:
        if ctx.get_parameter_source(param.name) is not ParameterSource.COMMANDLINE:
            return
        click.echo(f"{ctx.info_name}: {old} is now {new}; the old spelling goes in the next release", err=True)
        if ctx.get_parameter_source(option.name) is ParameterSource.COMMANDLINE:
            raise click.UsageError(f"{old} is the old spelling of {new}: give it once", ctx)
        ctx.meta[key] = value

    consume = option.consume_value

    def consume_value(ctx: click.Context, opts: Any) -> tuple[Any, ParameterSource]:
        value, source = consume(ctx, opts)
        if key not in ctx.meta:
            return value, source
        if source is ParameterSource.COMMANDLINE:
            raise click.UsageError(f"{old} is the old spelling of {new}: give it once", ctx)
        return ctx.meta.pop(key), ParameterSource.COMMANDLINE

    option.consume_value = consume_value  # the given old value is this option's, checked by its type as usual
    settings = {"type": option.type, "nargs": option.nargs, "expose_value": False, "callback": take}
    if old.startswith("-"):
        alias = click.Option([old, name], hidden=True, multiple=option.multiple, **settings)
    else:
        alias = _HiddenArgument([name], required=False, **settings)
    alias.spelling = (old, new)
    return alias


def old_spellings(command: click.Command) -> list[tuple[str, str]]:
    """The ``(old, new)`` spellings `old_spelling` keeps in ``command``."""
    return [param.spelling for param in command.params if hasattr(param, "spelling")]
