"""DeepLO transfers to RobotCar-format submaps, CI-sized: the shipped KITTI-format weights (trained on generated drives
only) fine-tuned for a few label-free steps on one generated traversal, scored on another seed's traversal with the
paper's RobotCar protocol (`pipe evaluate --protocol oxford`): the network alone is ahead of constant velocity, and
refined at test time (`pipe infer --refine`) ahead of constant velocity and StereoVO.

The full KITTI -> RobotCar protocol (KITTI models of 1000 steps, 500 fine-tune steps on a 1000 m traversal, a 400 m
held-out one, several seeds) is `benchmarks/robotcar.py`.
"""

from __future__ import annotations

import json

import pytest

from deeplo.synth.sample import HELD_OUT_TRAVERSAL, ROBOTCAR_TRAVERSAL
from tests.helpers.cli import pipe_ok

STEPS = 16


@pytest.mark.slow
def test_a_short_label_free_fine_tune_beats_constant_velocity_on_another_traversal(tmp_path):
    pipe_ok(
        "make-sample",
        "--out",
        tmp_path / "sample",
        "--frames",
        2,
        "--held-out-frames",
        0,
        "--robotcar-length",
        300,
        "--held-out-robotcar-length",
        150,
        "--seed",
        3,
    )
    url = str(tmp_path / "oxford.zarr")
    pipe_ok(
        "build-oxford-submaps",
        "--root",
        tmp_path / "sample" / "robotcar",
        "--sequences",
        f"{ROBOTCAR_TRAVERSAL},{HELD_OUT_TRAVERSAL}",
        "--out",
        url,
        "--dask-workers",
        1,
    )
    pipe_ok(
        "train",
        "--data",
        f"{url}:{ROBOTCAR_TRAVERSAL}",
        "--mode",
        "uns",
        "--init-from",
        "default",
        "--max-steps",
        STEPS,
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
        "--out",
        tmp_path / "run",
    )
    data = f"{url}:{HELD_OUT_TRAVERSAL}"
    sources = {
        "DeepLO-U": ["--checkpoint", tmp_path / "run" / "last.pt"],
        "DeepLO-U + refine": ["--checkpoint", tmp_path / "run" / "last.pt", "--refine", 10],
        "StereoVO": ["--baseline", "stereo-vo"],
        "Identity": ["--baseline", "identity"],
        "Constant velocity": ["--baseline", "constant-velocity"],
    }
    for method, source in sources.items():
        pipe_ok("infer", "--data", data, "--out", tmp_path / method.replace(" ", ""), "--device", "cpu", *source)
    pipe_ok(
        "evaluate",
        "--protocol",
        "oxford",
        "--data",
        data,
        "--out",
        tmp_path / "eval",
        *[arg for method in sources for arg in ("--pred", tmp_path / method.replace(" ", ""), "--method", method)],
    )
    methods = json.loads((tmp_path / "eval" / "metrics.json").read_text())["traversals"][HELD_OUT_TRAVERSAL]["methods"]
    ate = {method: numbers["absolute_errors"]["trans_m"]["rmse"] for method, numbers in methods.items()}
    # seed 3 is development data: the thresholds were set on it
    assert ate["DeepLO-U"] < ate["Constant velocity"], ate
    # measured: DeepLO-U 0.0073 m, refined 0.0051 m (0.70x), StereoVO 0.54 m
    refined = ate["DeepLO-U + refine"]
    assert refined < 0.5 * min(ate["Constant velocity"], ate["StereoVO"]) and refined < 0.9 * ate["DeepLO-U"], ate
