"""The StereoVO baseline end to end: `pipe infer --baseline stereo-vo` on the built submaps and `pipe
evaluate --protocol oxford`."""

from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.evaluate.trajectories import group_poses
from deeplo.geometry.se3 import invert
from pipelines.cli import main
from tests.helpers.robotcar import NAME


def test_stereo_vo_baseline_end_to_end(generated, catalog, one_worker, tmp_path):
    store = one_worker[0]

    def run(*args):
        return CliRunner().invoke(main, ["--catalog", str(catalog), *map(str, args)], catch_exceptions=False)

    result = run("infer", "--baseline", "stereo-vo", "--data", store, "--sequences", NAME, "--out", tmp_path / "vo")
    assert result.exit_code == 0, result.output
    # the VO in the submaps' robot frame, at the submap times: the truth up to the VO's drift
    group = group_poses(str(store), NAME)
    poses = np.load(tmp_path / "vo" / f"{NAME}.npy")
    truth = generated.poses[group.source_index]
    truth = invert(truth[0]) @ truth
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
    travelled = np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum()
    error = np.linalg.norm(poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert truth[-1, 0, 3] > 20.0 and abs(truth[-1, 1, 3]) > 5.0  # forward and turning: a frame error would show
    assert 0.01 < error.max() < 0.05 * travelled
    heading = np.degrees(Rotation.from_matrix(np.swapaxes(poses[:, :3, :3], 1, 2) @ truth[:, :3, :3]).magnitude())
    assert heading.max() < 1.0

    result = run(
        "evaluate",
        "--protocol",
        "oxford",
        "--pred",
        tmp_path / "vo",
        "--method",
        "StereoVO",
        "--data",
        store,
        "--sequences",
        NAME,
        "--out",
        tmp_path / "eval",
    )
    assert result.exit_code == 0, result.output
    numbers = json.loads((tmp_path / "eval" / "metrics.json").read_text())["traversals"][NAME]
    vo = numbers["methods"]["StereoVO"]
    assert numbers["type"] == "Alternate" and vo["num_matched_poses"] == len(group)
    assert 0.01 < vo["absolute_errors"]["trans_m"]["rmse"] < 0.03 * travelled
    for errors in vo["relative_errors"].values():
        assert errors["trans_perc"]["num_samples"] > 10
        assert 0.0 < errors["trans_perc"]["median"] < 5.0 and errors["yaw"]["median"] < 1.0
    assert (
        f"| {NAME} | Alternate | {vo['absolute_errors']['trans_m']['rmse']:.2f} |"
        in (tmp_path / "eval" / "table.md").read_text()
    )

    # --raw-root reads another copy; a bad row there is one line naming file and line
    copy = tmp_path / "raw" / NAME / "vo"
    copy.mkdir(parents=True)
    lines = (generated.path / "vo" / "vo.csv").read_text().splitlines()
    lines[4] = lines[4].replace(",", ",,", 1)
    (copy / "vo.csv").write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(
        main,
        [
            "infer",
            "--baseline",
            "stereo-vo",
            "--data",
            str(store),
            "--sequences",
            NAME,
            "--out",
            str(tmp_path / "x"),
            "--root",
            str(tmp_path / "raw"),
        ],
    )
    assert result.exit_code == 1 and result.output == f"Error: {copy / 'vo.csv'}:5: expected 8 fields, got 9\n"
