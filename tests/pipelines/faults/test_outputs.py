"""Outputs: replaced whole or kept, never inside a store, strict JSON; a full or read-only disk is one line
naming the path and leaves nothing half written."""

from __future__ import annotations

import contextlib
import json
import resource
import signal
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tests.helpers.faults import infer, last_line, pipe, train


def evaluate(tmp_path: Path, prediction: np.ndarray, frames: np.ndarray | None = None):
    from deeplo.evaluate.trajectory_io import write_kitti_poses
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
    from deeplo.evaluate.trajectory_io import read_kitti_poses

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


def test_full_or_read_only_disks_are_one_line_naming_the_path_no_half_writes(kitti_root, small_disk):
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


@pytest.mark.parametrize("inside", ["00", "preds"])
def test_outputs_inside_a_store_are_refused(store, inside):
    result = infer(store, store / inside)
    assert (
        result.exit_code == 2
        and f"{store / inside}: lies inside the store {store}; write outputs outside" in result.output
    )
    assert not (store / inside / "00.txt").exists()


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
