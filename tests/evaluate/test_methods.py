"""Evaluating methods (`deeplo.evaluate.methods`): a path shorter than the devkit's segments."""

from __future__ import annotations

import pytest

from deeplo.evaluate.trajectory_io import write_kitti_poses
from tests.helpers.evaluate import smooth_trajectory


def test_a_path_too_short_for_the_devkit_says_why_t_rel_is_empty_and_gives_drift(tmp_path):
    from deeplo.evaluate.methods import evaluate_methods

    truth = smooth_trajectory(48)  # 47 m
    pred = truth.copy()
    pred[:, :3, 3] *= 1.02  # 2 % long: the end point 0.94 m off
    for name, poses in (("gt", truth), ("pred", pred)):
        (tmp_path / name).mkdir()
        write_kitti_poses(tmp_path / name / "00.txt", poses)
    numbers = evaluate_methods(
        {"pred": tmp_path / "pred"}, str(tmp_path / "gt"), ["00"], tmp_path / "e", alignment="none"
    )
    end = numbers["methods"]["pred"]["sequences"]["00"]["end_point"]
    assert end["path_m"] == pytest.approx(47.0, abs=0.1) and end["drift_percent"] == pytest.approx(2.0, abs=0.01)
    assert (
        "00: its 47 m path is shorter than the devkit's shortest segment (100 m); ate_rpe.md gives its end-point"
        in (tmp_path / "e" / "table.md").read_text()
    )
    assert "| 2.00 |" in (tmp_path / "e" / "ate_rpe.md").read_text()
