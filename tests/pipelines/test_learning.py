"""DeepLO learns, at test-suite size: a short supervised training on one generated drive, scored on another drive
against the same network untrained (``pipe train --max-steps 0``: as initialised) on the same held-out pairs.

Two networks: the `quick` recipe without its alignment, which reads the whole motion from the maps, so that an
untrained network, or one that learns only the mean motion (constant velocity), fails; and `quick` itself, whose
plane step must read the motion better than the alignment alone and than its untrained weights (the robust kernel
alone). The full check (600 / 300 frames, more steps, both modes, several seeds, every control) is
`benchmarks/learn.py`; `benchmarks/ablate.py` scores each recipe the same way.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeplo.evaluate.trajectories import group_poses
from deeplo.network.checkpoint import load_model
from deeplo.odometry.baselines import constant_velocity, motion_alignment
from deeplo.odometry.infer import predict_motions
from deeplo.training.data import FramePairs
from deeplo.training.validation import pair_metrics
from tests.helpers.cli import pipe_ok

STEPS = 150
NO_ALIGNMENT = ("--no-align", "--no-align-level", "--no-align-turn", "--no-plane-step")


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> str:
    """A store of generated drives 00 (200 frames, seed 0) and 01 (220 frames, seed 1, held out)."""
    root = tmp_path_factory.mktemp("learning")
    pipe_ok(
        "make-sample",
        "--out",
        root / "sample",
        "--frames",
        200,
        "--held-out-frames",
        220,
        "--robotcar-length",
        0,
        "--held-out-robotcar-length",
        0,
        "--seed",
        0,
    )
    url = str(root / "kitti.zarr")
    pipe_ok(
        "ingest-kitti", "--root", root / "sample" / "kitti", "--sequences", "00,01", "--out", url, "--dask-workers", 1
    )
    return url


def trained_and_untrained(url: str, out: Path, *flags: str) -> tuple[np.ndarray, np.ndarray]:
    """Held-out (t, r) errors of ``quick`` with ``flags``, trained `STEPS` steps and as initialised."""
    for name, steps in (("untrained", 0), ("trained", STEPS)):
        pipe_ok(
            "train",
            "--data",
            f"{url}:00",
            "--mode",
            "sup",
            "--max-steps",
            steps,
            "--batch-size",
            8,
            "--device",
            "cpu",
            "--seed",
            1,
            "--recipe",
            "quick",
            *flags,
            "--loader-workers",
            0,
            "--out",
            out / name,
        )
    trained, untrained = (
        held_out_errors(url, predict_motions(load_model(out / name / "last.pt"), url, "01").motions)
        for name in ("trained", "untrained")
    )
    return trained, untrained


def held_out_errors(url: str, motions) -> np.ndarray:
    metrics = pair_metrics(FramePairs([(url, "01")]), dict(enumerate(motions)))
    return np.array([metrics["val_t_err"], metrics["val_r_err"]])


@pytest.mark.slow
def test_training_reads_the_forward_motion_better_than_untrained_and_mean(drives, tmp_path):
    trained, untrained = trained_and_untrained(drives, tmp_path, *NO_ALIGNMENT)
    count = len(FramePairs([(drives, "01")]))
    steady = constant_velocity(group_poses(drives, "01"))[1]  # 01's mean ground-truth motion, in hindsight
    best = np.minimum(held_out_errors(drives, [steady] * count), held_out_errors(drives, [np.eye(4)] * count))
    # measured (seed 0, development data; docs/results.md): translation 0.50x the better baseline and 0.19x untrained;
    # rotation 0.98x and 0.93x: at this budget, without the alignment, the network does not yet read the turn
    assert trained[0] < 0.7 * best[0] and trained[0] < 0.5 * untrained[0], (trained, best, untrained)


@pytest.mark.slow
def test_the_plane_step_learns_what_the_alignment_and_its_kernel_do_not_read(drives, tmp_path):
    trained, untrained = trained_and_untrained(drives, tmp_path)
    alone = held_out_errors(drives, predict_motions(motion_alignment(), drives, "01").motions)
    # measured (seed 0, development data; docs/results.md): translation 0.23x the alignment alone and 0.81x untrained
    assert trained[0] < 0.5 * alone[0] and trained[0] < 0.9 * untrained[0], (trained, alone, untrained)
