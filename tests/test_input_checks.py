"""Nothing wrong without a word: every input value is checked where it enters, damage anywhere in a store or a
checkpoint is named, outputs never land inside a store, and every fault of the environment is one line."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from deeplo.network.checkpoint import DIGEST, tensor_digest, with_digest
from deeplo.network.weights import shipped_checkpoint
from pipelines import cluster
from tests import test_faults
from tests.test_faults import cli_process, ingest, last_line, pipe

# test_faults' module fixtures, bound here by assignment (so pytest collects them for this module too, as an import
# would) rather than imported, since the tests' arguments of the same names would redefine unused imports
catalog, done_store, kitti_root, scheduler = (
    test_faults.catalog,
    test_faults.done_store,
    test_faults.kitti_root,
    test_faults.scheduler,
)

POSES = "poses/00.txt"


@pytest.fixture
def root(kitti_root, tmp_path) -> Path:
    """A copy of the generated KITTI dataset folder, to damage."""
    copy = tmp_path / "dataset"
    shutil.copytree(kitti_root, copy)
    return copy


@pytest.fixture
def store(done_store, tmp_path) -> Path:
    """A copy of the complete store, to damage."""
    copy = tmp_path / "kitti.zarr"
    shutil.copytree(done_store, copy)
    return copy


def edit_line(path: Path, number: int, change) -> None:
    """Replace line ``number`` (1-based) of a text file by ``change(fields)``."""
    lines = path.read_text().splitlines()
    lines[number - 1] = " ".join(change(lines[number - 1].split()))
    path.write_text("\n".join(lines) + "\n")


def scaled(fields: list[str]) -> list[str]:
    pose = np.reshape([float(f) for f in fields], (3, 4))
    pose[:, :3] *= 2
    return [f"{v:.6e}" for v in pose.ravel()]


def sheared(fields: list[str]) -> list[str]:
    pose = np.reshape([float(f) for f in fields], (3, 4))
    pose[0, 1] += 0.2
    return [f"{v:.6e}" for v in pose.ravel()]


def every_reader(catalog: Path, root: Path, tmp_path: Path, evaluate: bool = True) -> dict:
    """ingest-kitti, odometry and (where the poses are what is damaged) evaluate of the same files."""
    results = {
        "ingest": pipe(
            "--catalog", catalog, "ingest-kitti", "--root", root, "--sequences", "00", "--out", tmp_path / "s.zarr"
        ),
        "odometry": pipe(
            "--catalog", catalog, "odometry", "--root", root, "--sequences", "00", "--out", tmp_path / "o"
        ),
    }
    if evaluate:
        results["evaluate"] = pipe(
            "evaluate", "--pred", root / "poses", "--data", root / "poses", "--sequences", "00", "--out", tmp_path / "e"
        )
    return results


def assert_one_line(results: dict, expected: str) -> None:
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result) == expected, (name, last_line(result))


# --- input values checked where they enter ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (scaled, "rotation is not orthonormal (R^T R differs from I by 3, more than 0.001; determinant 8)"),
        (sheared, "rotation is not orthonormal"),
    ],
)
def test_a_pose_whose_rotation_is_scaled_or_sheared_is_refused_in_every_reader(
    catalog, root, tmp_path, change, problem
):
    edit_line(root / POSES, 4, change)
    results = every_reader(catalog, root, tmp_path)
    for name, result in results.items():
        assert result.exit_code == 1 and "Traceback" not in result.output, (name, result.output)
        assert last_line(result).startswith(f"Error: {root / POSES}:4: pose of frame 3: {problem}"), (
            name,
            last_line(result),
        )
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize(
    ("tr", "problem"),
    [
        ("nan " * 12, "{calib}:5: non-finite number (nan or inf) in 'Tr'"),
        (
            "0 " * 12,
            "{calib}: 'Tr' (Velodyne to camera 0) is no rigid motion: its rotation is singular (determinant 0)",
        ),
    ],
)
def test_a_calibration_that_is_not_finite_or_not_invertible_is_one_line_naming_the_file(
    catalog, root, tmp_path, tr, problem
):
    calib = root / "sequences/00/calib.txt"
    lines = [line if not line.startswith("Tr") else f"Tr: {tr}" for line in calib.read_text().splitlines()]
    calib.write_text("\n".join(lines) + "\n")
    assert_one_line(every_reader(catalog, root, tmp_path, evaluate=False), "Error: " + problem.format(calib=calib))


@pytest.mark.parametrize(("disorder", "line"), [("swapped", 4), ("repeated", 4)])
def test_timestamps_out_of_order_are_refused_naming_the_line(catalog, root, tmp_path, disorder, line):
    times = root / "sequences/00/times.txt"
    lines = times.read_text().splitlines()
    if disorder == "swapped":
        lines[2], lines[3] = lines[3], lines[2]
    else:
        lines[3] = lines[2]
    times.write_text("\n".join(lines) + "\n")
    previous, late = float(lines[line - 2]), float(lines[line - 1])
    assert_one_line(
        every_reader(catalog, root, tmp_path, evaluate=False),
        f"Error: {times}:{line}: timestamp {late!r} is not after the previous line's {previous!r} "
        "(times must strictly increase)",
    )


def test_a_scan_not_named_by_six_digits_is_refused(catalog, root, tmp_path):
    scan = root / "sequences/00/velodyne/000003.bin"
    shutil.copy(scan, scan.with_name("3.bin"))  # a second file for frame 3
    assert_one_line(
        every_reader(catalog, root, tmp_path, evaluate=False),
        f"Error: {scan.with_name('3.bin')}: scan name is not a six-digit frame number NNNNNN.bin",
    )


def test_an_empty_sequence_list_is_refused_not_read_as_none_given(catalog, root, tmp_path):
    for command in ("ingest-kitti", "odometry"):
        result = pipe("--catalog", catalog, command, "--root", root, "--sequences", "", "--out", tmp_path / command)
        assert result.exit_code == 2 and "Invalid value for --sequences: no sequence given" in result.output, (
            result.output
        )
        assert not (tmp_path / command).exists()


def test_a_traversal_outside_the_root_is_refused_and_nothing_is_written(tmp_path):
    (tmp_path / "robotcar").mkdir()
    (tmp_path / "elsewhere" / "NAME").mkdir(parents=True)
    result = pipe(
        "build-oxford-submaps",
        "--root",
        tmp_path / "robotcar",
        "--sequences",
        "../elsewhere/NAME",
        "--out",
        tmp_path / "o.zarr",
    )
    assert result.exit_code == 1 and last_line(result) == (
        f"Error: {tmp_path / 'robotcar'}: traversal '../elsewhere/NAME' is not a folder name: traversals are folders "
        "of "
        "--root itself, never paths outside it"
    )
    assert not (tmp_path / "o.zarr").exists()


# --- stores: every array checked, outputs never inside ----------------------------------------------------------------


def infer(store: Path, out: Path):
    return pipe("infer", "--baseline", "identity", "--data", f"{store}:00", "--out", out)


@pytest.mark.parametrize("inside", ["00", "preds"])
def test_outputs_inside_a_store_are_refused(store, inside):
    result = infer(store, store / inside)
    assert (
        result.exit_code == 2
        and f"{store / inside}: lies inside the store {store}; write outputs outside" in result.output
    )
    assert not (store / inside / "00.txt").exists()


def test_verify_names_a_damaged_pose_chunk_and_missing_chunks_of_every_array_and_readers_name_them(store, tmp_path):
    pose = store / "00/pose/c/0/0/0"
    damaged = bytearray(pose.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    pose.write_bytes(bytes(damaged))
    for array in ("timestamp", "source_index"):
        (store / "00" / array / "c" / "0").unlink()
    (store / "00/occupied/c/1").unlink()
    (store / "stray.txt").write_text("not a group")
    result = pipe("verify", "--data", store)
    assert result.exit_code == 1
    for line in (
        "frames 0-11 pose: chunk does not decode (crc32c checksum mismatch)",
        "frames 0-11 timestamp: chunk missing",
        "frames 0-11 source_index: chunk missing",
        "frames 4-7 occupied: chunk missing",
        f"{store / 'stray.txt'}: not part of the store",
    ):
        assert line in result.output, (line, result.output)
    expected = (
        f"Error: {store}/00: frames 0-11 pose: chunk does not decode (crc32c checksum mismatch); rebuild the group"
    )
    for reader in (
        infer(store, tmp_path / "p"),
        pipe("evaluate", "--pred", tmp_path, "--data", f"{store}:00", "--out", tmp_path / "e"),
    ):
        assert reader.exit_code == 1 and "Traceback" not in reader.output and last_line(reader).startswith(expected)


def test_a_group_replaced_by_a_file_is_found_by_verify_and_refused_by_readers(store, tmp_path):
    shutil.rmtree(store / "00")
    (store / "00").write_text("not a group")
    verified = pipe("verify", "--data", store)
    assert verified.exit_code == 1 and "summary metadata: 00 is listed but not in the store" in verified.output
    result = infer(store, tmp_path / "p")
    assert result.exit_code == 1 and last_line(result).startswith(
        f"Error: {store}/00: the store's summary metadata list this group, but its zarr.json is gone"
    )
    assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("metadata", ["00/zarr.json", "00/pose/zarr.json"])
def test_a_damaged_metadata_file_is_named(catalog, kitti_root, scheduler, store, metadata):
    path = store / metadata
    path.write_text(path.read_text()[:40])
    for result in (pipe("verify", "--data", store), ingest(catalog, kitti_root, store, scheduler)):
        assert result.exit_code == 1 and last_line(result).startswith(f"Error: {path}: damaged metadata file (not JSON")


def test_evaluation_json_is_strict_with_null_where_no_segment_fits(store, tmp_path):
    assert infer(store, tmp_path / "p").exit_code == 0
    result = pipe("evaluate", "--pred", tmp_path / "p", "--data", store, "--out", tmp_path / "e")
    assert result.exit_code == 0, result.output
    text = (tmp_path / "e" / "metrics.json").read_text()
    numbers = json.loads(text, parse_constant=lambda name: pytest.fail(f"metrics.json holds {name}"))
    assert numbers["methods"]["p"]["sequences"]["00"]["t_rel"] is None
    assert "n/a: no segment of the devkit's lengths (100 to 800 m) fits" in (tmp_path / "e" / "table.md").read_text()
    assert (
        numbers["methods"]["p"]["sequences"]["00"]["rpe_distance"]["translation"]["mean"] is None
    )  # a path under 10 m
    ate_rpe = (tmp_path / "e" / "ate_rpe.md").read_text()
    assert "nan" not in ate_rpe and "n/a: nothing to measure, e.g. no two frames 10 m of path apart" in ate_rpe


# --- checkpoints carry a digest -----------------------------------------------------------------------------------


def changed_checkpoint(path: Path, value: float, digest: bool, source: Path | None = None) -> Path:
    """``source`` (default: the shipped checkpoint) with one weight set to ``value``, written to ``path``; its digest
    recomputed or left as it was."""
    state = torch.load(source or shipped_checkpoint("default"), map_location="cpu", weights_only=True)
    name = next(iter(state["model"]))
    state["model"][name].view(-1)[0] = value
    torch.save(with_digest(state) if digest else state, path)
    return path


def test_the_shipped_weights_carry_the_digest_of_their_tensors():
    state = torch.load(shipped_checkpoint("default"), map_location="cpu", weights_only=True)
    assert state[DIGEST] == tensor_digest(state)


@pytest.mark.parametrize(
    ("value", "digest", "problem"),
    [
        (
            1e30,
            False,
            "its tensors differ from the digest it was written with (the file was changed or damaged on disk)",
        ),
        (float("nan"), True, "weights not finite (NaN or infinity) in"),
    ],
)
def test_a_changed_or_non_finite_checkpoint_is_refused_by_every_reader(
    kitti_root, store, tmp_path, value, digest, problem
):
    path = changed_checkpoint(tmp_path / "changed.pt", value, digest)
    results = {
        "infer": pipe(
            "infer",
            "--checkpoint",
            path,
            "--allow-other-maps",
            "--data",
            f"{store}:00",
            "--out",
            tmp_path / "p",
            "--device",
            "cpu",
        ),
        "odometry": pipe(
            "odometry",
            "--root",
            kitti_root,
            "--sequences",
            "00",
            "--checkpoint",
            path,
            "--out",
            tmp_path / "o",
            "--device",
            "cpu",
        ),
        "init-from": pipe(
            "train",
            "--data",
            f"{store}:00",
            "--init-from",
            path,
            "--allow-other-maps",
            "--out",
            tmp_path / "run",
            "--max-steps",
            1,
            "--device",
            "cpu",
            "--loader-workers",
            0,
        ),
    }
    for name, result in results.items():
        assert result.exit_code == 1 and last_line(result).startswith(f"Error: {path}: {problem}"), (
            name,
            result.output,
        )
    assert not (tmp_path / "p").exists() and not (tmp_path / "o").exists()
    run = tmp_path / "resumed"  # --resume reads the run's own last.pt through the same check
    pipe("train", "--data", f"{store}:00", "--out", run, "--max-steps", 0, "--device", "cpu", "--loader-workers", 0)
    changed_checkpoint(run / "last.pt", value, digest, source=run / "last.pt")
    resumed = pipe("train", "--resume", "--out", run, "--max-steps", 1, "--device", "cpu", "--loader-workers", 0)
    assert resumed.exit_code == 1 and last_line(resumed).startswith(f"Error: {run / 'last.pt'}: {problem}"), (
        resumed.output
    )


# --- the environment's faults are one line ------------------------------------------------------------------------


@pytest.mark.skipif(torch.cuda.device_count() > 7, reason="this machine has a GPU cuda:7")
def test_a_device_that_is_not_here_is_one_line_before_a_run_folder_is_made(store, tmp_path):
    result = pipe("train", "--data", f"{store}:00", "--out", tmp_path / "run", "--device", "cuda:7")
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "device cuda:7: " in result.output and not (tmp_path / "run").exists()


def test_an_unreachable_scheduler_is_one_line_naming_it(catalog, kitti_root, tmp_path, monkeypatch):
    monkeypatch.setattr(cluster, "SCHEDULER_TIMEOUT", 1.0, raising=False)
    result = ingest(catalog, kitti_root, tmp_path / "s.zarr", "tcp://127.0.0.1:1")
    assert result.exit_code == 1 and last_line(result).startswith(
        "Error: --scheduler tcp://127.0.0.1:1: no Dask scheduler answers there within 1 s"
    )


def test_an_object_store_that_does_not_answer_is_one_line(catalog, kitti_root, tmp_path, monkeypatch):
    pytest.importorskip("s3fs", reason="the s3 extra (s3fs) is not installed")
    monkeypatch.setenv("FSSPEC_S3", "{}")
    for key in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
        monkeypatch.setenv(key, "testing")
    storage = json.dumps({"endpoint_url": "http://127.0.0.1:1", "config_kwargs": {"retries": {"max_attempts": 1}}})
    for command in (
        ["verify", "--data", "s3://bucket/k.zarr"],
        [
            "--catalog",
            catalog,
            "ingest-kitti",
            "--root",
            kitti_root,
            "--sequences",
            "00",
            "--out",
            "s3://bucket/k.zarr",
        ],
    ):
        result = pipe(*command, "--storage-options", storage)
        assert result.exit_code == 1 and "Traceback" not in result.output, result.output
        assert last_line(result).startswith("Error: s3://bucket/k.zarr: the object store does not answer (")


def test_an_object_store_that_refuses_the_credentials_is_one_line(tmp_path, monkeypatch):
    pytest.importorskip("moto.server", reason="moto[server] is not installed")
    from tests.test_s3 import free_port

    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "INITIAL_NO_AUTH_ACTION_COUNT": "0"},
    )  # moto checks credentials
    try:
        monkeypatch.setenv("FSSPEC_S3", "{}")
        storage = json.dumps(
            {
                "endpoint_url": f"http://127.0.0.1:{port}",
                "key": "wrong",
                "secret": "wrong",
                "config_kwargs": {"retries": {"max_attempts": 1}},
            }
        )
        deadline = time.monotonic() + 30
        while (
            (result := pipe("verify", "--data", "s3://bucket/k.zarr", "--storage-options", storage))
            and "does not answer" in result.output
            and time.monotonic() < deadline
        ):
            time.sleep(0.5)  # the server is still starting
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert result.exit_code == 1 and last_line(result).startswith(
        "Error: s3://bucket/k.zarr: the object store refuses access ("
    ), result.output


def test_a_second_trainer_is_refused_before_any_setup(store, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(["sleep", "60"])
    try:
        (out / "train.lock").write_text(
            json.dumps({"pid": holder.pid, "host": socket.gethostname(), "started": time.time()})
        )
        result = pipe("train", "--data", f"{tmp_path / 'absent.zarr'}:00", "--out", out, "--overwrite")
    finally:
        holder.kill()
    assert result.exit_code == 1 and f"Error: {out}: another writer holds it (pid {holder.pid}" in last_line(result)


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
