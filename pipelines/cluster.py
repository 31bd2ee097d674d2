"""The Dask client of a stage: an existing scheduler's, or a local cluster tuned for block tasks."""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import logging
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING

import click

from deeplo.runtime.faults import stop_point
from deeplo.runtime.threads import allowed_cores

if TYPE_CHECKING:
    from distributed import Client

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


def dask_options(function):
    """The ``--dask-workers`` (old spelling ``--workers``) and ``--scheduler`` options of a Dask stage."""
    function = click.option(
        "--scheduler",
        envvar=SCHEDULER_ENV,
        help=f"Address of an existing Dask scheduler (tcp://host:8786; also ${SCHEDULER_ENV}). Default: a local "
        "cluster.",
    )(function)
    function = click.option(
        "--dask-workers",
        "workers",
        type=click.IntRange(min=1),
        default=allowed_cores,
        show_default="one per core this process may use",
        help="Dask worker processes of the local cluster (one thread each).",
    )(function)
    return function


DASHBOARD_PORT = 8787  # Dask's own default; when it is busy, any free port (printed), without Dask's port warnings
ANY_PORT = ":0"  # without bokeh, the scheduler's HTTP routes there: no dashboard, no port warnings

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
    "distributed.worker.preload": ["pipelines.cluster"],  # `dask_setup`: workers ignore Ctrl-C
}


SCHEDULER_TIMEOUT = 10.0  # seconds to reach a --scheduler before the stage gives up, naming it


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None) -> Iterator[Client]:
    """A client of the given scheduler, or of a local cluster of ``workers`` single-threaded processes
    (`LOCAL_CLUSTER_CONFIG`) serving the Dask dashboard (when bokeh is installed; without, on no fixed port); prints
    the dashboard's address either way. Ctrl-C while the local cluster starts is honoured once it is up."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        with _scheduler_client(scheduler) as client:
            _say_dashboard(client)
            yield client
        return
    bokeh = importlib.util.find_spec("bokeh") is not None  # the dashboard's pages need it; Dask runs without
    # worker logs off: a failed task reaches the client as one line (`pipelines.ingest`), not as a task dump
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), _ctrl_c_deferred() as interrupted:
        stop_point("cluster")
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=_dashboard_address() if bokeh else ANY_PORT,
            silence_logs=logging.CRITICAL,
        )
    if interrupted:
        cluster.close()
        raise KeyboardInterrupt
    with environment_kept(), dask.config.set(LOCAL_CLUSTER_CONFIG), cluster, Client(cluster) as client:
        _say_dashboard(client, bokeh)
        yield client


def _scheduler_client(address: str) -> Client:
    """A client of the scheduler at ``address``; one that does not answer in `SCHEDULER_TIMEOUT` s is one line naming
    it."""
    from distributed import Client

    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise click.ClickException(
            f"--scheduler {address}: no Dask scheduler answers there within {SCHEDULER_TIMEOUT:g} s ({reason[:120]})"
        ) from None


@contextlib.contextmanager
def _ctrl_c_deferred() -> Iterator[list[bool]]:
    """Ctrl-C recorded, not raised, while the local cluster starts (the yielded list is then not empty): raised inside,
    it was swallowed by the start-up's threads, or left workers half started."""
    import signal
    import threading

    interrupted: list[bool] = []
    if threading.current_thread() is not threading.main_thread():
        yield interrupted
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: interrupted.append(True))
    try:
        yield interrupted
    finally:
        signal.signal(signal.SIGINT, previous)


def dask_setup(worker: object) -> None:
    """Dask's preload hook, run in each local worker process as it starts (`LOCAL_CLUSTER_CONFIG`): Ctrl-C ignored, so
    that it reaches the command alone, which stops the workers (each printed its own KeyboardInterrupt traceback)."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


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


def _dashboard_address() -> str:
    """``:8787`` when that port is free here, else ``:0`` (any free one)."""
    import socket

    with socket.socket() as probe:
        try:
            probe.bind(("", DASHBOARD_PORT))
        except OSError:
            return ANY_PORT
    return f":{DASHBOARD_PORT}"


@functools.cache
def _say_no_bokeh() -> None:
    """Say once a process that there is no dashboard, and why."""
    click.echo("dask: no dashboard: bokeh is not installed (pip install 'bokeh>=3.1')")


def _say_dashboard(client: Client, bokeh: bool = True) -> None:
    """Print the address of the client's dashboard, or (once) why there is none."""
    if not bokeh:
        _say_no_bokeh()
    elif "dashboard" not in client.scheduler_info().get("services", {}):
        click.echo("dask: the scheduler serves no dashboard")
    else:
        click.echo(f"dask: dashboard at {client.dashboard_link}")
