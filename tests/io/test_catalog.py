"""The catalog (`deeplo.io.catalog`): its sections are validated on load."""

from __future__ import annotations

import pytest

from deeplo.io.catalog import CatalogError, load_catalog
from tests.helpers import REPO_CATALOG, changed_catalog


def test_catalog_splits_are_disjoint(tmp_path):
    shipped = load_catalog(REPO_CATALOG)
    for dataset in ("kitti", "oxford"):
        assert set(shipped[dataset]["splits"]) == {"train", "test"}
        assert not set(shipped[dataset]["splits"]["train"]) & set(shipped[dataset]["splits"]["test"])
    overlapping = changed_catalog(lambda d: d["kitti"]["splits"].update(train=["00", "09"]), tmp_path)
    with pytest.raises(CatalogError, match=r"kitti.splits.train and .test share \['09'\]"):
        load_catalog(overlapping)
