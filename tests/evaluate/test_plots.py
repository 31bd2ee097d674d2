"""The evaluation's figures (`deeplo.evaluate.plots`): PNGs, legends beside the axes, a method standing still,
short sequences."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.evaluate.plots import plot_errors_vs_length, plot_frame_errors, plot_trajectories
from deeplo.evaluate.report import evaluate_sequence
from tests.helpers.evaluate import evaluate_cli, smooth_trajectory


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


def test_short_sequences_plot_errors_over_fractions_of_their_length_unpooled(tmp_path):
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
