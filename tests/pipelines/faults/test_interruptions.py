"""Interruptions are one line: Ctrl-C of an ingest (the rerun finishes it), SIGTERM of training, Ctrl-C
while the cluster starts."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess

from tests.helpers import tree_digest
from tests.helpers.faults import cli_process, ingest


def interrupted(*args, stop: str, **options) -> subprocess.CompletedProcess:
    """A `pipe` command in a process group of its own, signalled (as a terminal's Ctrl-C) at a deterministic point.

    It starts with Ctrl-C's default disposition, as from a terminal, whatever this test process inherited or set."""
    return cli_process(
        *args,
        env={"DEEPLO_STOP_AFTER": stop},
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        **options,
    )


def test_ctrl_c_ends_an_ingest_with_one_line_and_the_rerun_finishes_it(
    kitti_root, catalog, scheduler, done_store, tmp_path
):
    store = tmp_path / "cut.zarr"
    result = interrupted(
        "--catalog",
        catalog,
        "ingest-kitti",
        "--root",
        kitti_root,
        "--sequences",
        "00",
        "--out",
        store,
        "--dask-workers",
        1,
        stop="blocks:1",
    )
    assert result.returncode == 130, result.stderr
    assert "Traceback" not in result.stderr and "KeyboardInterrupt" not in result.stderr, result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert line.startswith("ingest-kitti: interrupted (Ctrl-C); ") and line.endswith(
        " of 12 frames are written and kept (marked done); rerun the same command to resume"
    ), line
    assert not (store / "00.lock").exists()
    rerun = ingest(catalog, kitti_root, store, scheduler)
    assert rerun.exit_code == 0, rerun.output
    assert tree_digest(store) == tree_digest(done_store)


def test_sigterm_ends_training_with_one_line_naming_the_checkpoint(done_store, tmp_path):
    out = tmp_path / "run"
    result = interrupted(
        "train",
        "--data",
        f"{done_store}:00",
        "--out",
        out,
        "--loader-workers",
        0,
        "--device",
        "cpu",
        "--width",
        8,
        "--batch-size",
        4,
        stop="steps:4:TERM",
    )  # 3 steps an epoch: last.pt at step 3
    assert result.returncode == 143, result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"train: terminated (SIGTERM); {out / 'last.pt'} (step 3) is kept; `pipe train --out {out} --resume` continues "
        "from it"
    )
    assert not (out / "train.lock").exists() and not list(out.glob("*.partial"))


def test_ctrl_c_while_the_cluster_starts_is_honoured_once_it_is_up(catalog, kitti_root, tmp_path):
    busy = socket.socket()  # Dask's dashboard port taken, as by another cluster: no dashboard, so no port warnings
    with contextlib.suppress(OSError):
        busy.bind(("", 8787))
        busy.listen()
    with busy:
        result = cli_process(
            "--catalog",
            catalog,
            "ingest-kitti",
            "--root",
            kitti_root,
            "--sequences",
            "00",
            "--out",
            tmp_path / "s.zarr",
            "--dask-workers",
            1,
            env={"DEEPLO_STOP_AFTER": "cluster:1"},
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
    assert result.returncode == 130, result.stderr
    assert "Traceback" not in result.stderr and "Port 8787" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        "ingest-kitti: interrupted (Ctrl-C); 0 of 12 frames are written and kept (marked done); rerun the same command "
        "to resume"
    )
