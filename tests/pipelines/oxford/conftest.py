"""`pipe build-oxford-submaps`'s data: the generated traversal's folder (`generated` is in tests/conftest.py), a
catalog of 20 m submaps in blocks of 8, and the store one Dask worker builds from it."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.robotcar import build, make_catalog


@pytest.fixture(scope="package")
def root(generated) -> Path:
    return generated.path.parent


@pytest.fixture(scope="package")
def catalog(tmp_path_factory) -> Path:
    return make_catalog(tmp_path_factory.mktemp("catalog"))


@pytest.fixture(scope="package")
def one_worker(root, catalog, tmp_path_factory) -> tuple[Path, str]:
    store = tmp_path_factory.mktemp("store") / "oxford.zarr"
    result = build(catalog, root, store, "--dask-workers", "1")
    assert result.exit_code == 0, result.output
    return store, result.output
