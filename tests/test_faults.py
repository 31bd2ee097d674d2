"""The fault suite: second writers, first writes cut short, half-written outputs, damaged metadata, interruptions and
full or read-only disks each end in a clear line, and a rerun finishes the job."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import click
import numpy as np
import pytest
import zarr
from click.testing import CliRunner
from distributed import LocalCluster

from deeplo.runtime import lock
from deeplo.synth.kitti import write_kitti_sequence
from pipelines.cli import main
from tests.helpers import changed_catalog

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("kitti") / "dataset"
    write_kitti_sequence(root, "00", n_frames=12, seed=11)
    return root


def small_maps(data: dict) -> None:
    """Blocks of 4 frames and 13 x 180 maps (2 deg pixels): stores and training steps that take little time."""
    data["kitti"]["store"]["frames_per_block"] = 4
    data["kitti"]["projection"].update(res_h=2.0, res_v=2.0, width=180, height=13)


@pytest.fixture(scope="module")
def catalog(tmp_path_factory) -> Path:
    return changed_catalog(small_maps, tmp_path_factory.mktemp("c"), "catalog.yaml")


@pytest.fixture(scope="module")
def scheduler():
    """One local cluster for the in-process ingests (a cluster of their own costs seconds each)."""
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def pipe(*args) -> click.testing.Result:
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def ingest(catalog: Path, root: Path, store: Path, scheduler: str, *extra):
    return pipe(
        "--catalog",
        catalog,
        "ingest-kitti",
        "--root",
        root,
        "--sequences",
        "00",
        "--out",
        store,
        "--scheduler",
        scheduler,
        *extra,
    )


def last_line(result) -> str:
    return result.output.strip().splitlines()[-1]


def tree_digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def done_store(kitti_root, catalog, scheduler, tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("store") / "kitti.zarr"
    result = ingest(catalog, kitti_root, store, scheduler)
    assert result.exit_code == 0, result.output
    return store


def gone_pid() -> int:
    """The pid of a process that has ended."""
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def write_lock(path: Path, pid: int, host: str | None = None, started: float | None = None) -> None:
    path.write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(), "started": started or time.time()}))


# --- one writer at a time ------------------------------------------------------------------------


def test_a_second_ingest_of_a_group_is_refused_naming_the_holder(kitti_root, catalog, scheduler, done_store, tmp_path):
    holder = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(done_store / "00.lock", holder.pid)
        result = ingest(catalog, kitti_root, done_store, scheduler)
    finally:
        holder.kill()
        (done_store / "00.lock").unlink()
    assert result.exit_code == 1
    assert last_line(result).startswith(
        f"Error: {done_store}/00: another writer holds it (pid {holder.pid} on {socket.gethostname()}"
    )


def test_a_lock_left_by_a_dead_process_is_taken_over_with_a_line(kitti_root, catalog, scheduler, done_store):
    pid = gone_pid()
    write_lock(done_store / "00.lock", pid)
    result = ingest(catalog, kitti_root, done_store, scheduler)
    assert result.exit_code == 0, result.output
    assert f"{done_store}/00: taking over the lock of a writer that is gone (pid {pid} on" in result.output
    assert not (done_store / "00.lock").exists()


def test_a_lock_of_another_host_is_never_taken_over_and_a_reused_pid_is_no_holder(tmp_path):
    path = tmp_path / "x.lock"
    write_lock(path, gone_pid(), host="elsewhere")
    with pytest.raises(lock.Locked, match="pid .* on elsewhere"):
        lock.acquire(path, "x")
    if not Path("/proc/self/stat").is_file():
        pytest.skip("no /proc: a process's start time is unknown here")
    live = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(path, live.pid, started=time.time() - 3600)  # taken an hour before this process started
        notices = []
        lock.acquire(path, "x", notices.append)
    finally:
        live.kill()
    assert len(notices) == 1 and notices[0].startswith(
        f"x: taking over the lock of a writer that is gone (pid {live.pid} on "
    )
    assert json.loads(path.read_text())["pid"] == os.getpid()
    lock.release(path)
    assert not path.exists()


# --- every first write resumable or discarded ----------------------------------------------------


def cut_group(store: Path, done_store: Path, keep: str) -> None:
    """``store`` as an interrupted first ingest leaves it: ``zarr.json`` only, or attributes without ``done``."""
    root = zarr.open_group(str(store), mode="a")
    group = root.create_group("00")
    if keep == "attributes without done":  # what deeplo before attributes-last left when killed there
        group.attrs.update(dict(zarr.open_group(str(done_store), mode="r")["00"].attrs))


@pytest.mark.parametrize("keep", ["zarr.json only", "attributes without done"])
def test_a_group_whose_creation_was_cut_short_is_created_afresh(
    kitti_root, catalog, scheduler, done_store, tmp_path, keep
):
    store = tmp_path / "cut.zarr"
    cut_group(store, done_store, keep)
    result = ingest(catalog, kitti_root, store, scheduler)
    assert result.exit_code == 0, result.output
    assert "a group left partly created by an interrupted run" in result.output
    assert tree_digest(store) == tree_digest(done_store)


def train(*args):
    return pipe("train", "--loader-workers", 0, "--device", "cpu", "--width", 8, "--batch-size", 4, *args)


def test_a_new_run_in_a_run_folder_needs_overwrite_and_resume_checks_the_checkpoint(done_store, tmp_path):
    out = tmp_path / "run"
    first = train("--data", f"{done_store}:00", "--mode", "sup", "--out", out, "--max-steps", 2)
    assert first.exit_code == 0, first.output
    again = train("--data", f"{done_store}:00", "--mode", "uns", "--lr", 3e-4, "--out", out)
    assert again.exit_code == 1
    assert last_line(again) == (
        f"Error: {out}: holds a run (config.json, last.pt, metrics.jsonl); --resume continues it, "
        "--overwrite replaces it"
    )
    # a new run's config.json beside an old run's last.pt (a new run cut short before its first save, by older deeplo)
    config = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**config, "mode": "uns", "lr": 3e-4}))
    resumed = train("--out", out, "--resume")
    assert resumed.exit_code == 1
    assert last_line(resumed) == (
        f"Error: {out / 'last.pt'} is not of the run {out / 'config.json'} records: lr 0.0003 "
        f"(checkpoint {config['lr']!r}), mode 'uns' (checkpoint 'sup'); start a new run "
        "(--overwrite) instead"
    )
    replaced = train("--data", f"{done_store}:00", "--mode", "uns", "--out", out, "--max-steps", 1, "--overwrite")
    assert replaced.exit_code == 0, replaced.output
    assert json.loads((out / "config.json").read_text())["mode"] == "uns"


def test_a_second_trainer_in_a_run_folder_is_refused(done_store, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "60"])
    try:
        write_lock(out / "train.lock", holder.pid)
        result = train("--data", f"{done_store}:00", "--out", out, "--max-steps", 1)
    finally:
        holder.kill()
    assert result.exit_code == 1 and f"Error: {out}: another writer holds it (pid {holder.pid}" in last_line(result)
    assert sorted(p.name for p in out.iterdir()) == ["train.lock"]


def test_training_on_a_partly_ingested_store_is_refused(done_store, tmp_path):
    store = tmp_path / "partial.zarr"
    subprocess.run(["cp", "-r", str(done_store), str(store)], check=True)
    zarr.open_group(str(store), mode="r+", use_consolidated=False)["00"]["done"][4:] = False
    zarr.consolidate_metadata(str(store))
    result = train("--data", f"{store}:00", "--out", tmp_path / "run", "--max-steps", 1)
    assert result.exit_code == 1
    assert last_line(result) == (
        f"Error: {store}/00: 4 of 12 frames done (its ingest did not finish); rerun the ingest "
        "to finish the store before training on it"
    )


# --- atomic outputs ------------------------------------------------------------------------------


def test_a_trajectory_and_its_frame_list_are_replaced_together_or_not_at_all(tmp_path, monkeypatch):
    from deeplo.evaluate import read_kitti_poses, trajectory_io

    path = tmp_path / "00.txt"
    poses = np.tile(np.eye(4), (5, 1, 1))
    trajectory_io.write_kitti_poses(path, poses, np.arange(0, 10, 2))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = np.savetxt

    def disk_full_on_the_frame_list(name, *args, **kwargs):
        if ".frames.txt" in str(name):
            raise OSError(28, "No space left on device", str(name))
        real(name, *args, **kwargs)

    monkeypatch.setattr(trajectory_io.np, "savetxt", disk_full_on_the_frame_list)
    with pytest.raises(OSError, match="No space left"):
        trajectory_io.write_kitti_poses(path, np.tile(np.eye(4), (7, 1, 1)), np.arange(7))
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temporary left, the old pair intact
    monkeypatch.undo()
    trajectory_io.write_kitti_poses(path, poses)  # frames 0..N-1: the sidecar goes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["00.txt"] and read_kitti_poses(path)[1].tolist() == list(
        range(5)
    )


def evaluate(tmp_path: Path, prediction: np.ndarray, frames: np.ndarray | None = None):
    from deeplo.evaluate import write_kitti_poses
    from deeplo.geometry.se3 import pose_from_euler

    steps = np.column_stack([np.arange(150.0), np.zeros(150), np.zeros(150)])
    write_kitti_poses(tmp_path / "gt" / "00.txt", pose_from_euler(steps, np.zeros((150, 3)))) if (
        tmp_path / "gt"
    ).mkdir(exist_ok=True) is None else None
    (tmp_path / "pred").mkdir(exist_ok=True)
    write_kitti_poses(tmp_path / "pred" / "00.txt", prediction, frames)
    return pipe(
        "evaluate",
        "--pred",
        tmp_path / "pred",
        "--data",
        tmp_path / "gt",
        "--sequences",
        "00",
        "--out",
        tmp_path / "e",
        "--allow-partial",
    )


def test_an_evaluation_folder_is_replaced_whole_and_kept_when_one_fails(tmp_path):
    from deeplo.evaluate import read_kitti_poses

    first = evaluate(tmp_path, np.tile(np.eye(4), (150, 1, 1)))
    assert first.exit_code == 0, first.output
    (tmp_path / "e" / "stale.png").write_bytes(b"an older evaluation's figure")
    kept = {p.name: p.read_bytes() for p in (tmp_path / "e").iterdir()}
    truth, _ = read_kitti_poses(tmp_path / "gt" / "00.txt")
    cut = evaluate(tmp_path, truth[:100])  # a .txt without its .frames.txt: refused, the folder as it was
    assert cut.exit_code == 1 and last_line(cut).startswith(
        f"Error: {tmp_path / 'pred' / '00.txt'}: 100 poses for the 150"
    )
    assert "no 00.frames.txt beside it" in last_line(cut)
    assert {p.name: p.read_bytes() for p in (tmp_path / "e").iterdir()} == kept
    second = evaluate(tmp_path, truth[:100], np.arange(100))
    assert second.exit_code == 0, second.output
    assert "stale.png" not in {p.name for p in (tmp_path / "e").iterdir()}
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    refused = pipe(
        "evaluate", "--pred", tmp_path / "pred", "--data", tmp_path / "gt", "--sequences", "00", "--out", mine
    )
    assert refused.exit_code == 1 and last_line(refused).startswith(
        f"Error: {mine}: a non-empty folder that is no evaluation"
    )


@contextlib.contextmanager
def files_limited_to(limit: int):
    """Files of this process cannot grow beyond ``limit`` bytes inside (a full disk, without root or tmpfs): a write
    past it fails with EFBIG (SIGXFSZ ignored). Only the soft limit is lowered, so it is restored afterwards."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, handler)


def cli_process(*args, env: dict | None = None, **options) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pipelines.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        **options,
        env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
    )


def test_a_checkpoint_that_does_not_fit_is_one_line_giving_the_space_it_needs(done_store, tmp_path):
    out = tmp_path / "run"
    with files_limited_to(100_000):
        result = train("--data", f"{done_store}:00", "--out", out, "--max-steps", 1)
    assert result.exit_code == 1, result.output
    line = last_line(result)
    assert (
        line.startswith(f"Error: {out / 'last.pt'}: the checkpoint could not be written (")
        and "Traceback" not in result.output
    )
    assert " MB free beside the last one until it replaces it, " in line and f"MB are free in {out}" in line
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.jsonl"]


# --- store metadata and sequence lists checked before anything is allocated ----------------------


def damage_metadata(store: Path, array: str, **changes) -> None:
    """Edit an array's ``zarr.json`` (shape, chunk grid) and consolidate the store's metadata again."""
    path = store / "00" / array / "zarr.json"
    metadata = json.loads(path.read_text())
    if "shape" in changes:
        metadata["shape"] = changes["shape"]
    if "chunks" in changes:
        metadata["chunk_grid"]["configuration"]["chunk_shape"] = changes["chunks"]
    path.write_text(json.dumps(metadata))
    zarr.consolidate_metadata(str(store))


@pytest.mark.parametrize(
    ("array", "changes", "problem", "rebuild"),
    [
        ("done", {"shape": [10**12]}, "metadata claim 1000000000000 frames", True),
        (
            "vertex",
            {"chunks": [10**9, 3, 13, 180]},
            "vertex: shape (12, 3, 13, 180) in chunks (1000000000, 3, 13, 180) is not",
            False,
        ),
        (
            "pose",
            {"shape": [10**6, 4, 4]},
            "pose: shape (1000000, 4, 4) in chunks (12, 4, 4) is not what deeplo writes",
            False,
        ),
    ],
)
def test_store_metadata_out_of_what_deeplo_writes_are_one_line_in_every_stage(
    kitti_root, catalog, scheduler, done_store, tmp_path, array, changes, problem, rebuild
):
    store = tmp_path / "damaged.zarr"
    subprocess.run(["cp", "-r", str(done_store), str(store)], check=True)
    damage_metadata(store, array, **changes)
    results = {
        "verify": pipe("verify", "--data", store),
        "train": train("--data", f"{store}:00", "--out", tmp_path / "run", "--max-steps", 1),
        "infer": pipe("infer", "--baseline", "identity", "--data", f"{store}:00", "--out", tmp_path / "p"),
    }
    if rebuild:
        results["ingest"] = ingest(catalog, kitti_root, store, scheduler)
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result).startswith(f"Error: {store}/00") and problem in last_line(result), (
            name,
            last_line(result),
        )
        assert last_line(result).endswith("the store's metadata are damaged: rebuild the group (--overwrite)")
    if rebuild:  # the ingest refused to resume such a group; --overwrite rebuilds it
        assert ingest(catalog, kitti_root, store, scheduler, "--overwrite").exit_code == 0
        assert pipe("verify", "--data", store).exit_code == 0


def test_sequence_ranges_are_checked_against_what_exists_and_repeats_are_used_once(kitti_root, catalog, done_store):
    from pipelines.options import parse_sequences

    started = time.perf_counter()
    result = pipe("verify", "--data", done_store, "--sequences", "00-99999999")
    assert result.exit_code == 2 and "01 of '00-99999999' is not there (there are 1: 00)" in result.output
    result = pipe(
        "--catalog",
        catalog,
        "ingest-kitti",
        "--root",
        kitti_root,
        "--sequences",
        "00-99999999",
        "--out",
        done_store.parent / "never.zarr",
    )
    assert result.exit_code == 2 and "01 of '00-99999999' is not there (there are 1: 00)" in result.output
    assert time.perf_counter() - started < 20 and not (done_store.parent / "never.zarr").exists()
    with pytest.raises(click.BadParameter, match="names 100000000 sequences, more than 10000"):
        parse_sequences("00-99999999")
    assert parse_sequences("00,00,00-01,01") == ["00", "01"]
    verified = pipe("verify", "--data", done_store, "--sequences", "00,00")
    assert verified.exit_code == 0 and len(verified.output.strip().splitlines()) == 1


# --- interruptions and faults are one line -------------------------------------------------------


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


def test_a_self_looping_symbolic_link_as_a_scan_is_one_line(kitti_root, catalog, tmp_path):
    root = tmp_path / "dataset"
    subprocess.run(["cp", "-r", str(kitti_root), str(root)], check=True)
    scan = root / "sequences/00/velodyne/000003.bin"
    scan.unlink()
    scan.symlink_to(scan)
    for command in (["odometry", "--out", tmp_path / "o"], ["ingest-kitti", "--out", tmp_path / "s.zarr"]):
        result = pipe("--catalog", catalog, *command, "--root", root, "--sequences", "00")
        assert (
            result.exit_code == 1
            and last_line(result) == f"Error: {scan}: cannot be read (Too many levels of symbolic links)"
        )


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MB tmpfs, mounted where the machine allows it (root with mount rights), else the test is skipped."""
    folder = tmp_path / "disk"
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(folder)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root with mount rights): full and read-only disks untested")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


def test_full_and_read_only_disks_are_one_line_naming_the_path_and_leave_nothing_half_written(kitti_root, small_disk):
    from deeplo.io.formats.scans import kitti_sequence
    from pipelines.odometry import write_outputs

    sequence = kitti_sequence(kitti_root, "00")

    def registered(scale: float) -> SimpleNamespace:  # what write_outputs reads of an Odometry
        return SimpleNamespace(poses=np.tile(np.eye(4), (len(sequence), 1, 1)) * scale, checks={}, anomalies={})

    (small_disk / "filler").write_bytes(b"\0" * (1024 * 1024 - 2048))  # about a page left
    out = small_disk / "o"
    with pytest.raises(ValueError, match=f"^{out / '00.txt'}: cannot be written \\(No space left on device\\)$"):
        write_outputs(out, sequence, registered(1))
    assert list(out.iterdir()) == []
    (small_disk / "filler").unlink()
    write_outputs(out, sequence, registered(1))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    with pytest.raises(ValueError, match=f"^{out / '00.txt'}: cannot be written \\(Read-only file system\\)$"):
        write_outputs(out, sequence, registered(2))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    result = pipe(
        "make-sample", "--out", small_disk / "sample", "--frames", 2, "--held-out-frames", 0, "--robotcar-length", 0
    )
    assert result.exit_code == 1 and last_line(result) == f"Error: {small_disk / 'sample'}: Read-only file system"
