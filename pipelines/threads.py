"""The ``--threads`` option of the compute stages (`deeplo.runtime.threads`)."""

from __future__ import annotations

import click

from deeplo.runtime.threads import default_threads, use_threads

HELP = "CPU threads of torch, numba, OpenMP and BLAS. Default: the cores other work leaves free (1-minute load)."


def threads_option(function):
    """``--threads N``: every pool sized to N as the option is read, before the command loads torch or numba."""

    def apply(ctx: click.Context, param: click.Parameter, value: int) -> int:
        use_threads(value)
        return value

    return click.option(
        "--threads",
        type=click.IntRange(min=1),
        default=default_threads,
        callback=apply,
        expose_value=False,
        show_default="the free cores",
        help=HELP,
    )(function)
