"""One writer at a time: a lock file (pid, host, start time) beside what is being written.

A second writer is refused with `Locked`, one line naming the holder. A lock whose process is gone
(same host, no such pid, or a process that started after the lock was taken: a reused pid) is taken over,
and ``notice`` says so. Local paths only: an object store
(``s3://`` and other fsspec URLs) has no exclusive create that fsspec offers everywhere, so no lock
is taken there (``locked`` yields at once; see docs/robustness.md for what still holds).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path


class Locked(RuntimeError):
    """Another live process holds the lock."""


def _alive(pid: int, since: float) -> bool:
    """Whether process ``pid`` runs and may be the one that took a lock at ``since`` (a process started later only
    reuses its pid; Linux says when a process started, elsewhere any live pid counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        pass
    started = _process_start(pid)
    return started is None or started <= since + 1.0


def _process_start(pid: int) -> float | None:
    """When process ``pid`` started (seconds since the epoch), from /proc; None where there is no /proc."""
    try:
        ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])  # field 22: starttime
        boot = next(
            float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines() if line.startswith("btime")
        )
    except (OSError, ValueError, IndexError, StopIteration):
        return None
    return boot + ticks / os.sysconf("SC_CLK_TCK")


def _holder(path: Path) -> dict | None:
    """The lock's record, or None when it is unreadable (a writer killed while creating it)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and isinstance(record.get("pid"), int) else None


def describe(record: dict) -> str:
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(record.get("started", 0)))
    return f"pid {record['pid']} on {record.get('host', '?')}, since {started}"


def acquire(path: Path, what: str, notice: Callable[[str], None] = print) -> None:
    """Create the lock file ``path`` for ``what`` (e.g. ``store.zarr/00``); `Locked` when a live process holds it."""
    mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()})
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):  # a stale lock removed by another writer meanwhile: try again
        try:
            descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            record = _holder(path)
            if record is not None and record["pid"] == os.getpid() and record.get("host") == socket.gethostname():
                raise Locked(f"{what}: already locked by this process ({path})") from None
            if record is not None and (
                record.get("host") != socket.gethostname() or _alive(record["pid"], float(record.get("started", 0)))
            ):
                raise Locked(
                    f"{what}: another writer holds it ({describe(record)}; lock {path}); "
                    "wait for it to finish, or remove the lock if that process is gone"
                ) from None
            if record is None and time.time() - _mtime(path) < 10:  # being written this instant
                time.sleep(0.2)
                continue
            held = describe(record) if record is not None else "an unreadable lock"
            notice(f"{what}: taking over the lock of a writer that is gone ({held}; lock {path})")
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            continue
        with os.fdopen(descriptor, "w") as file:
            file.write(mine)
        return
    raise Locked(f"{what}: cannot take the lock {path}; another writer keeps taking it")


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except FileNotFoundError:
        return 0.0


def release(path: Path) -> None:
    """Remove the lock file if this process holds it."""
    record = _holder(path)
    if record is not None and record["pid"] == os.getpid():
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def is_local(url: str) -> bool:
    """Whether a store URL is a local path (where locks are taken)."""
    return "://" not in url.removeprefix("file://")


@contextlib.contextmanager
def locked(paths: list[Path], what: list[str], notice: Callable[[str], None] = print) -> Iterator[None]:
    """Hold the locks ``paths`` (for ``what``, in order) inside; those already taken are released on a refusal."""
    taken: list[Path] = []
    try:
        for path, name in zip(paths, what, strict=True):
            acquire(path, name, notice)
            taken.append(path)
        yield
    finally:
        for path in reversed(taken):
            release(path)


@contextlib.contextmanager
def group_locks(url: str, groups: list[str], notice: Callable[[str], None] = print) -> Iterator[None]:
    """Hold ``STORE/<group>.lock`` of each group of a local store being written; object stores take no lock
    (docs/robustness.md)."""
    if not is_local(url):
        yield
        return
    folder = Path(url.removeprefix("file://"))
    with locked([folder / f"{group}.lock" for group in groups], [f"{url}/{group}" for group in groups], notice):
        yield
