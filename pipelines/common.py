"""What every stage shares: the catalog, sequence lists, the Dask client, progress, one-line errors."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import json
import logging
import os
import re
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from deeplo.errors import one_line

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
RERUN = "what is written is whole (outputs are renamed into place when complete); rerun the command to redo the rest"
_interrupt_note: Callable[[], str] = lambda: RERUN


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


def catalog(ctx: click.Context) -> dict[str, Any]:
    """The catalog of ``--catalog`` / ``$DEEPLO_CATALOG``, else ./data_catalog.yaml, else the built-in one."""
    from deeplo.catalog import CatalogError, load_built_in_catalog, load_catalog

    local = Path.cwd() / "data_catalog.yaml"
    path = ctx.find_root().obj or (local if local.is_file() else None)
    try:
        return load_catalog(path) if path else load_built_in_catalog()
    except CatalogError as error:
        raise click.ClickException(str(error)) from None


MAX_RANGE = 10_000  # sequences one range may name (KITTI has 22): a longer one is a typo, refused before it is listed


def parse_sequences(text: str, existing: Collection[str] | None = None) -> list[str]:
    """``"00,02-04"`` -> ``["00", "02", "03", "04"]`` (width of the first bound kept), each named once, in order.

    A range is checked before it is listed: at most `MAX_RANGE` long, and with ``existing`` (what there is) its first
    sequence that is not there is named (single names are the caller's to check).
    """
    names: list[str] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise click.BadParameter(f"{part!r} is not a sequence number or range like 02-04", param_hint="--sequences")
        first, last = match.group(1), match.group(2) or match.group(1)
        if int(last) < int(first):
            raise click.BadParameter(f"range {part!r} runs backwards", param_hint="--sequences")
        if existing is not None and match.group(2):
            absent = next((f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1)
                           if f"{i:0{len(first)}d}" not in existing), None)  # found within len(existing) + 1 steps
            if absent is not None:
                raise click.BadParameter(f"{absent} of {part!r} is not there (there are {len(existing)}: "
                                         f"{', '.join(sorted(existing)[:8])}{', ...' if len(existing) > 8 else ''})",
                                         param_hint="--sequences")
        if int(last) - int(first) >= MAX_RANGE:
            raise click.BadParameter(f"range {part!r} names {int(last) - int(first) + 1} sequences, more than "
                                     f"{MAX_RANGE}", param_hint="--sequences")
        names += [f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1)]
    if not names:
        raise click.BadParameter("no sequence given", param_hint="--sequences")
    return list(dict.fromkeys(names))


def parse_groups(text: str, existing: Collection[str] | None = None) -> list[str]:
    """Store groups: KITTI sequence numbers and ranges (``09,10``, ``00-02``) and other names (``2014-05-14-13-50-20``);
    ranges checked against the ``existing`` groups (`parse_sequences`)."""
    return list(dict.fromkeys(name for part in parse_names(text) for name in
                              (parse_sequences(part, existing) if re.fullmatch(r"\d+(-\d+)?", part) else [part])))


def kitti_sequences(root: Path) -> set[str] | None:
    """The sequence folders of a KITTI ``dataset`` folder (None without one: nothing to check against)."""
    folder = root / "sequences"
    return {p.name for p in folder.iterdir() if p.is_dir()} if folder.is_dir() else None


def data_options(function=None, *, single: bool = False):
    """The ``--data STORE`` and ``--sequences 09,10`` options: one spelling for "which sequences" in every command.

    Resolve them with `data_groups`. ``single``: the command takes one sequence.
    """
    what = "Sequence (store group), e.g. 00" if single else "Sequences (store groups), e.g. 09,10, 00-02 or traversal names"
    default = "the store's only group" if single else "every group of the store"

    def decorate(command):
        command = click.option("--sequences", metavar="SEQ" if single else "SEQ[,SEQ...]",
                               help=f"{what}. Default: {default}.")(command)
        return click.option("--data", required=True, metavar="STORE[:SEQ,...]",
                            help="Store path or fsspec URL; STORE:09,10 is short for --data STORE --sequences 09,10.")(command)

    return decorate if function is None else decorate(function)


def checkpoint_option(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """Click callback of a ``--checkpoint`` option: a shipped checkpoint's name (``default``) or an existing file."""
    if value is None:
        return None
    from deeplo.weights import resolve_checkpoint

    try:
        path = resolve_checkpoint(value)
    except FileNotFoundError as error:
        raise click.BadParameter(str(error), ctx, param) from None
    if not path.is_file():
        raise click.BadParameter(f"file {str(path)!r} does not exist", ctx, param)
    return path


def mirror_average_option(function):
    """``--mirror-average/--no-mirror-average`` of a command that runs a checkpoint (None: as it was trained)."""
    return click.option("--mirror-average/--no-mirror-average", default=None,
                        help="Average the network's prediction with that of the mirrored pair (exact, 2x the network's "
                             "time). Default: when the checkpoint was trained with --mirror.")(function)


def split_data(spec: str) -> tuple[str, str | None]:
    """``STORE[:09,10]`` -> ``(STORE, "09,10" or None)`` (the colon of a URL scheme or a path is not one)."""
    url, _, names = spec.rpartition(":")
    if not url or "/" in names or "\\" in names:
        return spec, None
    return url, names


def data_groups(spec: str, sequences: str | None = None, single: bool = False,
                stores_only: bool = True) -> tuple[str, list[str]]:
    """The store and groups of ``--data STORE[:SEQ,...]`` and ``--sequences``; without either list, every group of the store.

    Groups a local store does not hold are refused; so is ``spec`` when it is no store, unless not ``stores_only``
    (evaluation's KITTI poses folders and TUM files).
    """
    url, names = split_data(spec)
    if names is not None and sequences is not None:
        raise click.UsageError(f"--data {spec} names sequences and --sequences {sequences} too: give them once")
    names = names if names is not None else sequences
    local = "://" not in url.removeprefix("file://")  # remote stores are opened only when no sequences are named
    if not local:
        from deeplo.store import StoreError, check_scheme

        try:
            check_scheme(url)
        except StoreError as error:  # the file system package it needs is not installed
            raise click.ClickException(str(error)) from None
    held = _store_groups(url) if names is None or local else None
    exists = not local or Path(url.removeprefix("file://")).exists()
    if not exists or held is None and (names is None or (local and stores_only)):
        hint = "; name the sequences (--sequences)" if exists and not stores_only else ""
        raise click.ClickException(f"{url}: no zarr store there{hint}")
    groups = held if names is None else parse_groups(names, held)
    unknown = [group for group in groups if held is not None and group not in held]
    if unknown:
        raise click.ClickException(f"{url}: no group {unknown[0]!r} (has {held})")
    if not groups:
        raise click.ClickException(f"{url}: the store has no groups")
    if single and len(groups) != 1:
        raise click.BadParameter(f"this command takes one sequence, got {', '.join(groups)}", param_hint="--sequences")
    return url, groups


def _store_groups(url: str) -> list[str] | None:
    """The sorted groups of the store at ``url``; None where there is no store."""
    from deeplo import store  # zarr only for the commands that open a store

    try:
        return sorted(store.open_store(url).group_keys())
    except (OSError, ValueError, KeyError):
        return None


def parse_names(text: str) -> list[str]:
    """A comma-separated list of names, each once."""
    names = list(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not names:
        raise click.BadParameter("no name given")
    return names


def dask_options(function):
    """The ``--workers`` and ``--scheduler`` options of a Dask stage."""
    function = click.option(
        "--scheduler",
        envvar=SCHEDULER_ENV,
        help=f"Address of an existing Dask scheduler (tcp://host:8786; also ${SCHEDULER_ENV}). Default: a local cluster.",
    )(function)
    return click.option(
        "--workers", type=click.IntRange(min=1), default=lambda: os.cpu_count() or 1, show_default="one per CPU core",
        help="Worker processes of the local cluster (one thread each).",
    )(function)


DASHBOARD = ":8787"  # Dask's own default; a busy port gets another one (Dask says which)

LOCAL_CLUSTER_CONFIG = {  # what the local cluster's workers run with; each cost a block task's CPU, measured
    # Dask's nannies set glibc's trim threshold to 64 kB, so every freed buffer went back to the system and each
    # scan's arrays were page-faulted in afresh: ~2000 page faults and a third of the task's CPU a scan
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # the statistical profiler (the dashboard's profile page) samples every thread's stack every 10 ms
    "distributed.worker.profile.enabled": False,
    # periodic checks: an idle 2-worker cluster took 77 ms CPU a second, 15 ms with these. The event-loop health
    # check (a loop blocked over 3 s is still reported), the nannies' memory check of their worker (a block task's
    # memory is bounded), the system monitor (the dashboard's CPU and memory plots)
    "distributed.admin.tick.interval": "1s",  # Dask: 20 ms
    "distributed.worker.memory.monitor-interval": "1s",  # Dask: 100 ms
    "distributed.admin.system-monitor.interval": "2s",  # Dask: 500 ms
}


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client of the given scheduler, or of a local cluster of ``workers`` single-threaded processes
    (`LOCAL_CLUSTER_CONFIG`) serving the Dask dashboard (when bokeh is installed); prints the dashboard's address
    either way."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            _say_dashboard(client)
            yield client
        return
    bokeh = importlib.util.find_spec("bokeh") is not None  # the dashboard's pages need it; Dask runs without
    # worker logs off: a failed task reaches the client as one line (`deeplo.ingest.blocks`), not as a task dump
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), _workers_ignore_ctrl_c():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=DASHBOARD,
                               silence_logs=logging.CRITICAL)
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), cluster, Client(cluster) as client:
        _say_dashboard(client, bokeh)
        yield client


@contextlib.contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """SIGINT ignored while worker processes are started: they inherit it, so Ctrl-C reaches this process alone, which
    then stops them (each worker printed its own KeyboardInterrupt traceback)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def environment_kept() -> Iterator[None]:
    """This process's environment as it was, afterwards: Dask's nannies set ``OMP_NUM_THREADS=1`` (and more) in
    it to spawn their workers, and a torch imported later in the same process (`pipe demo`) then ran on one thread."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def _say_dashboard(client: Client, bokeh: bool = True) -> None:
    """Print the address of the client's dashboard, or why there is none."""
    if not bokeh:
        click.echo("dask: no dashboard: bokeh is not installed (pip install 'bokeh>=3.1')")
    elif "dashboard" not in client.scheduler_info().get("services", {}):
        click.echo("dask: the scheduler serves no dashboard")
    else:
        click.echo(f"dask: dashboard at {client.dashboard_link}")


STORAGE_ENV = "DEEPLO_STORAGE_OPTIONS"


def storage_options(function):
    """The ``--storage-options`` of a command that reads or writes stores (s3:// needs the s3 extra)."""

    def apply(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
        if not value:
            return
        try:
            options = json.loads(value)
        except json.JSONDecodeError as error:
            raise click.BadParameter(f"not JSON: {error}", param_hint="--storage-options") from None
        if not isinstance(options, dict):
            raise click.BadParameter("must be a JSON object of keyword arguments", param_hint="--storage-options")
        from deeplo.store import use_storage_options

        use_storage_options(options)

    return click.option(
        "--storage-options", envvar=STORAGE_ENV, expose_value=False, callback=apply, metavar="JSON",
        help=f"s3:// stores: s3fs keyword arguments as JSON, e.g. '{{\"endpoint_url\": \"http://127.0.0.1:9000\"}}' "
             f"(also ${STORAGE_ENV}; AWS_* variables work as usual).",
    )(function)


def one_line_errors(function: Callable) -> Callable:
    """Let a command's errors about its inputs (missing or damaged stores and groups, bad files) out as one line."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        except (ValueError, KeyError, OSError) as error:  # deeplo.store.StoreError is a ValueError
            raise click.ClickException(one_line(error)) from None

    return wrapper


@contextlib.contextmanager
def locks(paths: list[Path], what: list[str]) -> Iterator[None]:
    """Hold the lock files ``paths`` (`deeplo.lock`) of ``what`` inside; a second writer is one line naming the holder,
    a lock of a process that is gone is taken over with a line saying so."""
    from deeplo import lock

    try:
        with lock.locked(paths, what, click.echo):
            yield
    except lock.Locked as error:
        raise click.ClickException(str(error)) from None
