"""What the `pipe ingest-kitti` tests share: a catalog with store changes, the stage in-process, the group
it wrote, a copy of a dataset to damage."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from deeplo.io.store import open_group
from pipelines.cli import main
from tests.helpers import changed_catalog


def make_catalog(tmp_path: Path, **store_changes) -> Path:
    return changed_catalog(lambda data: data["kitti"]["store"].update(store_changes), tmp_path, "catalog.yaml")


def ingest(catalog: Path, root: Path, store: Path | str, *extra: str, sequences: str = "00"):
    args = [
        "--catalog",
        str(catalog),
        "ingest-kitti",
        "--root",
        str(root),
        "--sequences",
        sequences,
        "--out",
        str(store),
        *extra,
    ]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def read_group(store: Path, group: str = "00") -> dict[str, np.ndarray]:
    target = open_group(str(store), group)
    return {name: target[name][:] for name in ("vertex", "normal", "pose", "timestamp", "source_index", "done")}


def copy_dataset(root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "dataset"
    shutil.copytree(root, copy)
    return copy
