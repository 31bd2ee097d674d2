"""Outputs written whole or not at all: written under a temporary name beside the target, then renamed into place.

A rename within one folder is atomic on a local file system, so a reader finds the old file or the new one,
never half of one; an interruption leaves at most a hidden ``.<name>.partial-<pid>`` behind.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path


def _temporary(path: Path, kind: str = "partial") -> Path:
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}")


@contextlib.contextmanager
def replaced(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path`` to; renamed to ``path`` when the block ends, removed when it raises."""
    path = Path(path)
    temporary = _temporary(path)
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """``path.write_text(text)``, whole or not at all."""
    with replaced(path) as temporary:
        temporary.write_text(text)


@contextlib.contextmanager
def replaced_folder(path: str | Path) -> Iterator[Path]:
    """A fresh temporary folder to fill; it replaces the folder ``path`` when the block ends, so the files of one result
    are never mixed with those of an earlier one. Removed when the block raises (``path`` is then as it was)."""
    path = Path(path)
    temporary, old = _temporary(path), _temporary(path, "old")
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    try:
        yield temporary
        if path.exists():
            os.replace(path, old)
        os.replace(temporary, path)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
