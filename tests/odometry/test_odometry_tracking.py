"""`Odometry` keeps track where the previous motion is a bad guess: scans far apart, stops, corners; and says where it
was unsure (`Odometry.flags`, ``<seq>.flags.csv``)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from deeplo import Odometry
from deeplo.geometry.se3 import invert, relative
from deeplo.io.formats import kitti
from deeplo.odometry.odometry import FLAGS
from deeplo.synth.manoeuvres import manoeuvre_scans
from pipelines.cli import main
from tests.helpers import shared_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)

REAL_FAR = "kitti-odometry-seq00-frames000011-000060"


def per_pair_error(poses: np.ndarray, truth: np.ndarray) -> float:
    """Mean translation error (m) of consecutive relative poses."""
    difference = invert(relative(truth[:-1], truth[1:])) @ relative(poses[:-1], poses[1:])
    return float(np.linalg.norm(difference[:, :3, 3], axis=1).mean())


def registered(scans: list[np.ndarray], times: np.ndarray, **options) -> Odometry:
    odometry = Odometry(**options)
    for scan, time in zip(scans, times, strict=True):
        odometry.register_frame(scan[:, :3], float(time))
    return odometry


@pytest.fixture(scope="module")
def real_far_apart() -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Real KITTI 00 scans 11-60 as `pipe odometry` reads them, their timestamps and Velodyne-frame truth."""
    sequence = kitti.open_sequence(shared_dataset(REAL_FAR), "00")
    scans = [kitti.correct_elevation(kitti.read_scan(path).points) for path in sequence.scan_paths]
    return scans, sequence.timestamps, sequence.poses_velo


@pytest.mark.parametrize("every", [3, 4])
def test_the_defaults_keep_track_of_real_scans_taken_every_kth(real_far_apart, every):
    """2.5 and 3.4 m a pair: the first pair, started from no motion, is beyond the refinement's reach (without the
    re-try 1.0 and 3.0 m a pair); measured 5.1 and 6.7 cm (KISS-ICP 5.8 and 30 cm on the same scans)."""
    scans, times, truth = (values[::every] for values in real_far_apart)
    odometry = registered(scans, times)
    assert per_pair_error(odometry.poses, truth) < 0.10
    assert odometry.flags["retried"] == [1], odometry.flags  # the first pair, and only it


@pytest.mark.parametrize(("case", "every"), [("stop", 3), ("corner", 4)])
def test_the_defaults_keep_track_through_a_stop_and_a_corner_taken_at_speed(case, every):
    """A stop from 10 m/s at 5 m/s^2 and a 90 deg corner at 8 m/s, every 3rd / 4th scan: the previous motion is metres
    or 20 deg off (without the re-try 38 and 100 cm a pair); measured 0.2 and 0.4 cm."""
    scans, truth = manoeuvre_scans(case, 60, seed=5, step=every)
    odometry = registered(scans, np.arange(len(scans)) * 0.1 * every)
    assert per_pair_error(odometry.poses, truth) < 0.02
    assert odometry.flags["retried"] and not odometry.anomalies["still"], (odometry.flags, odometry.anomalies)


def road_scan(rng: np.random.Generator) -> np.ndarray:
    """A scan of a level road alone, 1 cm of range noise: nothing pins the forward motion or the turn down."""
    elevation = np.radians(np.linspace(-24.0, -2.0, 45))[:, None]
    azimuth = np.radians(np.arange(0.0, 360.0, 0.4))[None, :]
    direction = np.stack(
        np.broadcast_arrays(
            np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)
        ),
        axis=-1,
    ).reshape(-1, 3)
    ranges = -1.73 / direction[:, 2] + rng.normal(0.0, 0.01, len(direction))
    return (direction * ranges[:, None])[ranges < 60.0].astype(np.float32)


def test_a_registration_that_nothing_constrains_is_flagged_weak_and_re_tried():
    rng = np.random.default_rng(0)
    odometry = registered([road_scan(rng) for _ in range(3)], np.arange(3) * 0.1)
    assert odometry.flags == {"retried": [1, 2], "weak": [1, 2], "residual_high": []}
    assert all(check.constraint < 0.01 for check in odometry.checks.values())


def test_the_flags_side_file_lists_every_scan_and_the_summary_counts_it(real_far_apart, tmp_path):
    from deeplo.io.formats.kitti_subset import link_frames

    root = link_frames([shared_dataset(REAL_FAR)], "00", range(11, 61, 4), tmp_path / "dataset")
    result = CliRunner().invoke(
        main, ["odometry", "--root", str(root), "--sequences", "00", "--out", str(tmp_path / "out")]
    )
    assert result.exit_code == 0, result.output
    assert (
        "odometry: 00: unsure: 1 re-tried (frame 15); 0 poorly constrained; 0 high residual -> 00.flags.csv"
        in result.output
    )
    assert "scan on average, 1 re-tried, 0 poorly constrained, 0 high residual (" in result.output
    lines = (tmp_path / "out" / "00.flags.csv").read_text().splitlines()
    assert lines[0] == "frame,start,retried,weak,residual_high,residual_m,inliers,constraint"
    rows = [line.split(",") for line in lines[1:]]
    assert [int(row[0]) for row in rows] == list(range(11, 61, 4)) and rows[0][1:] == ["first"] + [""] * 6
    assert rows[1][:5] == ["15", "alignment", "1", "0", "0"]  # the first pair: no motion to start from
    assert all(row[1] == "velocity" and row[2:5] == ["0", "0", "0"] for row in rows[2:])
    assert all(
        0.01 < float(row[5]) < 0.06 and 0.3 < float(row[6]) <= 1 and 0.05 < float(row[7]) < 1 for row in rows[1:]
    )
    assert FLAGS == ("retried", "weak", "residual_high")
