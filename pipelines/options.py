"""The options every stage shares and what they name: the catalog, sequences and stores, checkpoints, storage."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

import click

STAGE_SETTINGS = {"help_option_names": ["-h", "--help"]}  # each stage's, as `pipe`'s: the same also when invoked alone


def catalog(ctx: click.Context) -> dict[str, Any]:
    """The catalog of ``--catalog`` / ``$DEEPLO_CATALOG``, else ./data_catalog.yaml, else the built-in one."""
    from deeplo.io.catalog import CatalogError, load_built_in_catalog, load_catalog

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
            absent = next(
                (
                    f"{i:0{len(first)}d}"
                    for i in range(int(first), int(last) + 1)
                    if f"{i:0{len(first)}d}" not in existing
                ),
                None,
            )  # found within len(existing) + 1 steps
            if absent is not None:
                raise click.BadParameter(
                    f"{absent} of {part!r} is not there (there are {len(existing)}: "
                    f"{', '.join(sorted(existing)[:8])}{', ...' if len(existing) > 8 else ''})",
                    param_hint="--sequences",
                )
        if int(last) - int(first) >= MAX_RANGE:
            raise click.BadParameter(
                f"range {part!r} names {int(last) - int(first) + 1} sequences, more than {MAX_RANGE}",
                param_hint="--sequences",
            )
        names += [f"{i:0{len(first)}d}" for i in range(int(first), int(last) + 1)]
    if not names:
        raise click.BadParameter("no sequence given", param_hint="--sequences")
    return list(dict.fromkeys(names))


def parse_groups(text: str, existing: Collection[str] | None = None) -> list[str]:
    """Store groups: KITTI sequence numbers and ranges (``09,10``, ``00-02``) and other names (``2014-05-14-13-50-20``);
    ranges checked against the ``existing`` groups (`parse_sequences`)."""
    return list(
        dict.fromkeys(
            name
            for part in parse_names(text)
            for name in (parse_sequences(part, existing) if re.fullmatch(r"\d+(-\d+)?", part) else [part])
        )
    )


def kitti_sequences(root: Path) -> set[str] | None:
    """The sequence folders of a KITTI ``dataset`` folder (None without one: nothing to check against)."""
    folder = root / "sequences"
    return {p.name for p in folder.iterdir() if p.is_dir()} if folder.is_dir() else None


def data_options(function=None, *, single: bool = False):
    """The ``--data STORE`` and ``--sequences 09,10`` options: one spelling for "which sequences" in every command.

    Resolve them with `data_groups`. ``single``: the command takes one sequence.
    """
    what = (
        "Sequence (store group), e.g. 00"
        if single
        else "Sequences (store groups), e.g. 09,10, 00-02 or traversal names"
    )
    default = "the store's only group" if single else "every group of the store"

    def decorate(command):
        command = click.option(
            "--sequences", metavar="SEQ" if single else "SEQ[,SEQ...]", help=f"{what}. Default: {default}."
        )(command)
        return click.option(
            "--data",
            required=True,
            metavar="STORE[:SEQ,...]",
            help="Store path or fsspec URL; STORE:09,10 is short for --data STORE --sequences 09,10.",
        )(command)

    return decorate if function is None else decorate(function)


def checkpoint_option(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """Click callback of a ``--checkpoint`` option: a shipped checkpoint's name (``default``) or an existing file."""
    if value is None:
        return None
    from deeplo.network.weights import resolve_checkpoint

    try:
        path = resolve_checkpoint(value)
    except FileNotFoundError as error:
        raise click.BadParameter(str(error), ctx, param) from None
    if not path.is_file():
        raise click.BadParameter(f"file {str(path)!r} does not exist", ctx, param)
    return path


def outside_stores(ctx: click.Context, param: click.Parameter, value: Path | None) -> Path | None:
    """Click callback of an output folder option: refused when it is a store or lies inside one."""
    if value is None:
        return None
    from deeplo.io.store import StoreError, check_outside_stores

    try:
        check_outside_stores(value)
    except StoreError as error:
        raise click.BadParameter(str(error), ctx, param) from None
    return value


def mirror_average_option(function):
    """``--mirror-average/--no-mirror-average`` of a command that runs a checkpoint (None: as it was trained)."""
    return click.option(
        "--mirror-average/--no-mirror-average",
        default=None,
        help="Average the prediction with the mirrored pair's (2x the time). Default: if trained with --mirror.",
    )(function)


def split_data(spec: str) -> tuple[str, str | None]:
    """``STORE[:09,10]`` -> ``(STORE, "09,10" or None)`` (the colon of a URL scheme or a path is not one)."""
    url, _, names = spec.rpartition(":")
    if not url or "/" in names or "\\" in names:
        return spec, None
    return url, names


def data_groups(
    spec: str, sequences: str | None = None, single: bool = False, stores_only: bool = True
) -> tuple[str, list[str]]:
    """The store and groups of ``--data STORE[:SEQ,...]`` and ``--sequences``; without either list, every group of the
    store.

    Groups a local store does not hold are refused; so is ``spec`` when it is no store, unless not ``stores_only``
    (evaluation's KITTI poses folders and TUM files).
    """
    url, names = split_data(spec)
    if names is not None and sequences is not None:
        raise click.UsageError(f"--data {spec} names sequences and --sequences {sequences} too: give them once")
    names = names if names is not None else sequences
    local = "://" not in url.removeprefix("file://")  # remote stores are opened only when no sequences are named
    if not local:
        from deeplo.io.store import StoreError, check_scheme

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
    from deeplo.io import store  # zarr only for the commands that open a store

    try:
        return sorted(store.open_store(url).group_keys())
    except store.StoreUnavailable as error:
        raise click.ClickException(str(error)) from None
    except (OSError, ValueError, KeyError):
        return None


def parse_names(text: str, option: str | None = None) -> list[str]:
    """A comma-separated list of names (of ``option``), each once; an empty list is refused."""
    names = list(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not names:
        raise click.BadParameter("no name given", param_hint=option)
    return names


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
        from deeplo.io.store import use_storage_options

        use_storage_options(options)

    return click.option(
        "--storage-options",
        envvar=STORAGE_ENV,
        expose_value=False,
        callback=apply,
        metavar="JSON",
        help=f's3:// stores: s3fs keyword arguments as JSON, e.g. \'{{"endpoint_url": "http://127.0.0.1:9000"}}\' '
        f"(also ${STORAGE_ENV}; AWS_* variables work as usual).",
    )(function)


class Device(click.ParamType):
    """Where a network runs: auto (CUDA when present), cpu, cuda or cuda:N (`deeplo.runtime.devices`), checked to be
    here."""

    name = "auto|cpu|cuda|cuda:N"

    def get_metavar(self, param, ctx=None) -> str:
        return f"[{self.name}]"

    def convert(self, value, param, ctx):
        from deeplo.runtime.devices import check_available

        try:
            return check_available(str(value))
        except ValueError as error:
            self.fail(str(error), param, ctx)


DEVICE = Device()


def device_option(what: str) -> Callable:
    """The ``--device`` of a command that runs ``what`` on torch."""
    return click.option(
        "--device",
        type=DEVICE,
        default="auto",
        show_default=True,
        help=f"Where {what} runs: auto (CUDA when present), cpu, cuda or cuda:N.",
    )
