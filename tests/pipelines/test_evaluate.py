"""`pipe evaluate`: kitti-odom-eval's and evo's published numbers through the CLI (tests/data), a perfect
predictor, and what cannot be scored is refused in one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from deeplo.evaluate.trajectories import chain, group_poses, write_trajectory
from deeplo.evaluate.trajectory_io import write_kitti_poses
from tests.helpers import reference_data
from tests.helpers.cli import run
from tests.helpers.evaluate import evaluate_cli, pose_store, refusal, refused, smooth_trajectory


def test_evaluate_reproduces_kitti_odom_eval_example_0(tmp_path):
    data = reference_data("kitti-odom-eval")
    out = tmp_path / "eval"
    args = (
        "evaluate",
        "--pred",
        data / "result" / "example_0",
        "--data",
        data / "gt_poses",
        "--sequences",
        "09,10",
        "--align",
        "sim3",
        "--out",
        out,
    )
    assert refusal(*args) == (
        f"Error: {data / 'result/example_0/09.txt'}: 1589 poses, but the ground truth "
        f"{data / 'gt_poses'}/09 has 1591 frames (1589 shared); --allow-partial scores the shared frames only"
    )
    run(*args, "--allow-partial")  # the example skips frames, as kitti-odom-eval allows
    numbers = json.loads((out / "metrics.json").read_text())["methods"]["example_0"]["sequences"]
    published = {
        "09": (2.884112511407129, 0.24905618674615418, 8.38661922878607, 0.34341307706920193),
        "10": (3.297839536933298, 0.3045899519453301, 6.630158107185018, 0.04735256371856307),
    }
    for sequence, (t_rel, r_rel, ate, rpe) in published.items():
        n = numbers[sequence]
        assert n["t_rel"] == pytest.approx(t_rel, rel=5e-4)
        assert n["r_rel"] == pytest.approx(r_rel, rel=5e-4)
        assert n["ate"]["rmse"] == pytest.approx(ate, rel=5e-4)
        assert n["rpe"]["translation"]["mean"] == pytest.approx(rpe, rel=5e-4)
    table = (out / "table.md").read_text()
    assert "| example_0 | 2.88 | 0.25 | 3.30 | 0.30 |" in table
    assert "Partial (--allow-partial): example_0 09: 1589 of 1591 ground-truth frames scored" in table
    assert numbers["09"]["partial"] == "1589 of 1591 ground-truth frames scored"
    assert (out / "table.csv").read_text().startswith("Method,09 t_rel,09 r_rel,10 t_rel")
    for name in (
        "trajectories_09.png",
        "errors_vs_length_10.png",
        "errors_vs_length.png",
        "frame_errors_09_example_0.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_reproduces_evo_ape(tmp_path):
    data = reference_data("evo-kitti00-trajectories")
    (tmp_path / "gt").mkdir()
    shutil.copy(data / "KITTI_00_gt.txt", tmp_path / "gt" / "00.txt")
    preds = []
    for method in ("ORB", "SPTAM"):
        (tmp_path / method).mkdir()
        shutil.copy(data / f"KITTI_00_{method}.txt", tmp_path / method / "00.txt")
        preds += ["--pred", tmp_path / method]
    run("evaluate", *preds, "--data", tmp_path / "gt", "--sequences", "00", "--out", tmp_path / "eval")
    methods = json.loads((tmp_path / "eval" / "metrics.json").read_text())["methods"]
    assert methods["ORB"]["sequences"]["00"]["ate"]["rmse"] == pytest.approx(1.3034497145650266, rel=5e-5)
    assert methods["SPTAM"]["sequences"]["00"]["ate"]["rmse"] == pytest.approx(3.738487907582613, rel=5e-5)


def test_perfect_predictor_scores_zero(tmp_path):
    url = pose_store(tmp_path / "kitti.zarr", {"09": 400, "10": 300})
    for name in ("09", "10"):  # ground truth through the writer, as infer writes predictions
        group = group_poses(url, name)
        write_trajectory(tmp_path / "perfect", group, chain(group.relative_ground_truth()))
        (tmp_path / "poses").mkdir(exist_ok=True)
        write_kitti_poses(tmp_path / "poses" / f"{name}.txt", group.to_output(group.ground_truth))
    for gt in (url, tmp_path / "poses"):  # a store and a KITTI poses folder
        out = tmp_path / "eval" / Path(gt).name
        run(
            "evaluate",
            "--pred",
            tmp_path / "perfect",
            "--data",
            gt,
            "--sequences",
            "09,10",
            "--align",
            "none",
            "--out",
            out,
        )
        entry = json.loads((out / "metrics.json").read_text())["methods"]["perfect"]
        assert entry["overall"]["segments"] > 0
        assert entry["overall"]["t_rel"] == pytest.approx(0.0, abs=1e-9)
        assert entry["overall"]["r_rel"] == pytest.approx(0.0, abs=1e-4)  # acos of chaining round-off: ~1e-5
        for numbers in entry["sequences"].values():
            assert numbers["ate"]["rmse"] == pytest.approx(0.0, abs=1e-9)
            assert numbers["rpe"]["translation"]["rmse"] == pytest.approx(0.0, abs=1e-9)


def test_a_prediction_of_other_frames_than_the_truth_needs_allow_partial(tmp_path):
    truth = smooth_trajectory(300)
    pred = tmp_path / "pred" / "00.txt"
    assert refused(evaluate_cli(tmp_path, truth[:200])) == (
        f"Error: {pred}: 200 poses, but the ground truth {tmp_path / 'gt'}/00 has 300 frames (200 shared); "
        "--allow-partial scores the shared frames only"
    )
    longer = np.concatenate([truth, truth[-1:]])
    assert "301 poses, but the ground truth" in refused(evaluate_cli(tmp_path, longer))
    assert refused(evaluate_cli(tmp_path, truth[:200], "--allow-partial")) == (
        f"Error: {pred}: 200 poses for the 300 frames of {tmp_path / 'gt'}/00, and no 00.frames.txt beside it saying "
        "which "
        "frames they are: refused (a trajectory without its frame list, or cut short)"
    )
    result = evaluate_cli(tmp_path, truth[:200], "--allow-partial", frames=np.arange(200))
    assert result.exit_code == 0, result.output
    assert (
        "Partial (--allow-partial): pred 00: 200 of 300 ground-truth frames scored"
        in (tmp_path / "e" / "table.md").read_text()
    )
    numbers = json.loads((tmp_path / "e" / "metrics.json").read_text())["methods"]["pred"]["sequences"]["00"]
    assert numbers["frames"] == 200 and numbers["partial"] == "200 of 300 ground-truth frames scored"


def test_non_finite_poses_are_refused_naming_file_and_line(tmp_path):
    lines = [" ".join(f"{v:.6e}" for v in pose[:3].ravel()) for pose in smooth_trajectory(300)]
    lines[41] = lines[41].replace(lines[41].split()[3], "nan", 1)
    assert refused(evaluate_cli(tmp_path, smooth_trajectory(300), "--align", "none", lines=lines)).startswith(
        f"Error: {tmp_path / 'pred' / '00.txt'}:42: non-finite number (nan or inf)"
    )


def test_sim3_on_a_prediction_that_does_not_move_is_one_line_naming_the_file(tmp_path):
    line = refused(evaluate_cli(tmp_path, np.tile(np.eye(4), (300, 1, 1)), "--align", "sim3"))
    assert line.startswith(
        f"Error: {tmp_path / 'pred' / '00.txt'}: cannot align sim3: the prediction has 1 distinct position"
    )
