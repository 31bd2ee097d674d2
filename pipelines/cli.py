"""`pipe`: the deeplo command line, one sub-command per stage.

Commands are registered by name in `COMMANDS` and imported only when used (`pipe STAGE ...`)
or listed (`pipe --help`). A stage module's top level imports only click and light modules
(no torch, numpy, scipy, Dask, Zarr, numba or tqdm; tests/pipelines/test_cli.py checks): heavy imports go inside the
functions that need them, so every ``--help`` answers at once.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import signal
import sys
import threading
from pathlib import Path

import click

from pipelines.options import STAGE_SETTINGS

CATALOG_ENV = "DEEPLO_CATALOG"

COMMANDS = {  # name -> "module:attribute" of its click command, in workflow order (`pipe --help`); a stage is one line
    "make-sample": "pipelines.make_sample:command",
    "ingest-kitti": "pipelines.ingest_kitti:command",
    "ingest-scans": "pipelines.ingest_scans:command",
    "build-oxford-submaps": "pipelines.build_oxford_submaps:command",
    "train": "pipelines.train:command",
    "infer": "pipelines.infer:command",
    "odometry": "pipelines.odometry:command",
    "evaluate": "pipelines.evaluate:command",
    "loss-landscape": "pipelines.figures:loss_landscape_command",
    "show": "pipelines.figures:show_command",
    "map": "pipelines.figures:map_command",
    "verify": "pipelines.verify:command",
    "demo": "pipelines.demo:command",
}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is, so that every stage unwinds as on Ctrl-C (locks released, temporary files
    removed)."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


class LazyGroup(click.Group):
    """A group whose sub-commands are imported from `COMMANDS` on first use (added commands win).

    Ctrl-C and SIGTERM end a command with one line (what is kept, how to resume: `pipelines.errors.on_interrupt`)
    and exit 130 / 143, never with a traceback.
    """

    def main(self, *args, **kwargs):
        sys.unraisablehook = _abandoned_requests_quiet(sys.unraisablehook)
        if threading.current_thread() is not threading.main_thread():  # signal handlers belong to the main thread
            return super().main(*args, **kwargs)
        previous = signal.signal(signal.SIGTERM, _terminate)
        try:
            return super().main(*args, **kwargs)
        finally:
            signal.signal(signal.SIGTERM, previous)

    def invoke(self, ctx: click.Context):
        from pipelines.errors import interrupt_note, on_interrupt

        on_interrupt()
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt as interrupt:
            terminated = isinstance(interrupt, Terminated)
            _close_progress_bars()  # their last redraw comes before the line, not after it
            click.echo(
                f"{ctx.invoked_subcommand}: {'terminated (SIGTERM)' if terminated else 'interrupted (Ctrl-C)'}; "
                f"{interrupt_note()}",
                err=True,
            )
            raise click.exceptions.Exit(143 if terminated else 130) from None

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(dict.fromkeys([*COMMANDS, *super().list_commands(ctx)]))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self.commands or name not in COMMANDS:
            return super().get_command(ctx, name)
        module, _, attribute = COMMANDS[name].partition(":")
        return getattr(importlib.import_module(module), attribute)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The commands, each with the whole first sentence of its help (click's short help cuts it)."""
        rows = [
            (name, first_sentence(command.help or ""))
            for name in self.list_commands(ctx)
            if (command := self.get_command(ctx, name)) is not None and not command.hidden
        ]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def first_sentence(text: str) -> str:
    """The first sentence of a help text (of its first paragraph, on one line)."""
    paragraph = " ".join(inspect.cleandoc(text).split("\n\n")[0].split())
    match = re.match(r".*?[.!?](?=\s+[A-Z]|$)", paragraph)
    return match.group(0) if match else paragraph


def _abandoned_requests_quiet(hook):
    """``hook`` without the reports of an object store's requests abandoned when one of them failed (their coroutines,
    closed as the command exits, each printed a traceback after its one-line error)."""
    if getattr(hook, "abandoned_requests_quiet", False):
        return hook

    def quiet(unraisable) -> None:
        if not (inspect.iscoroutine(unraisable.object) and "different Context" in str(unraisable.exc_value)):
            hook(unraisable)

    quiet.abandoned_requests_quiet = True
    return quiet


def _close_progress_bars() -> None:
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        bar.close()


@click.group(cls=LazyGroup, context_settings={**STAGE_SETTINGS, "max_content_width": 100})
@click.option(
    "--catalog",
    type=click.Path(dir_okay=False, path_type=Path),
    envvar=CATALOG_ENV,
    help=f"Data catalog (YAML). Default: ${CATALOG_ENV}, else ./data_catalog.yaml, else the built-in one (paths from "
    "the working directory).",
)
@click.version_option(package_name="deeplo")
@click.pass_context
def main(ctx: click.Context, catalog: Path | None) -> None:
    """deeplo: geometry-aware deep LiDAR odometry, from raw scans to metrics."""
    ctx.obj = catalog


if __name__ == "__main__":  # pragma: no cover
    main(prog_name=os.path.basename(__file__))
