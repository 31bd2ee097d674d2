"""`pipelines.options`: one spelling for "which sequences" (`--data STORE --sequences 09,10`) in every command;
`pipelines.cluster`."""

from __future__ import annotations

import importlib.util
import os
import urllib.request

import click
import pytest
import zarr

from pipelines import cluster
from pipelines.cli import main
from pipelines.cluster import dask_client
from pipelines.options import data_groups, split_data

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


def test_the_local_cluster_serves_its_dashboard_and_says_where(capsys):
    pytest.importorskip("bokeh", reason="bokeh (the dashboard's requirement) is not installed")
    with dask_client(1, None) as client:
        line = capsys.readouterr().out.strip()
        assert line == f"dask: dashboard at {client.dashboard_link}", line
        with urllib.request.urlopen(client.dashboard_link, timeout=10) as page:
            assert page.status == 200


def test_a_busy_dashboard_port_gets_another_without_warnings(capsys, recwarn):
    pytest.importorskip("bokeh", reason="bokeh (the dashboard's requirement) is not installed")
    import socket

    with socket.socket() as busy:
        busy.bind(("", cluster.DASHBOARD_PORT))
        busy.listen()
        with dask_client(1, None) as client:
            assert f":{cluster.DASHBOARD_PORT}/" not in client.dashboard_link
            assert capsys.readouterr().out.strip() == f"dask: dashboard at {client.dashboard_link}"
    assert not [w for w in recwarn if "already in use" in str(w.message)]


def test_without_bokeh_the_cluster_runs_and_says_there_is_no_dashboard(capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bokeh" else real(name, *a))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cluster._say_no_bokeh.cache_clear()
    for _ in range(2):  # said once a process (the demo starts two clusters)
        with dask_client(1, None) as client:
            assert client.submit(sum, [1, 2]).result() == 3
    assert capsys.readouterr().out == "dask: no dashboard: bokeh is not installed (pip install 'bokeh>=3.1')\n"
    assert (
        "OMP_NUM_THREADS" not in os.environ
    )  # the nannies' setting for their workers: a later torch would run on one thread


def test_local_workers_keep_freed_memory_and_run_no_profiler(monkeypatch):
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)

    def worker_settings() -> tuple[str | None, bool]:
        import dask

        return os.environ.get("MALLOC_TRIM_THRESHOLD_"), dask.config.get("distributed.worker.profile.enabled")

    with dask_client(1, None) as client:
        assert list(client.run(worker_settings).values()) == [(None, False)]  # Dask's defaults: ("65536", True)
