"""How a command's failures reach its user: one line each, and what Ctrl-C or SIGTERM leaves behind."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from pathlib import Path

import click

from deeplo.runtime.errors import one_line

RERUN = "what is written is whole (outputs are renamed into place when complete); rerun the command to redo the rest"


def _rerun() -> str:
    return RERUN


_interrupt_note: Callable[[], str] = _rerun  # the note on_interrupt sets; until then, rerun


def on_interrupt(note: Callable[[], str] = lambda: RERUN) -> None:
    """Set what this command says when Ctrl-C or SIGTERM ends it: what is finished and kept, how to resume."""
    global _interrupt_note
    _interrupt_note = note


def interrupt_note() -> str:
    """The line's second half (`on_interrupt`), whatever state the stage is in."""
    try:
        return _interrupt_note()
    except Exception:  # noqa: BLE001 - the line must come out even when the stage's state cannot be read
        return RERUN


def one_line_errors(function: Callable) -> Callable:
    """Let a command's errors about its inputs (missing or damaged stores and groups, bad files) out as one line."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except (ValueError, KeyError, OSError) as error:  # deeplo.io.store.StoreError is a ValueError
            raise click.ClickException(one_line(error)) from None

    return wrapper


@contextlib.contextmanager
def locks(paths: list[Path], what: list[str]) -> Iterator[None]:
    """Hold the lock files ``paths`` (`deeplo.runtime.lock`) of ``what`` inside; a second writer is one line naming
    the holder, a lock of a process that is gone is taken over with a line saying so."""
    from deeplo.runtime import lock

    try:
        with lock.locked(paths, what, click.echo):
            yield
    except lock.Locked as error:
        raise click.ClickException(str(error)) from None
