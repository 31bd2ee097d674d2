"""Tests of deeplo.evaluate: IO, alignment, the KITTI devkit metric, ATE/RPE, reports, plots.

Cross-checks against published numbers read the reference outputs in tests/data.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deeplo.evaluate import (
    SegmentErrors,
    align_trajectory,
    ate,
    cam_to_velo,
    error_stats,
    evaluate_sequence,
    plot_errors_vs_length,
    plot_frame_errors,
    plot_trajectories,
    position_errors,
    read_kitti_poses,
    relative_errors,
    segment_errors,
    table_csv,
    table_markdown,
    table_row,
    umeyama,
    velo_to_cam,
    write_kitti_poses,
    write_tum_poses,
)
from deeplo.geometry.se3 import make_pose, pose_from_euler
from tests.helpers import reference_data


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_pose(Rotation.random(n, random_state=seed), rng.normal(scale=50.0, size=(n, 3)))


def smooth_trajectory(n: int = 1200) -> np.ndarray:
    """A car-like drive: ~1 m a frame, slowly turning, small pitch/roll."""
    t = np.arange(n)
    yaw = 0.002 * t + 0.3 * np.sin(t / 150.0)
    rpy = np.column_stack([0.01 * np.sin(t / 40.0), 0.02 * np.sin(t / 90.0), yaw])
    steps = np.column_stack([np.cos(yaw), np.sin(yaw), 0.01 * np.cos(t / 30.0)])
    return pose_from_euler(np.cumsum(steps, axis=0), rpy)


def square_loop() -> np.ndarray:
    """Exactly representable poses: 0.5 m steps along sides of 250 m, exact 90-degree turns."""
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # 90 deg about y
    poses, position, rotation = [], np.zeros(3), np.eye(3)
    for _ in range(4):
        for _ in range(500):
            poses.append(make_pose(rotation, position))
            position = position + rotation @ np.array([0.0, 0.0, 0.5])
        rotation = rotation @ turn
    return np.array(poses)


# --- trajectory IO ---------------------------------------------------------------------------


def test_kitti_round_trip(tmp_path):
    poses = random_poses(20)
    write_kitti_poses(tmp_path / "a.txt", poses)
    read, frames = read_kitti_poses(tmp_path / "a.txt")
    np.testing.assert_array_equal(read, poses)
    np.testing.assert_array_equal(frames, np.arange(20))
    assert len((tmp_path / "a.txt").read_text().splitlines()[0].split()) == 12

    skipped = np.array([2, 3, 7, 30, 31])
    write_kitti_poses(tmp_path / "b.txt", poses[:5], frames=skipped)
    assert {len(line.split()) for line in (tmp_path / "b.txt").read_text().splitlines()} == {12}
    assert (tmp_path / "b.frames.txt").read_text().split() == ["2", "3", "7", "30", "31"]
    read, frames = read_kitti_poses(tmp_path / "b.txt")
    np.testing.assert_array_equal(read, poses[:5])
    np.testing.assert_array_equal(frames, skipped)

    write_kitti_poses(tmp_path / "b.txt", poses[:5])  # frames 0..4 now: the earlier sidecar goes
    assert not (tmp_path / "b.frames.txt").exists()
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "b.txt")[1], np.arange(5))


def test_read_kitti_takes_kitti_odom_eval_lines_and_checks_the_sidecar(tmp_path):
    poses = random_poses(3)
    table = np.column_stack([[4, 5, 9], poses[:, :3].reshape(-1, 12)])
    np.savetxt(tmp_path / "a.txt", table)  # kitti-odom-eval's 13 numbers a line, frame index first
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "a.txt")[1], [4, 5, 9])
    (tmp_path / "a.frames.txt").write_text("4\n5\n9\n")
    np.testing.assert_array_equal(read_kitti_poses(tmp_path / "a.txt")[1], [4, 5, 9])
    for text, message in (
        ("4\n5\n8\n", "frame indices differ from those in a.txt"),
        ("4\n5\n", "2 frame indices for the 3 poses of a.txt"),
        ("4\nfive\n9\n", "a.frames.txt:2: not a frame index"),
        ("4\n4\n9\n", "a.frames.txt:2: frame index 4 is not a non-negative integer above the last"),
    ):
        (tmp_path / "a.frames.txt").write_text(text)
        with pytest.raises(ValueError, match=message) as error:
            read_kitti_poses(tmp_path / "a.txt")
        assert str(tmp_path / "a.frames.txt") in str(error.value) and "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        (["1 0 0 0 0 1 0 0 0 0 1"], "expected 12 numbers .* got 11"),
        (["1 0 0 0 0 1 0 0 0 0 1 x"], "not a number"),
        (["1 0 0 0 0 1 0 0 0 0 1 0", "0 1 0 0 0 0 1 0 0 0 0 1 0"], "expected 12 numbers .* got 13"),
        (["3 1 0 0 0 0 1 0 0 0 0 1 0", "3 1 0 0 0 0 1 0 0 0 0 1 0"], "not a non-negative integer above the last"),
        (["1.5 1 0 0 0 0 1 0 0 0 0 1 0"], "not a non-negative integer"),
    ],
)
def test_read_kitti_rejects_malformed_lines(tmp_path, lines, message):
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=f"bad.txt:{len(lines)}: .*{message}"):
        read_kitti_poses(path)


def test_write_tum(tmp_path):
    poses = random_poses(5)
    write_tum_poses(tmp_path / "t.txt", poses, np.arange(5) * 0.1)
    table = np.loadtxt(tmp_path / "t.txt")
    np.testing.assert_allclose(table[:, 0], np.arange(5) * 0.1)
    np.testing.assert_allclose(table[:, 1:4], poses[:, :3, 3])
    np.testing.assert_allclose(Rotation.from_quat(table[:, 4:]).as_matrix(), poses[:, :3, :3], atol=1e-12)


def test_cam_velo_conversion():
    tr = make_pose(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True), [0.0, -0.08, -0.27])
    tr[:3, :3] += 1e-7  # KITTI's Tr is orthonormal only to ~1e-7
    poses = random_poses(10)
    velo = cam_to_velo(poses, tr)
    np.testing.assert_allclose(velo, np.linalg.inv(tr) @ poses @ tr)
    np.testing.assert_allclose(velo_to_cam(velo, tr[:3]), poses, atol=1e-12)


# --- alignment ---------------------------------------------------------------------------------


def test_umeyama_recovers_sim3():
    points = np.random.default_rng(1).normal(scale=20.0, size=(200, 3))
    rotation = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    translation, scale = np.array([5.0, -3.0, 12.0]), 1.7
    target = scale * points @ rotation.T + translation

    transform, found_scale = umeyama(points, target, with_scale=True)
    assert found_scale == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(transform, make_pose(rotation, translation), atol=1e-10)

    rigid, one = umeyama(points, target / scale)  # SE(3): same rotation, no scale
    assert one == 1.0
    np.testing.assert_allclose(rigid[:3, :3], rotation, atol=1e-10)


def test_align_trajectory_methods():
    gt = smooth_trajectory(300)
    offset = pose_from_euler([10.0, -4.0, 2.0], [0.1, 0.2, -0.5])
    pred = offset @ gt
    pred[:, :3, 3] *= 0.9
    for method in ("none", "se3", "sim3"):
        aligned, _, scale = align_trajectory(pred, gt, method)
        assert (scale != 1.0) == (method == "sim3")
    np.testing.assert_allclose(align_trajectory(pred, gt, "sim3")[0], gt, atol=1e-9)
    assert ate(gt, offset @ gt, "se3") == pytest.approx(0.0, abs=1e-9)
    assert ate(gt, offset @ gt, "none") > 1.0
    with pytest.raises(ValueError, match="unknown alignment"):
        align_trajectory(pred, gt, "7dof")


# --- KITTI devkit metric -----------------------------------------------------------------------


def test_devkit_metric_of_trajectory_against_itself_is_zero():
    gt = square_loop()  # exactly representable: every error is exactly 0
    errors = segment_errors(gt, gt)
    assert len(errors) > 500 and set(errors.length) == {100.0 * k for k in range(1, 9)}
    assert np.all(errors.translation == 0.0) and np.all(errors.rotation == 0.0)
    assert errors.t_rel == 0.0 and errors.r_rel == 0.0
    smooth = segment_errors(smooth_trajectory(), smooth_trajectory())  # general poses: round-off only
    assert smooth.t_rel < 1e-10 and smooth.r_rel < 1e-5


def test_devkit_metric_of_constant_scale_error():
    """Positions scaled by (1+e) along a straight drive: t_rel = e*100 %, r_rel = 0.

    The devkit's segment ends at the first frame *beyond* the length, so the measured ratio
    exceeds e by at most one step (1/16 m) per 100 m.
    """
    e = 1.0 / 64.0  # exact in binary, as are the 1/16 m steps
    gt = make_pose(np.eye(3)[None].repeat(16 * 1000, axis=0), np.outer(np.arange(16 * 1000) / 16.0, [0, 0, 1]))
    pred = gt.copy()
    pred[:, :3, 3] *= 1.0 + e
    errors = segment_errors(gt, pred)
    assert errors.t_rel == pytest.approx(e * 100.0, rel=1e-3)
    assert errors.r_rel == 0.0


def test_devkit_skipped_frames_keep_segments_with_both_ends():
    gt = smooth_trajectory()
    full = segment_errors(gt, gt)
    frames = np.setdiff1d(np.arange(len(gt)), np.arange(0, 300))
    part = segment_errors(gt, gt[frames], frames)
    assert len(part) == np.count_nonzero(full.first_frame >= 300)
    np.testing.assert_array_equal(part.first_frame, full.first_frame[full.first_frame >= 300])
    with pytest.raises(ValueError, match="do not map"):
        segment_errors(gt, gt[:10], frames=np.arange(10) + len(gt) - 5)


def test_overall_pools_segments():
    a = SegmentErrors(np.array([0, 10]), np.array([100.0, 100.0]), np.array([0.01, 0.03]), np.zeros(2))
    b = SegmentErrors(np.array([0]), np.array([200.0]), np.array([0.05]), np.zeros(1))
    pooled = SegmentErrors.concatenate([a, b])
    assert pooled.t_rel == pytest.approx(3.0)  # (1 + 3 + 5) / 3, not mean(2, 5)
    assert {k: len(v) for k, v in pooled.by_length().items()} == {100.0: 2, 200.0: 1}


# --- RPE ----------------------------------------------------------------------------------------


def test_relative_errors_pairs():
    gt = smooth_trajectory(200)
    frames = np.r_[0:50, 60:200]
    consecutive = relative_errors(gt[frames], gt[frames], frames=frames)
    assert len(consecutive.first) == len(frames) - 2  # the pair across the gap is dropped
    assert np.all(frames[consecutive.last] - frames[consecutive.first] == 1)
    by_distance = relative_errors(gt, gt, delta=10.0, unit="m")
    steps = np.linalg.norm(gt[by_distance.last, :3, 3] - gt[by_distance.first, :3, 3], axis=1)
    assert np.all((steps > 9.0) & (steps < 11.5))
    pred = gt.copy()
    pred[:, :3, 3] *= 1.1
    assert error_stats(relative_errors(gt, pred).translation)["mean"] == pytest.approx(0.1, rel=0.02)
    assert error_stats(relative_errors(gt, pred).rotation)["max"] < 1e-6


# --- cross-checks against published numbers ---------------------------------------------------


@pytest.mark.parametrize(
    ("sequence", "t_rel", "r_rel", "ate_rmse", "rpe_m"),
    [
        ("09", 2.884112511407129, 0.24905618674615418, 8.38661922878607, 0.34341307706920193),
        ("10", 3.297839536933298, 0.3045899519453301, 6.630158107185018, 0.04735256371856307),
    ],
)
def test_kitti_odom_eval_example_0_sim3(sequence, t_rel, r_rel, ate_rmse, rpe_m):
    """kitti-odom-eval's README numbers for ``--align 7dof`` (skipped frames, frame-index files).

    The published figures may predate the toolbox's last changes (3 significant digits would pass); these agree to
    better than 1e-5.
    """
    data = reference_data("kitti-odom-eval")
    gt, _ = read_kitti_poses(data / "gt_poses" / f"{sequence}.txt")
    pred, frames = read_kitti_poses(data / "result" / "example_0" / f"{sequence}.txt")
    assert frames[0] > 0
    result = evaluate_sequence(gt, pred, frames, alignment="sim3").to_dict()
    assert result["t_rel"] == pytest.approx(t_rel, rel=1e-5)
    assert result["r_rel"] == pytest.approx(r_rel, rel=1e-5)
    assert result["ate"]["rmse"] == pytest.approx(ate_rmse, rel=1e-5)
    assert result["rpe"]["translation"]["mean"] == pytest.approx(rpe_m, rel=1e-5)
    json.dumps(result)


@pytest.mark.parametrize(
    ("name", "rmse", "mean"),
    [("ORB", 1.3034497145650266, 1.1569971285389768), ("SPTAM", 3.738487907582613, 3.4909766330848684)],
)
def test_evo_ape_se3(name, rmse, mean):
    data = reference_data("evo-kitti00-trajectories")
    gt, _ = read_kitti_poses(data / "KITTI_00_gt.txt")
    pred, _ = read_kitti_poses(data / f"KITTI_00_{name}.txt")
    stats = error_stats(position_errors(gt, pred, "se3"))
    assert stats["rmse"] == pytest.approx(rmse, rel=1e-6)
    assert stats["mean"] == pytest.approx(mean, rel=1e-6)


# --- reports and plots --------------------------------------------------------------------------


def test_tables():
    gt = smooth_trajectory()
    pred = gt.copy()
    pred[:, :3, 3] *= 1.02
    row = table_row({"00": evaluate_sequence(gt, pred, alignment="none")})
    rows = {"DeepLO": row, "Paper": {"00": (1.5, 0.75)}}
    markdown = table_markdown(rows)
    assert markdown.splitlines()[0] == "| Method | 00 t_rel | 00 r_rel | mean t_rel | mean r_rel |"
    assert markdown.splitlines()[3] == "| Paper | 1.50 | 0.75 |  |  |"
    csv_lines = table_csv(rows, columns=["00"]).splitlines()
    assert csv_lines[0] == "Method,00 t_rel,00 r_rel" and csv_lines[2] == "Paper,1.5,0.75"
    assert float(csv_lines[1].split(",")[1]) == pytest.approx(row["00"][0])


def test_plots_write_png(tmp_path):
    gt = smooth_trajectory(600)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.05
    result = evaluate_sequence(gt, pred, alignment="none")
    paths = [
        plot_trajectories(tmp_path / "path.png", gt, {"DeepLO": pred}, plane="xy"),
        plot_errors_vs_length(tmp_path / "length.png", {"DeepLO": result.segments}),
        plot_frame_errors(
            tmp_path / "frames.png",
            {
                "ATE (m)": (result.frames, result.position_errors),
                "RPE (deg)": (result.frames[result.rpe.first], result.rpe.rotation),
            },
        ),
    ]
    for path in paths:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with pytest.raises(ValueError, match="plane"):
        plot_trajectories(tmp_path / "bad.png", gt, {}, plane="xw")


# --- refusals: what cannot be scored is not scored -------------------------------------------


def evaluate_cli(
    tmp_path: Path,
    prediction: np.ndarray,
    *extra: str,
    lines: list[str] | None = None,
    frames: np.ndarray | None = None,
):
    """`pipe evaluate` of one prediction (of ``frames``) of sequence 00 against `smooth_trajectory(300)`."""
    from click.testing import CliRunner

    from pipelines.cli import main

    (tmp_path / "gt").mkdir(exist_ok=True)
    (tmp_path / "pred").mkdir(exist_ok=True)
    write_kitti_poses(tmp_path / "gt" / "00.txt", smooth_trajectory(300))
    write_kitti_poses(tmp_path / "pred" / "00.txt", prediction, frames)
    if lines is not None:
        (tmp_path / "pred" / "00.txt").write_text("\n".join(lines) + "\n")
    args = [
        "evaluate",
        "--pred",
        tmp_path / "pred",
        "--data",
        tmp_path / "gt",
        "--sequences",
        "00",
        "--out",
        tmp_path / "e",
        *extra,
    ]
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(result) -> str:
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    return line


def test_a_prediction_with_other_frames_than_the_ground_truth_is_refused_unless_allow_partial(tmp_path):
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


def test_degenerate_alignments_are_refused():
    truth = smooth_trajectory(50)
    still = np.tile(np.eye(4), (50, 1, 1))
    with pytest.raises(ValueError, match="cannot align sim3: the prediction has 1 distinct position"):
        align_trajectory(still, truth, "sim3")
    two = still.copy()
    two[25:, 0, 3] = 1.0
    with pytest.raises(ValueError, match="cannot align se3: the ground truth has 2 distinct position"):
        align_trajectory(truth, two, "se3")
    aligned, _, _ = align_trajectory(
        still, truth, "se3"
    )  # a prediction standing still (the identity baseline) is placed
    np.testing.assert_allclose(aligned[:, :3, 3], np.broadcast_to(truth[:, :3, 3].mean(axis=0), (50, 3)), atol=1e-9)


def test_sim3_on_a_prediction_that_does_not_move_is_one_line_naming_the_file(tmp_path):
    line = refused(evaluate_cli(tmp_path, np.tile(np.eye(4), (300, 1, 1)), "--align", "sim3"))
    assert line.startswith(
        f"Error: {tmp_path / 'pred' / '00.txt'}: cannot align sim3: the prediction has 1 distinct position"
    )


def test_relative_error_legend_lies_outside_the_panels():
    """Fig. 7: the legend must not hide a method's boxes (it sat on the last method's before)."""
    from deeplo.evaluate.plots import relative_errors_figure
    from deeplo.evaluate.rpg import SubtrajectoryErrors

    rng = np.random.default_rng(0)
    errors = {
        method: {
            length: SubtrajectoryErrors(
                length,
                np.arange(20),
                np.arange(20) + 5,
                {"trans_perc": rng.uniform(0, 60, 20), "yaw": rng.uniform(0, 30, 20)},
            )
            for length in (8.0, 16.0, 24.0)
        }
        for method in ("StereoVO", "DeepLO-S", "Constant velocity")
    }
    assert_legend_beside_the_axes(relative_errors_figure(errors), list(errors))


def test_trajectory_legend_lies_beside_the_axes():
    """The top view's legend must not hide a path (with ten methods it covered a third of the traversal)."""
    from deeplo.evaluate.plots import trajectories_figure

    truth = np.tile(np.eye(4), (50, 1, 1))
    truth[:, 0, 3] = np.linspace(0.0, 250.0, 50)
    truth[:, 1, 3] = -(np.linspace(0.0, 100.0, 50) ** 2) / 100.0
    methods = {f"method {k}": truth for k in range(10)}
    assert_legend_beside_the_axes(trajectories_figure(truth, methods, "xy"), ["Ground truth", "Start", *methods])


def test_a_method_standing_still_is_a_marker_and_the_canvas_takes_the_paths_shape():
    from deeplo.evaluate.plots import trajectories_figure

    truth = smooth_trajectory(100)
    figure = trajectories_figure(truth, {"moving": truth, "still": np.tile(np.eye(4), (100, 1, 1))}, "xy")
    still = [line for line in figure.axes[0].get_lines() if line.get_label() == "still"][0]
    assert len(still.get_xdata()) == 1 and still.get_marker() not in ("None", "")
    width, height = figure.get_size_inches()
    assert height < width  # the path is wider than high: no half-empty square canvas


def test_short_sequences_plot_errors_over_fractions_of_their_length_and_no_pooled_copy(tmp_path):
    from deeplo.evaluate.methods import length_curves

    truth = smooth_trajectory(150)  # 150 m: of the devkit's lengths only 100 m fits
    pred = truth.copy()
    pred[:, :3, 3] *= 1.02
    evaluation = evaluate_sequence(truth, pred, alignment="none")
    assert list(evaluation.segments.by_length()) == [100.0]
    curves, note = length_curves({"DeepLO": evaluation})
    assert len(curves["DeepLO"].by_length()) == 5 and "10-50 % of the" in note and "only 100 m fits" in note
    result = evaluate_cli(tmp_path, smooth_trajectory(300))
    assert result.exit_code == 0, result.output
    assert (tmp_path / "e" / "errors_vs_length_00.png").is_file() and not (
        tmp_path / "e" / "errors_vs_length.png"
    ).exists()


def assert_legend_beside_the_axes(figure, labels: list[str]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(figure).get_renderer()
    figure.draw(renderer)
    legend = figure.legends[0].get_window_extent(renderer)
    assert [text.get_text() for text in figure.legends[0].get_texts()] == labels
    assert all(not legend.overlaps(axes.get_window_extent(renderer)) for axes in figure.axes)


def test_a_path_shorter_than_the_devkit_segments_says_why_t_rel_is_empty_and_gives_the_end_point_drift(tmp_path):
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
