"""The network on real KITTI scans: the shipped checkpoint, and label-free adaptation on real frames.

The real frames are split as in `benchmarks/real_kitti.py`: 11-40 to adapt on, 41-60 scored only.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from deeplo.evaluate.trajectories import group_poses
from deeplo.geometry.se3 import relative
from deeplo.io.formats.kitti_subset import link_frames
from deeplo.network.checkpoint import load_checkpoint, load_model
from deeplo.network.weights import shipped_checkpoint
from deeplo.odometry.baselines import constant_velocity
from deeplo.odometry.infer import predict_motions
from deeplo.synth.kitti import write_kitti_sequence
from deeplo.training.data import FramePairs
from deeplo.training.validation import pair_metrics
from tests.helpers import shared_dataset
from tests.helpers.cli import pipe

REAL = ("kitti-odometry-seq00-frames000011-000060",)


def test_the_shipped_checkpoint_is_small_from_generated_data_and_odometry_runs_it(tmp_path):
    path = shipped_checkpoint("default")
    assert path.stat().st_size < 20e6
    config = json.loads(path.with_suffix(".config.json").read_text())
    provenance = (path.parent / "PROVENANCE.md").read_text()
    assert config["mode"] == "uns" and config["init_from"] is None  # trained from scratch, without labels
    assert "pipe make-sample" in provenance and "pipe train" in provenance  # on generated drives only
    assert "projection" in load_checkpoint(path)
    write_kitti_sequence(tmp_path / "dataset", "00", n_frames=4, seed=2)
    result = pipe(
        "odometry",
        "--root",
        tmp_path / "dataset",
        "--sequences",
        "00",
        "--out",
        tmp_path / "out",
        "--checkpoint",
        "default",
        "--refine",
        0,
    )
    assert result.exit_code == 0, result.output
    assert len((tmp_path / "out" / "00.txt").read_text().splitlines()) == 4
    result = pipe("odometry", "--root", tmp_path / "dataset", "--out", tmp_path / "x", "--checkpoint", "nope.pt")
    assert result.exit_code == 2 and "nope.pt" in result.output


def _error(url: str, checkpoint: Path) -> tuple[float, float]:
    metrics = pair_metrics(
        FramePairs([(url, "00")]), dict(enumerate(predict_motions(load_model(checkpoint), url, "00").motions))
    )
    return metrics["val_t_err"], metrics["val_r_err"]


@pytest.mark.slow
def test_shipped_weights_match_constant_velocity_adapting_levelled_halves_rotation(tmp_path):
    """On real frames 41-60, which they never saw, the shipped weights' translation error a pair is level with constant
    velocity's (measured: 0.0231 against 0.0230 m); 30 label-free steps on real frames 11-25 with the `quick` recipe,
    whose rotation is the alignment's (the turn and the ground's tilt; `--init-from` leaves out the shipped rotation
    head), more than halve the rotation error (0.145 -> 0.049 deg) and keep the translation within 10 % (0.0212 m)."""
    sources = [shared_dataset(name) for name in REAL]
    urls = {}
    for name, frames in (("adapt", range(11, 26)), ("scored", range(41, 61))):
        root = link_frames(sources, "00", frames, tmp_path / name)
        urls[name] = str(tmp_path / f"{name}.zarr")
        assert (
            pipe(
                "ingest-kitti", "--root", root, "--sequences", "00", "--out", urls[name], "--dask-workers", 1
            ).exit_code
            == 0
        )
    result = pipe(
        "train",
        "--data",
        f"{urls['adapt']}:00",
        "--mode",
        "uns",
        "--init-from",
        shipped_checkpoint("default"),
        "--out",
        tmp_path / "run",
        "--max-steps",
        30,
        "--batch-size",
        8,
        "--device",
        "cpu",
        "--seed",
        1,
        "--recipe",
        "quick",
        "--loader-workers",
        0,
    )
    assert result.exit_code == 0, result.output[-2000:]
    before, after = (
        _error(urls["scored"], shipped_checkpoint("default")),
        _error(urls["scored"], tmp_path / "run" / "last.pt"),
    )
    poses = constant_velocity(group_poses(urls["scored"], "00"))
    guess = pair_metrics(FramePairs([(urls["scored"], "00")]), dict(enumerate(relative(poses[:-1], poses[1:]))))[
        "val_t_err"
    ]
    assert before[0] < 1.1 * guess, (before, guess)
    assert after[0] < 1.1 * before[0] and after[1] < 0.5 * before[1], (before, after)
