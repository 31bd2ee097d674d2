"""Checkpoints carry a digest: a changed or non-finite checkpoint is refused by every reader."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from deeplo.network.checkpoint import with_digest
from deeplo.network.weights import shipped_checkpoint
from tests.helpers.faults import last_line, pipe


def changed_checkpoint(path: Path, value: float, digest: bool, source: Path | None = None) -> Path:
    """``source`` (default: the shipped checkpoint) with one weight set to ``value``, written to ``path``; its digest
    recomputed or left as it was."""
    state = torch.load(source or shipped_checkpoint("default"), map_location="cpu", weights_only=True)
    name = next(iter(state["model"]))
    state["model"][name].view(-1)[0] = value
    torch.save(with_digest(state) if digest else state, path)
    return path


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
