"""What the RobotCar tests share: the generated traversal's name, the catalog and `pipe build-oxford-submaps` of
its stage tests, the group it writes and the plan it follows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

import deeplo
from deeplo.io.catalog import load_catalog
from deeplo.io.ingest.oxford import plan_traversal
from deeplo.io.store import open_group
from deeplo.io.submaps import SubmapParams
from pipelines.cli import main
from tests.helpers import changed_catalog

SHIPPED_EXTRINSICS = Path(deeplo.__file__).parent / "resources" / "robotcar_extrinsics"


NAME = "2014-05-14-13-50-20"


ARRAYS = ("vertex", "normal", "pose", "timestamp", "source_index", "done")


def make_catalog(folder: Path, seed: int = 0) -> Path:
    """The repository catalog with 20 m submaps and 8-submap blocks, so that the stage runs are short."""

    def shorten(data: dict) -> None:
        data["oxford"]["submaps"].update(half_length=10, seed=seed)
        data["oxford"]["store"]["frames_per_block"] = 8

    return changed_catalog(shorten, folder, f"catalog-{seed}.yaml")


def build(catalog: Path, root: Path, store: Path, *extra: str):
    args = [
        "--catalog",
        str(catalog),
        "build-oxford-submaps",
        "--root",
        str(root),
        "--sequences",
        NAME,
        "--out",
        str(store),
        *extra,
    ]
    return CliRunner().invoke(main, args, catch_exceptions=False)


def read_group(store: Path) -> dict[str, np.ndarray]:
    target = open_group(str(store), NAME)
    return {name: target[name][:] for name in ARRAYS}


def planned(root: Path, catalog: Path, **changes):
    section = load_catalog(catalog)["oxford"]
    params = SubmapParams(**{**section["submaps"], **changes})
    return plan_traversal(root, NAME, "lms_front", None, params, section["ins"])
