"""The tutorial's metrics (deeplo.evaluate.rpg) and `pipe evaluate --protocol oxford`.

The reference numbers are uzh-rpg/rpg_trajectory_evaluation's outputs for a real EuRoC estimate
(tests/data/rpg-trajectory-evaluation-euroc-V1_02); the other tests use
trajectories whose errors are known in closed form.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from deeplo.evaluate.rpg import associate, evaluate_trajectory
from deeplo.evaluate.trajectory_io import read_tum_poses, write_tum_poses
from deeplo.geometry.se3 import pose_from_euler
from deeplo.synth.trajectory import vehicle_path
from pipelines.cli import main
from tests.helpers import reference_data

EUROC = "rpg-trajectory-evaluation-euroc-V1_02"


@pytest.fixture(scope="module")
def euroc() -> dict:
    folder = reference_data(EUROC)
    return {
        "estimate": read_tum_poses(folder / "stamped_traj_estimate.txt"),
        "truth": read_tum_poses(folder / "stamped_groundtruth.txt"),
        "expected": json.loads((folder / "expected.json").read_text()),
        "segments": json.loads((folder / "segments_se3.json").read_text()),
        "folder": folder,
    }


def assert_numbers(expected, actual, where: str = "") -> int:
    """Every number of ``expected`` (nested dicts / lists) is in ``actual`` to 1e-6 relative; returns how many."""
    if isinstance(expected, dict):
        return sum(assert_numbers(value, actual[key], f"{where}/{key}") for key, value in expected.items())
    if isinstance(expected, list):
        assert len(expected) == len(actual), where
        return sum(assert_numbers(e, a, f"{where}[{i}]") for i, (e, a) in enumerate(zip(expected, actual, strict=True)))
    assert actual == pytest.approx(expected, rel=1e-6, abs=1e-12), where
    return 1


# --- the reference numbers --------------------------------------------------------------------------


@pytest.mark.parametrize("case", [0, 1, 2], ids=["posyaw", "se3", "sim3"])
def test_reproduces_every_reference_number(euroc, case):
    expected = euroc["expected"]["cases"][case]
    result = evaluate_trajectory(
        *euroc["estimate"],
        *euroc["truth"],
        expected["align_type"],
        expected["align_num_frames"],
        max_difference=euroc["expected"]["parameters"]["assoc_max_diff_s"],
    ).to_dict()
    keys = (
        "absolute_errors",
        "relative_errors",
        "alignment",
        "align_type",
        "align_num_frames",
        "boxplot_percentages",
        "num_est_poses_file",
        "num_gt_poses_raw",
        "num_matched_poses",
        "subtraj_lengths_m",
        "traj_length_raw_gt_m",
        "traj_length_matched_gt_m",
    )
    count = sum(assert_numbers(expected[key], result[key], key) for key in keys if key != "align_type")
    assert result["align_type"] == expected["align_type"]
    for length, metrics in expected["boxplot_matplotlib_whis1.5"].items():  # quartiles and 1.5 IQR whiskers
        count += assert_numbers(metrics, result["relative_errors"][length], f"boxplot/{length}")
    assert count == 350  # every number of the case: 21 absolute, 210 relative, 90 box-plot, 29 others


def test_reproduces_the_reference_sub_trajectories(euroc):
    result = evaluate_trajectory(*euroc["estimate"], *euroc["truth"], "se3")
    for length, segments in euroc["segments"].items():
        errors = result.relative[float(length)]
        np.testing.assert_array_equal(errors.start, segments["start_idx"])
        np.testing.assert_array_equal(errors.end, segments["end_idx"])
        for theirs, ours in (
            ("trans_m", "trans"),
            ("trans_perc", "trans_perc"),
            ("yaw_deg", "yaw"),
            ("rot_deg", "rot"),
        ):
            np.testing.assert_allclose(errors.errors[ours], segments[theirs], rtol=1e-6)


def test_cli_reads_tum_files_and_writes_table_ii(euroc, tmp_path):
    folder, expected = euroc["folder"], euroc["expected"]["cases"][1]
    result = CliRunner().invoke(
        main,
        [
            "evaluate",
            "--protocol",
            "oxford",
            "--pred",
            str(folder / "stamped_traj_estimate.txt"),
            "--method",
            "VIO",
            "--data",
            str(folder / "stamped_groundtruth.txt"),
            "--sequences",
            "V1_02",
            "--out",
            str(tmp_path),
        ],
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    numbers = json.loads((tmp_path / "metrics.json").read_text())["traversals"]["V1_02"]["methods"]["VIO"]
    assert_numbers(expected["absolute_errors"], numbers["absolute_errors"])
    assert_numbers(expected["relative_errors"], numbers["relative_errors"])
    assert "| V1_02 |  | 0.06 |" in (tmp_path / "table.md").read_text()
    header, row = (tmp_path / "table.csv").read_text().splitlines()
    assert header == "Traversal,Type,VIO" and float(row.split(",")[2]) == pytest.approx(0.064920, abs=1e-6)
    rows = json.loads((tmp_path / "table.json").read_text())["rows"]
    assert rows[0]["ate_rmse_m"]["VIO"] == pytest.approx(expected["absolute_errors"]["trans_m"]["rmse"], rel=1e-9)
    for name in ("trajectories_V1_02.png", "relative_errors_V1_02.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- known answers -------------------------------------------------------------------------------


def straight_line(n: int = 400, step: float = 0.5, rate: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (s) and poses driving along x in ``step`` m steps, heading along x."""
    return 1_400_000_000.0 + np.arange(n) / rate, pose_from_euler(
        np.outer(np.arange(n) * step, [1.0, 0.0, 0.0]), np.zeros((n, 3))
    )


@pytest.mark.parametrize("alignment", ["none", "se3", "sim3", "posyaw"])
def test_perfect_estimate_scores_zero(alignment):
    truth = vehicle_path(600, seed=3, rate_hz=10.0)
    times = 100.0 + np.arange(600) / 10.0
    rows = np.arange(0, 600, 3)  # the estimate at a third of the rate, in another world frame
    world = (
        pose_from_euler([5.0, -3.0, 1.0], [0.0, 0.0, 0.7])
        if alignment == "posyaw"
        else pose_from_euler([5.0, -3.0, 1.0], [0.1, -0.2, 0.7])
    )
    estimate = np.linalg.inv(world) @ truth[rows] if alignment != "none" else truth[rows]
    result = evaluate_trajectory(times[rows], estimate, times, truth, alignment)
    assert len(result.times) == len(rows) and len(result.relative) == 5
    for name, values in result.absolute.items():
        np.testing.assert_allclose(values, 0.0, atol=1e-6, err_msg=name)
    for errors in result.relative.values():
        assert len(errors.start) > 10
        for name, values in errors.errors.items():
            np.testing.assert_allclose(values, 0.0, atol=1e-6, err_msg=name)


def test_constant_scale_error_gives_that_relative_error():
    times, truth = straight_line()  # 0.5 m steps
    estimate = truth.copy()
    estimate[:, :3, 3] *= 1.03  # every motion 3 % too long
    result = evaluate_trajectory(times, estimate, times, truth, "se3", lengths=[10.0, 50.0, 100.0])
    for length, errors in result.relative.items():
        travelled = truth[errors.end, 0, 3] - truth[errors.start, 0, 3]  # L, or a little less at the end
        assert np.sum(travelled == length) == 400 - length / 0.5 and np.all(travelled > 0.8 * length)
        np.testing.assert_allclose(errors.errors["trans"], 0.03 * travelled, rtol=1e-9)
        np.testing.assert_allclose(errors.errors["trans_perc"], 3.0 * travelled / length, rtol=1e-9)
        np.testing.assert_allclose(errors.errors["yaw"], 0.0, atol=1e-9)
        assert errors.statistics()["trans_perc"]["median"] == pytest.approx(3.0)
    sim3 = evaluate_trajectory(times, estimate, times, truth, "sim3", lengths=[10.0])  # its scale applies to them
    assert sim3.scale == pytest.approx(1 / 1.03) and sim3.ate == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(sim3.relative[10.0].errors["trans_perc"], 0.0, atol=1e-9)


def test_constant_yaw_rate_error_gives_that_heading_error():
    times, truth = straight_line()  # 5 m/s
    rate = np.radians(0.4)  # the estimate turns 0.4 deg/s while the truth drives straight
    heading = rate * (times - times[0])
    steps = 0.5 * np.column_stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)])
    positions = np.concatenate([[np.zeros(3)], np.cumsum(steps[:-1], axis=0)])
    estimate = pose_from_euler(positions, np.column_stack([np.zeros_like(heading), np.zeros_like(heading), heading]))
    result = evaluate_trajectory(times, estimate, times, truth, "se3", lengths=[10.0, 20.0, 40.0])
    for length, errors in result.relative.items():
        seconds = times[errors.end] - times[errors.start]  # L / 5 m/s, or a little less at the end
        assert np.sum(np.isclose(seconds, length / 5.0)) == 400 - length / 0.5
        np.testing.assert_allclose(errors.errors["yaw"], 0.4 * seconds, rtol=1e-9)  # deg: rate x duration
        np.testing.assert_allclose(errors.errors["rot"], 0.4 * seconds, rtol=1e-9)
        np.testing.assert_allclose(errors.errors["gravity"], 0.0, atol=1e-9)


# --- association ---------------------------------------------------------------------------------


def reference_associate(first, second, offset, max_difference):
    """The reference's associate, as it is written (all pairs, closest first)."""
    pairs = sorted(
        (abs(a - (b + offset)), i, j)
        for i, a in enumerate(first)
        for j, b in enumerate(second)
        if abs(a - (b + offset)) < max_difference
    )
    free_first, free_second, matches = set(range(len(first))), set(range(len(second))), []
    for _, i, j in pairs:
        if i in free_first and j in free_second:
            free_first.remove(i)
            free_second.remove(j)
            matches.append((i, j))
    return sorted(matches)


@pytest.mark.parametrize("offset", [0.0, 0.25])
def test_association_matches_the_reference_at_other_rates(offset):
    rng = np.random.default_rng(1)
    truth = np.sort(rng.uniform(0.0, 10.0, 300))  # irregular ~30 Hz
    estimate = np.sort(rng.uniform(0.0, 10.0, 160)) + offset  # ~16 Hz, several near one truth stamp
    rows, truth_rows = associate(estimate, truth, offset, 0.02)
    assert len(rows) > 50
    assert list(zip(rows.tolist(), truth_rows.tolist(), strict=True)) == reference_associate(
        estimate, truth, offset, 0.02
    )


def test_estimate_at_another_rate_is_matched_to_its_own_poses():
    truth = vehicle_path(1000, seed=4, rate_hz=100.0)  # 100 Hz
    times = 50.0 + np.arange(1000) / 100.0
    rows = np.arange(3, 1000, 6)  # ~16.7 Hz, stamps jittered by up to 2 ms
    jitter = np.random.default_rng(2).uniform(-0.002, 0.002, len(rows))
    result = evaluate_trajectory(times[rows] + jitter, truth[rows], times, truth, "se3")
    np.testing.assert_array_equal(result.ground_truth, truth[rows])
    assert result.ate == pytest.approx(0.0, abs=1e-9)
    shifted = evaluate_trajectory(times[rows] + 3.0, truth[rows], times, truth, "se3", offset=3.0)  # another clock
    assert shifted.ate == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="match a ground-truth stamp"):
        evaluate_trajectory(times[rows] + 30.0, truth[rows], times, truth, "se3")


def test_alignment_on_the_first_frames_only():
    times, truth = straight_line()[0], vehicle_path(400, seed=5)
    estimate = truth.copy()
    estimate[200:, :3, 3] += [0.0, 2.0, 0.0]  # a jump half-way: aligning on the first half leaves it whole
    first_half = evaluate_trajectory(times, estimate, times, truth, "se3", align_frames=200)
    np.testing.assert_allclose(first_half.absolute["trans_m"][:200], 0.0, atol=1e-9)
    np.testing.assert_allclose(first_half.absolute["trans_m"][200:], 2.0, atol=1e-9)
    assert evaluate_trajectory(times, estimate, times, truth, "se3").absolute["trans_m"][0] > 0.5


# --- files and the command line ---------------------------------------------------------------------


def test_tum_round_trip_and_bad_lines(tmp_path):
    times, poses = straight_line(20)
    write_tum_poses(tmp_path / "a.tum", poses, times)
    text = "# time x y z qx qy qz qw\n" + (tmp_path / "a.tum").read_text()
    (tmp_path / "b.tum").write_text(text)
    back_times, back = read_tum_poses(tmp_path / "b.tum")
    np.testing.assert_allclose(back_times, times, atol=1e-6)
    np.testing.assert_allclose(back, poses, atol=1e-12)
    lines = text.splitlines()
    lines[3] = lines[3].rsplit(" ", 1)[0]  # 7 numbers on line 4
    (tmp_path / "bad.tum").write_text("\n".join(lines) + "\n")
    result = CliRunner().invoke(
        main,
        [
            "evaluate",
            "--protocol",
            "oxford",
            "--pred",
            str(tmp_path / "bad.tum"),
            "--data",
            str(tmp_path / "a.tum"),
            "--out",
            str(tmp_path / "eval"),
        ],
    )
    assert result.exit_code == 1 and result.output.startswith(f"Error: {tmp_path / 'bad.tum'}:4: expected 8 numbers")
    assert len(result.output.strip().splitlines()) == 1
