"""Opening stores and groups by path or fsspec URL: file-system packages and options, checks of what is opened."""

from __future__ import annotations

import functools
import json
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import fsspec
import zarr
from zarr.core.sync import sync

from deeplo.io.store.layout import (
    DAMAGED,
    GROUP_ARRAYS,
    MAP_ARRAYS,
    MARKER_KEYS,
    MAX_FRAMES,
    MAX_PIXELS,
    StoreError,
    StoreUnavailable,
)

# Quantised maps use numcodecs' fixed-scale codec and readers use consolidated metadata: both work
# with zarr-python (the only reader deeplo needs), which warns about them on every open.
warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr version 3 specification")
warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part in the Zarr format 3")
# writers' locks (`deeplo.runtime.lock`); anything else a store's folder should not hold, `pipe verify` names
warnings.filterwarnings("ignore", message=r"Object at .* is not recognized")

EXTRAS = {"s3": "s3", "gs": "gcs", "gcs": "gcs", "az": "azure", "abfs": "azure"}  # URL scheme -> fsspec package hint


Function = TypeVar("Function", bound=Callable)
METADATA_DAMAGE = (json.JSONDecodeError, UnicodeDecodeError)  # what zarr raises on reading a zarr.json that is no JSON


def damaged_metadata_file(url: str) -> str:
    """The first ``zarr.json`` of a local store (root, groups, arrays) that is no JSON; for object stores, the store."""
    local = url.removeprefix("file://")
    if "://" in local:
        return f"{url} (one of its zarr.json files)"
    root = Path(local)
    for path in [root / "zarr.json", *sorted(root.glob("*/zarr.json")), *sorted(root.glob("*/*/zarr.json"))]:
        try:
            json.loads(path.read_bytes())
        except (*METADATA_DAMAGE, OSError):
            return str(path)
    return f"{url} (one of its zarr.json files)"


def names_damaged_metadata(function: Function) -> Function:
    """``function(url, ...)`` with a metadata file that is no JSON raised as a `StoreError` naming the file."""

    @functools.wraps(function)
    def wrapper(url: str, *args, **kwargs):
        try:
            return function(url, *args, **kwargs)
        except METADATA_DAMAGE as error:
            raise StoreError(
                f"{damaged_metadata_file(url)}: damaged metadata file (not JSON: {error}); {DAMAGED}"
            ) from None

    return wrapper  # type: ignore[return-value]


@names_damaged_metadata
def open_store(url: str, mode: str = "r", consolidated: bool = True) -> zarr.Group:
    """Open a store root by path or fsspec URL; `StoreError` when there is none to read or its scheme's package is
    missing.

    Stages pass ``consolidated=False``: consolidated metadata is stale while they run.
    ``file://`` URLs are opened as local paths (fsspec's local file system creates no folders).
    """
    local = url.removeprefix("file://")
    check_scheme(local)
    try:
        return zarr.open_group(local, mode=mode, use_consolidated=None if consolidated else False)
    except Exception as error:  # noqa: BLE001 - an object store's faults come as its client library's own errors
        if "://" in local and (isinstance(error, PermissionError) or _client_fault(error)):
            raise _unavailable(url, error) from None
        if not isinstance(
            error, (FileNotFoundError, zarr.errors.GroupNotFoundError, zarr.errors.NodeTypeValidationError)
        ):
            raise
        if "://" not in local and (Path(local) / "zarr.json").is_file():
            raise StoreError(
                f"{damaged_metadata_file(url)}: damaged metadata file (zarr cannot read it); {DAMAGED}"
            ) from None
        raise StoreError(f"{url}: no zarr store there") from None


def _client_fault(error: BaseException) -> bool:
    """Whether an error is an object-store client's (botocore, aiohttp, ...) rather than the store's content."""
    return type(error).__module__.split(".")[0] in (
        "botocore",
        "aiobotocore",
        "aiohttp",
        "google",
        "azure",
        "gcsfs",
        "adlfs",
    ) or isinstance(error, (ConnectionError, TimeoutError))


def _unavailable(url: str, error: BaseException) -> StoreUnavailable:
    """The `StoreUnavailable` of an object store that refuses access or does not answer."""
    reason = (str(error).splitlines() or [type(error).__name__])[0][:160]
    if isinstance(error, PermissionError) or "credential" in reason.lower() or "accessdenied" in reason.lower():
        return StoreUnavailable(
            f"{url}: the object store refuses access ({reason}); check the credentials (AWS_* "
            "variables, --storage-options)"
        )
    return StoreUnavailable(
        f"{url}: the object store does not answer ({reason}); check its address "
        "(--storage-options endpoint_url) and the network"
    )


def check_scheme(url: str) -> None:
    """`StoreError` naming what to install when the URL's scheme has no fsspec file system here."""
    scheme = url.split("://", 1)[0] if "://" in url else "file"
    try:
        fsspec.get_filesystem_class(scheme)
    except (ImportError, ValueError):
        extra = EXTRAS.get(scheme)
        hint = (
            f"pip install 'deeplo[{extra}]'"
            if extra == "s3"
            else f"install the fsspec package for {scheme}:// ({extra or scheme}fs)"
        )
        raise StoreError(f"{url}: {scheme}:// stores need a package that is not installed: {hint}") from None


def check_writable(url: str) -> None:
    """Refuse an output store path that cannot become a store: one line naming the path and why.

    A `StoreError`. Local paths only (an object store answers for itself): not a file, not a non-empty folder
    that is no zarr store, not inside another store, not under a file, and in a folder this user may write.
    """
    check_scheme(url)
    if "://" in url.removeprefix("file://"):
        return
    path = Path(url.removeprefix("file://"))
    if path.is_file():
        raise StoreError(f"{path}: is a file, not a store folder")
    holder = enclosing_store(path.parent)
    if holder is not None:
        raise StoreError(f"{path}: lies inside the store {holder}; a store's folder holds its groups alone")
    if path.is_dir():
        if not (path / "zarr.json").is_file() and any(
            p.suffix != ".lock" for p in path.iterdir()
        ):  # a lock: a first run cut short
            raise StoreError(f"{path}: a non-empty folder that is not a zarr store; give a new or empty folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise StoreError(f"{path}: no permission to write there")
        return
    parent = next(p for p in path.parents if p.exists())
    if not parent.is_dir():
        raise StoreError(f"{path}: cannot be created, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise StoreError(f"{path}: cannot be created, no permission to write in {parent}")


def check_group_name(url: str, name: str) -> None:
    """`StoreError` unless ``name`` is one folder name (a group is a folder of its store, never a path beside or above
    it)."""
    if not name or Path(name).name != name or "\\" in name or name.startswith(".") or name.endswith(".lock"):
        raise StoreError(f"{url}: {name!r} is no group name (one folder name, not starting with a dot)")


def enclosing_store(path: Path) -> Path | None:
    """The zarr store (the outermost folder with a ``zarr.json``) that ``path`` is, or lies inside; None outside any."""
    path = Path(path).absolute()
    return next((folder for folder in reversed((path, *path.parents)) if (folder / "zarr.json").is_file()), None)


def check_outside_stores(path: Path) -> None:
    """`StoreError` when the output folder ``path`` is a store or lies inside one (a store's folder holds its groups
    alone, and rebuilding a group removes its folder)."""
    holder = enclosing_store(path)
    if holder is not None:
        where = "is the store" if holder == Path(path).absolute() else f"lies inside the store {holder}"
        raise StoreError(f"{path}: {where}; write outputs outside stores (a store's folder holds its groups alone)")


def use_storage_options(options: Mapping[str, Any], protocol: str = "s3") -> None:
    """Keyword arguments for the file system of ``protocol:// `` stores (s3fs: endpoint_url, key, secret, anon, ...),
    for this process and the processes it starts (Dask's local workers, DataLoader workers: through ``FSSPEC_S3``)."""
    merged = {**fsspec.config.conf.get(protocol, {}), **options}
    fsspec.config.conf[protocol] = merged
    os.environ[f"FSSPEC_{protocol.upper()}"] = json.dumps(merged)


@names_damaged_metadata
def open_group(url: str, group: str) -> zarr.Group:
    """Open one group of a store for reading; `StoreError` naming the store when it is not there, when the store's
    summary metadata list a group that is gone, or when it is not the group deeplo writes (`check_group`)."""
    root = open_store(url)
    if group not in root:
        raise StoreError(f"{url}: no group {group!r} (has {sorted(root.group_keys())})")
    if not sync(root.store.exists(f"{root.path + '/' if root.path else ''}{group}/zarr.json")):
        raise StoreError(
            f"{url}/{group}: the store's summary metadata list this group, but its zarr.json is gone "
            f"(pipe verify lists what else differs); {DAMAGED}"
        )
    return check_group(url, group, root[group])


@names_damaged_metadata
def stage_group(url: str, group: str) -> zarr.Group:
    """A group as a running stage reads it (no consolidated metadata), checked (`check_group`)."""
    root = open_store(url, consolidated=False)
    if group not in root:
        raise StoreError(f"{url}: no group {group!r} (has {sorted(root.group_keys())})")
    return check_group(url, group, root[group])


def partial_group(node: zarr.Group) -> bool:
    """Whether a group lacks the arrays or the attributes deeplo writes (last) when it creates one: a creation cut
    short."""
    return not all(key in node.attrs for key in MARKER_KEYS) or not all(name in node for name in GROUP_ARRAYS)


def check_group(url: str, group: str, node: zarr.Group) -> zarr.Group:
    """The group when its arrays have the shapes and chunks deeplo writes, read from their metadata before anything is
    allocated; else `StoreError` naming the array and what is wrong (a damaged or foreign ``zarr.json``)."""
    where = f"{url}/{group}"
    if partial_group(node):
        raise StoreError(
            f"{where}: a group left partly created (arrays or attributes missing); "
            "rerun the stage that builds it to finish it"
        )
    try:
        projection, block = node.attrs["projection"], int(node.attrs["frames_per_block"])
        height, width = int(projection["height"]), int(projection["width"])
    except (KeyError, TypeError, ValueError):
        raise StoreError(
            f"{where}: attributes projection and frames_per_block are not what deeplo writes; {DAMAGED}"
        ) from None
    n = node["done"].shape[0] if node["done"].ndim == 1 else -1
    if not 0 <= n <= MAX_FRAMES or not 1 <= block <= MAX_FRAMES or not 0 < height * width <= MAX_PIXELS:
        raise StoreError(
            f"{where}: metadata claim {n} frames of {height} x {width} pixels in blocks of {block}, "
            f"beyond what deeplo writes (at most {MAX_FRAMES} frames of {MAX_PIXELS} pixels); {DAMAGED}"
        )
    image, first = (3, height, width), max(n, block, 1)  # no chunk or shard spans more than a group's frames
    wanted = {
        **{name: (n, *image) for name in MAP_ARRAYS},
        "pose": (n, 4, 4),
        "timestamp": (n,),
        "source_index": (n,),
        "occupied": (n,),
        "done": (n,),
    }
    for name, shape in wanted.items():
        if name not in node:
            continue  # groups built before ``occupied``
        array = node[name]
        chunked = (
            len(array.chunks) == len(shape)
            and array.chunks[1:] == shape[1:]
            and 1 <= array.chunks[0] <= first
            and (name not in MAP_ARRAYS or array.chunks[0] == 1)
        )
        sharded = array.shards is None or (array.shards[1:] == shape[1:] and 1 <= array.shards[0] <= first)
        if array.shape != shape or not chunked or not sharded:
            raise StoreError(
                f"{where}/{name}: shape {array.shape} in chunks {array.chunks} is not what deeplo writes "
                f"(shape {shape}); {DAMAGED}"
            )
    return node


def stored_bytes(url: str, group: str) -> int:
    """Bytes the group's map arrays occupy in the store. A local store's are its files' sizes: zarr lists and sizes
    one chunk at a time (0.3 ms a frame, serial after an ingest's parallel blocks)."""
    target = open_store(url, consolidated=False)[group]
    total = 0
    for name in MAP_ARRAYS:
        array = target[name]
        store = array.store_path.store
        local = isinstance(store, zarr.storage.LocalStore)
        total += _folder_bytes(f"{store.root}/{array.store_path.path}") if local else array.nbytes_stored()
    return total


def _folder_bytes(folder: str) -> int:
    with os.scandir(folder) as entries:
        return sum(
            _folder_bytes(entry.path) if entry.is_dir(follow_symlinks=False) else entry.stat().st_size
            for entry in entries
        )
