"""Submaps (`deeplo.io.submaps`) against analytic trajectories: the SDK's laser chain, the plan's spacing, a
block's reads, a planar wall end to end."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert, pose_from_euler, transform_points
from deeplo.io.formats import robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT, SubmapParams, assemble_submap, iter_submaps, plan_submaps
from tests.helpers.robotcar import INS, LMS_FRONT, ORIGIN, T0, ins_samples, sdk_se3, straight, winding


def test_submap_laser_chain_matches_sdk_formula():
    times, ins_poses = ins_samples(straight, 3.0)
    xyz, rpy = straight((times - T0) / 1e6)
    T_vehicle_ins, T_vehicle_laser = robotcar.load_extrinsics("ins"), robotcar.load_extrinsics("lms_front")
    params = SubmapParams(half_length=5.0, min_scan_spacing=0.0)
    plan = plan_submaps(times, PoseInterpolator(times, ins_poses), T_vehicle_ins, T_vehicle_laser, params)
    point = np.array([[3.0, -1.0, 0.0]])
    submap = assemble_submap(plan, len(plan) // 2, lambda index: point)
    G_ins_laser = np.linalg.solve(sdk_se3(*INS), sdk_se3(*LMS_FRONT))  # the SDK's G_posesource_laser
    scans = range(plan.scan_start[submap.index], plan.scan_stop[submap.index])
    expected = [(sdk_se3(*xyz[j], *rpy[j]) @ G_ins_laser @ [3.0, -1.0, 0.0, 1.0])[:3] for j in scans]
    np.testing.assert_allclose(transform_points(submap.pose, submap.points), expected, atol=1e-6)


@pytest.fixture(scope="module")
def long_road():
    """6 km of winding road at 5 m/s: INS and scans at 50 Hz, scans 7 ms after INS rows."""
    times, poses = ins_samples(winding, 1200.0)
    return times[:-1] + 7_000, PoseInterpolator(times, poses)


def test_plan_spacing_follows_truncated_normal(long_road):
    scan_times, ins = long_road
    params = SubmapParams(min_scan_spacing=0.0, seed=3)
    T_vehicle_ins, T_vehicle_laser = robotcar.load_extrinsics("ins"), robotcar.load_extrinsics("lms_front")
    plan = plan_submaps(scan_times, ins, T_vehicle_ins, T_vehicle_laser, params)
    s = plan.path_length
    spacing = np.diff(s[plan.centre_scan])
    distribution = params.spacing_distribution()
    assert len(plan) > 3500
    assert spacing.min() >= 1.0 - 1e-9 and spacing.max() <= 2.0 + 1e-9
    assert abs(spacing.mean() - distribution.mean()) < 0.02
    assert abs(spacing.std() - distribution.std()) < 0.02
    centre_s = s[plan.centre_scan]
    assert centre_s[0] >= 40.0 and centre_s[-1] <= s[-1] - 40.0
    assert np.all(s[plan.scan_start] >= centre_s - 40.0) and np.all(s[plan.scan_start - 1] < centre_s - 40.0)
    assert np.all(s[plan.scan_stop - 1] <= centre_s + 40.0) and np.all(s[plan.scan_stop] > centre_s + 40.0)

    again = plan_submaps(scan_times, ins, T_vehicle_ins, T_vehicle_laser, params)
    np.testing.assert_array_equal(again.centre_scan, plan.centre_scan)
    np.testing.assert_array_equal(again.scan_start, plan.scan_start)
    reseeded = SubmapParams(min_scan_spacing=0.0, seed=4)
    other = plan_submaps(scan_times, ins, T_vehicle_ins, T_vehicle_laser, reseeded)
    assert not np.array_equal(other.centre_scan[:100], plan.centre_scan[:100])

    interpolated = ins(plan.centre_times)
    np.testing.assert_allclose(
        plan.centre_poses, interpolated.poses @ invert(T_vehicle_ins) @ T_VEHICLE_ROBOT, atol=1e-9
    )
    truth = pose_from_euler(*winding((plan.centre_times - T0) / 1e6)) @ invert(T_vehicle_ins) @ T_VEHICLE_ROBOT
    assert np.abs(plan.centre_poses[:, :3, 3] - truth[:, :3, 3]).max() < 1e-3


def test_block_reads_each_scan_once_and_matches_single_submaps():
    times, poses = ins_samples(straight, 12.0)
    scan_times = times[:-1] + 7_000
    plan = plan_submaps(
        scan_times,
        PoseInterpolator(times, poses),
        robotcar.load_extrinsics("ins"),
        robotcar.load_extrinsics("lms_front"),
        SubmapParams(half_length=20.0),
    )
    reads = Counter()

    def loader(index: int) -> np.ndarray:
        reads[index] += 1
        return np.array([[index * 0.01, 1.0, 0.0], [2.0, -index * 0.01, 0.0]])

    start, stop = 5, 21
    block = list(iter_submaps(plan, loader, start, stop))
    needed = [j for j in range(plan.scan_start[start], plan.scan_stop[stop - 1]) if plan.scan_used[j]]
    assert [submap.index for submap in block] == list(range(start, stop))
    assert sorted(reads) == needed and set(reads.values()) == {1}
    for submap in block[::5]:
        single = assemble_submap(plan, submap.index, loader)
        np.testing.assert_allclose(submap.points, single.points, atol=1e-5)  # float32, other local frames
        np.testing.assert_array_equal(submap.pose, plan.centre_poses[submap.index])


WALL_EASTING = ORIGIN[1] + 5.0  # a wall 5 m to the right of a northbound car
NOISE = 0.005


def simulate_lms(T_world_laser: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A 2-D LMS (270 deg, 0.5 deg steps, 50 m) seeing only the wall; (N, 2) laser-frame points."""
    theta = np.radians(np.arange(-135.0, 135.25, 0.5))
    beams = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    east = beams @ T_world_laser[1, :3]
    with np.errstate(divide="ignore"):
        ranges = (WALL_EASTING - T_world_laser[1, 3]) / east
    hit = (ranges > 0.5) & (ranges < 50.0)
    ranges = ranges[hit] + rng.normal(0.0, NOISE, hit.sum())
    return ranges[:, None] * beams[hit, :2]


def write_wall_traversal(root: Path) -> None:
    """A RobotCar-format traversal: INS 50 Hz, lms_front 50 Hz (3 ms after INS rows) seeing the wall."""
    times, _ = ins_samples(straight, 8.0)
    xyz, rpy = straight((times - T0) / 1e6)
    (root / "gps").mkdir(parents=True)
    status = np.array(["INS_SOLUTION_GOOD"] * len(times))
    robotcar.write_ins(root / "gps" / "ins.csv", robotcar.InsData(times, xyz, rpy, status))
    scan_times = times[:-1] + 3_000
    robotcar.write_timestamps(root / "lms_front.timestamps", scan_times)
    (root / "lms_front").mkdir()
    T_ins_laser = invert(robotcar.load_extrinsics("ins")) @ robotcar.load_extrinsics("lms_front")
    true_ins = pose_from_euler(*straight((scan_times - T0) / 1e6))
    rng = np.random.default_rng(1)
    for t, T_world_ins in zip(scan_times, true_ins, strict=True):
        xy = simulate_lms(T_world_ins @ T_ins_laser, rng)
        robotcar.write_scan(root / "lms_front" / f"{t}.bin", xy, np.full(len(xy), 100.0))


def test_assembled_wall_submap_is_planar(tmp_path: Path):
    write_wall_traversal(tmp_path / "2014-05-14-13-50-20")
    traversal = robotcar.Traversal(tmp_path / "2014-05-14-13-50-20")
    scan_times, ins = traversal.timestamps("lms_front"), traversal.ins()
    plan = plan_submaps(
        scan_times,
        PoseInterpolator(ins.timestamps, ins.poses(), ins.status),
        robotcar.load_extrinsics("ins"),
        robotcar.load_extrinsics("lms_front"),
        SubmapParams(half_length=20.0),
    )
    submap = assemble_submap(plan, len(plan) // 2, traversal.scan_loader("lms_front", scan_times))
    points = submap.points
    assert len(points) > 10_000 and np.ptp(points[:, 0]) > 35.0
    centred = points - points.mean(axis=0)
    _, singular, axes = np.linalg.svd(centred, full_matrices=False)
    assert singular[-1] / np.sqrt(len(points)) < 1.5 * NOISE
    np.testing.assert_allclose(np.abs(axes[-1] @ submap.pose[:3, :3].T), [0, 1, 0], atol=1e-3)
    world = transform_points(submap.pose, points)
    assert np.abs(world[:, 1] - WALL_EASTING).max() < 6 * NOISE
