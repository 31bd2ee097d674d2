"""`pipelines.cluster`: the local Dask cluster's dashboard and its workers' settings."""

from __future__ import annotations

import importlib.util
import os
import urllib.request

import pytest

from pipelines import cluster
from pipelines.cluster import dask_client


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
