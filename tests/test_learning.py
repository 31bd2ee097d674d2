"""DeepLO learns, at test-suite size: a short supervised `quick` training on one generated drive beats both baselines on another.

The full check (600 / 300 frames, 1000 steps, both modes, several seeds) is `benchmarks/learn.py`; this is the
demo's budget, so that a change that stops the network from learning fails the suite.
"""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from deeplo.baselines import constant_velocity
from deeplo.data import FramePairs
from deeplo.infer import predict_motions
from deeplo.checkpoint import load_model
from deeplo.validation import pair_metrics
from deeplo.trajectories import group_poses
from pipelines.cli import main


def pipe(*args) -> None:
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output[-2000:]


@pytest.mark.slow
def test_supervised_training_beats_the_baselines_on_a_held_out_drive(tmp_path):
    pipe("make-sample", "--out", tmp_path / "sample", "--frames", 200, "--held-out-frames", 220, "--robotcar-length", 0,
         "--held-out-robotcar-length", 0, "--seed", 0)
    url = str(tmp_path / "kitti.zarr")
    pipe("ingest-kitti", "--root", tmp_path / "sample" / "kitti", "--sequences", "00,01", "--out", url, "--dask-workers", 1)
    pipe("train", "--data", f"{url}:00", "--mode", "sup", "--max-steps", 150, "--batch-size", 8, "--device", "cpu",
         "--seed", 1, "--recipe", "quick", "--loader-workers", 0, "--out", tmp_path / "run")

    held_out = FramePairs([(url, "01")])
    n = len(held_out)

    def errors(motions) -> tuple[float, float]:
        metrics = pair_metrics(held_out, dict(enumerate(motions)))
        return metrics["val_t_err"], metrics["val_r_err"]

    steady = constant_velocity(group_poses(url, "01"))[1]  # 01's mean ground-truth motion
    baselines = [errors([steady] * n), errors([np.eye(4)] * n)]  # constant velocity, identity
    t, r = errors(predict_motions(load_model(tmp_path / "run" / "last.pt"), url, "01").motions)
    best_t, best_r = min(b[0] for b in baselines), min(b[1] for b in baselines)
    assert t < 0.6 * best_t and r < 0.75 * best_r, (t, best_t, r, best_r)  # the demo's run: 0.42x and 0.55x
