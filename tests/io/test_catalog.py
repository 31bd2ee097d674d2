"""The catalog (`deeplo.io.catalog`): its sections are validated on load."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from deeplo.io.catalog import CatalogError, load_catalog
from pipelines.cli import main
from tests.helpers import REPO_CATALOG, changed_catalog
from tests.helpers.robotcar import NAME


def test_catalog_splits_are_disjoint(tmp_path):
    shipped = load_catalog(REPO_CATALOG)
    for dataset in ("kitti", "oxford"):
        assert set(shipped[dataset]["splits"]) == {"train", "test"}
        assert not set(shipped[dataset]["splits"]["train"]) & set(shipped[dataset]["splits"]["test"])
    overlapping = changed_catalog(lambda d: d["kitti"]["splits"].update(train=["00", "09"]), tmp_path)
    with pytest.raises(CatalogError, match=r"kitti.splits.train and .test share \['09'\]"):
        load_catalog(overlapping)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["oxford"].update(extrinsics=3), "oxford.extrinsics must be str or null"),
        (lambda d: d["oxford"].pop("traversals"), "missing key 'oxford.traversals'"),
        (lambda d: d["oxford"]["submaps"].update(spacing_min=2.5), "invalid submap parameters"),
        (
            lambda d: d["oxford"]["ins"].update(good_statuses="INS_SOLUTION_GOOD"),
            "oxford.ins.good_statuses must be a list",
        ),
        (
            lambda d: d["oxford"]["splits"].update(test=["2020-01-01-00-00-00"]),
            "unknown entries ['2020-01-01-00-00-00']",
        ),
        (lambda d: d["oxford"]["types"].update({"2020-01-01-00-00-00": "Long"}), "oxford.types names unknown entries"),
        (lambda d: d["oxford"]["types"].update({NAME: 3}), f"oxford.types.{NAME} must be str"),
        (lambda d: d["oxford"].pop("types"), "missing key 'oxford.types'"),
    ],
)
def test_oxford_catalog_section_is_validated(change, message, tmp_path):
    path = changed_catalog(change, tmp_path)
    with pytest.raises(CatalogError, match="bad.yaml") as error:
        load_catalog(path)
    assert message in str(error.value)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["kitti"].update(colour="red"), "unknown key 'kitti.colour'"),
        (
            lambda d: d["kitti"]["projection"].update(res_h="half"),
            "kitti.projection.res_h must be a number, got 'half'",
        ),
        (lambda d: d["kitti"]["store"].pop("url"), "missing key 'kitti.store.url'"),
        (lambda d: d["kitti"]["projection"].update(width=700), "disagree with the field of view"),
        (lambda d: d["kitti"]["splits"].update(test=["42"]), "unknown entries ['42']"),
    ],
)
def test_catalog_is_validated_on_load(change, message, tmp_path):
    path = changed_catalog(change, tmp_path)
    with pytest.raises(CatalogError, match="bad.yaml") as error:
        load_catalog(path)
    assert message in str(error.value)
    result = CliRunner().invoke(main, ["--catalog", str(path), "ingest-kitti"])
    assert result.exit_code != 0 and message in result.output
