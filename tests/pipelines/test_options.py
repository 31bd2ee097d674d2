"""`pipelines.options`: one spelling for "which sequences" (`--data STORE --sequences 09,10`) in every command;
sequence and group lists."""

from __future__ import annotations

import click
import pytest
import zarr
from click.testing import CliRunner

from pipelines import options
from pipelines.cli import main
from pipelines.options import data_groups, parse_sequences, split_data
from tests.helpers import REPO_CATALOG

STORE_COMMANDS = ("train", "infer", "evaluate", "show", "map", "loss-landscape")


@pytest.fixture
def groups_store(tmp_path) -> str:
    root = zarr.open_group(str(tmp_path / "s.zarr"), mode="w")
    for name in ("09", "10", "2014-05-14-13-50-20"):
        root.create_group(name)
    return str(tmp_path / "s.zarr")


def test_every_store_command_spells_data_and_sequences():
    for name in STORE_COMMANDS:
        options = {opt for param in main.get_command(None, name).params for opt in param.opts}
        assert {"--data", "--sequences"} <= options, name
        assert "--group" not in options, name


def test_data_and_sequences_resolve_alike(groups_store):
    assert data_groups(groups_store, "09,10") == (groups_store, ["09", "10"])
    assert data_groups(f"{groups_store}:09-10") == (groups_store, ["09", "10"])
    assert data_groups(groups_store) == (groups_store, ["09", "10", "2014-05-14-13-50-20"])
    assert data_groups(f"{groups_store}:2014-05-14-13-50-20", single=True)[1] == ["2014-05-14-13-50-20"]
    assert split_data("s3://bucket/kitti.zarr") == ("s3://bucket/kitti.zarr", None)
    assert split_data("s3://bucket/kitti.zarr:00,01") == ("s3://bucket/kitti.zarr", "00,01")


@pytest.mark.parametrize(
    ("spec", "sequences", "single", "message"),
    [
        (":09", "10", False, "names sequences and --sequences 10 too"),
        ("", None, True, "takes one sequence, got 09, 10, 2014-05-14-13-50-20"),
        ("", "09,05-03", False, "range '05-03' runs backwards"),
        ("", "09,11", False, "no group '11' \\(has \\['09', '10', '2014-05-14-13-50-20'\\]\\)"),
    ],
)
def test_data_groups_refuses_in_one_line(groups_store, spec, sequences, single, message):
    with pytest.raises(click.ClickException, match=message):
        data_groups(groups_store + spec, sequences, single)


def test_data_groups_names_a_missing_store_and_what_is_no_store(tmp_path):
    for spec, sequences in ((tmp_path / "none.zarr", None), (tmp_path / "none.zarr", "00")):
        with pytest.raises(click.ClickException, match=f"{tmp_path / 'none.zarr'}: no zarr store there"):
            data_groups(str(spec), sequences)
    (tmp_path / "poses").mkdir()  # a KITTI poses folder: no store
    with pytest.raises(click.ClickException, match=f"{tmp_path / 'poses'}: no zarr store there"):
        data_groups(str(tmp_path / "poses"), "09")
    with pytest.raises(click.ClickException, match="no zarr store there; name the sequences"):
        data_groups(str(tmp_path / "poses"), stores_only=False)
    assert data_groups(str(tmp_path / "poses"), "09", stores_only=False) == (str(tmp_path / "poses"), ["09"])


def test_parse_groups():
    assert options.parse_groups("09,10") == ["09", "10"]
    assert options.parse_groups("00-02, 2014-05-14-13-50-20") == ["00", "01", "02", "2014-05-14-13-50-20"]


def test_sequence_lists_parse_and_bad_ones_are_refused():
    assert parse_sequences("00,02-04") == ["00", "02", "03", "04"]
    assert parse_sequences("9-11") == ["9", "10", "11"]
    result = CliRunner().invoke(main, ["--catalog", str(REPO_CATALOG), "ingest-kitti", "--sequences", "00,x3"])
    assert result.exit_code == 2 and "'x3' is not a sequence number" in result.output
