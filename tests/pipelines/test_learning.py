"""DeepLO learns, at test-suite size: a short supervised training on one generated drive, scored on another drive
against the same network untrained (``pipe train --max-steps 0``: as initialised) on the same held-out pairs.

The network here reads the whole motion from the maps (the `quick` recipe without its alignment), so an untrained
network, or one that learns only the mean motion (constant velocity), fails. The full check (600 / 300 frames, 1000
steps, both modes, several seeds, every control) is `benchmarks/learn.py`; `benchmarks/ablate.py` scores each recipe
the same way.
"""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.evaluate.trajectories import group_poses
from deeplo.network.checkpoint import load_model
from deeplo.odometry.baselines import constant_velocity
from deeplo.odometry.infer import predict_motions
from deeplo.training.data import FramePairs
from deeplo.training.validation import pair_metrics
from tests.helpers.cli import pipe_ok

STEPS = 150
NO_ALIGNMENT = ("--no-align", "--no-align-level", "--no-align-turn")


@pytest.mark.slow
def test_training_reads_the_forward_motion_better_than_untrained_and_mean(tmp_path):
    pipe_ok(
        "make-sample",
        "--out",
        tmp_path / "sample",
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
    url = str(tmp_path / "kitti.zarr")
    pipe_ok(
        "ingest-kitti",
        "--root",
        tmp_path / "sample" / "kitti",
        "--sequences",
        "00,01",
        "--out",
        url,
        "--dask-workers",
        1,
    )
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
            *NO_ALIGNMENT,
            "--loader-workers",
            0,
            "--out",
            tmp_path / name,
        )

    held_out = FramePairs([(url, "01")])

    def errors(motions) -> np.ndarray:
        metrics = pair_metrics(held_out, dict(enumerate(motions)))
        return np.array([metrics["val_t_err"], metrics["val_r_err"]])

    trained, untrained = (
        errors(predict_motions(load_model(tmp_path / name / "last.pt"), url, "01").motions)
        for name in ("trained", "untrained")
    )
    steady = constant_velocity(group_poses(url, "01"))[1]  # 01's mean ground-truth motion, in hindsight
    best = np.minimum(errors([steady] * len(held_out)), errors([np.eye(4)] * len(held_out)))
    # measured (seed 0, development data; docs/results.md): translation 0.50x the better baseline and 0.19x untrained;
    # rotation 0.99x and 0.93x: at this budget, without the alignment, the network does not yet read the turn
    assert trained[0] < 0.7 * best[0] and trained[0] < 0.5 * untrained[0], (trained, best, untrained)
