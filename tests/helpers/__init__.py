"""What the tests share: the checkout's paths, the test data, catalogs with a change, digests of folders.

The real KITTI scans are too large to ship: their folder is ``$DEEPLO_TEST_DATA`` (default ``../shared/data``
beside the checkout; ``$DEEPLO_SHARED_DATA`` is read too), and the tests that need them skip when it is absent.
The published reference outputs ship in ``tests/data`` (see each one's PROVENANCE.md).
"""

from __future__ import annotations

import hashlib
import os
import socket
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]  # the checkout
TEST_DATA_ENV = "DEEPLO_TEST_DATA"
SHARED_DATA = Path(
    os.environ.get(TEST_DATA_ENV) or os.environ.get("DEEPLO_SHARED_DATA") or REPO.parent / "shared" / "data"
)
REFERENCE_DATA = REPO / "tests" / "data"
REAL_KITTI = "kitti-odometry-seq00-frames000000-000005"
REPO_CATALOG = REPO / "data_catalog.yaml"


def shared_dataset(name: str) -> Path:
    """The folder ``$DEEPLO_TEST_DATA/<name>``, or skip the test with the reason."""
    folder = SHARED_DATA / name
    if not folder.is_dir():
        pytest.skip(f"test data {folder} is not present (set {TEST_DATA_ENV} to the folder that holds {name})")
    return folder


def reference_data(name: str) -> Path:
    """The published reference outputs ``tests/data/<name>`` (shipped with the tests; see its PROVENANCE.md)."""
    folder = REFERENCE_DATA / name
    assert folder.is_dir(), f"{folder} is missing from the checkout"
    return folder


def changed_catalog(change, folder: Path, name: str = "bad.yaml") -> Path:
    """A copy of the repository's catalog with ``change(data)`` applied, written to ``folder/name``."""
    data = yaml.safe_load(REPO_CATALOG.read_text())
    change(data)
    path = folder / name
    path.write_text(yaml.safe_dump(data))
    return path


def tree_digest(folder: Path) -> dict[str, str]:
    """The SHA-1 of every file under ``folder``, by its path there."""
    return {
        str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
