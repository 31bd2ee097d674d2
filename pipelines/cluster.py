"""The Dask client of a stage: an existing scheduler's, or a local cluster tuned for block tasks."""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING

import click

from pipelines.aliases import old_spelling

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


def dask_options(function):
    """The ``--dask-workers`` (old spelling ``--workers``) and ``--scheduler`` options of a Dask stage."""
    function = click.option(
        "--scheduler",
        envvar=SCHEDULER_ENV,
        help=f"Address of an existing Dask scheduler (tcp://host:8786; also ${SCHEDULER_ENV}). Default: a local cluster.",
    )(function)
    function = click.option(
        "--dask-workers", "workers", type=click.IntRange(min=1), default=lambda: os.cpu_count() or 1,
        show_default="one per CPU core", help="Dask worker processes of the local cluster (one thread each).",
    )(function)
    return old_spelling("--workers", "--dask-workers")(function)


DASHBOARD = ":8787"  # Dask's own default; a busy port gets another one (Dask says which)

LOCAL_CLUSTER_CONFIG = {  # what the local cluster's workers run with; each cost a block task's CPU, measured
    # Dask's nannies set glibc's trim threshold to 64 kB, so every freed buffer went back to the system and each
    # scan's arrays were page-faulted in afresh: ~2000 page faults and a third of the task's CPU a scan
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    # the statistical profiler (the dashboard's profile page) samples every thread's stack every 10 ms
    "distributed.worker.profile.enabled": False,
    # periodic checks: an idle 2-worker cluster took 77 ms CPU a second, 15 ms with these. The event-loop health
    # check (a loop blocked over 3 s is still reported), the nannies' memory check of their worker (a block task's
    # memory is bounded), the system monitor (the dashboard's CPU and memory plots)
    "distributed.admin.tick.interval": "1s",  # Dask: 20 ms
    "distributed.worker.memory.monitor-interval": "1s",  # Dask: 100 ms
    "distributed.admin.system-monitor.interval": "2s",  # Dask: 500 ms
}


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client of the given scheduler, or of a local cluster of ``workers`` single-threaded processes
    (`LOCAL_CLUSTER_CONFIG`) serving the Dask dashboard (when bokeh is installed); prints the dashboard's address
    either way."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler) as client:
            _say_dashboard(client)
            yield client
        return
    bokeh = importlib.util.find_spec("bokeh") is not None  # the dashboard's pages need it; Dask runs without
    # worker logs off: a failed task reaches the client as one line (`deeplo.ingest.blocks`), not as a task dump
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), _workers_ignore_ctrl_c():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=DASHBOARD,
                               silence_logs=logging.CRITICAL)
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), cluster, Client(cluster) as client:
        _say_dashboard(client, bokeh)
        yield client


@contextlib.contextmanager
def _workers_ignore_ctrl_c() -> Iterator[None]:
    """SIGINT ignored while worker processes are started: they inherit it, so Ctrl-C reaches this process alone, which
    then stops them (each worker printed its own KeyboardInterrupt traceback)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def environment_kept() -> Iterator[None]:
    """This process's environment as it was, afterwards: Dask's nannies set ``OMP_NUM_THREADS=1`` (and more) in
    it to spawn their workers, and a torch imported later in the same process (`pipe demo`) then ran on one thread."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def _say_dashboard(client: Client, bokeh: bool = True) -> None:
    """Print the address of the client's dashboard, or why there is none."""
    if not bokeh:
        click.echo("dask: no dashboard: bokeh is not installed (pip install 'bokeh>=3.1')")
    elif "dashboard" not in client.scheduler_info().get("services", {}):
        click.echo("dask: the scheduler serves no dashboard")
    else:
        click.echo(f"dask: dashboard at {client.dashboard_link}")
