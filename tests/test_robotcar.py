"""RobotCar readers, INS pose interpolation and submap building, against analytic trajectories."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert, pose_from_euler, transform_points
from deeplo.io.formats import robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT, SubmapParams, assemble_submap, iter_submaps, plan_submaps

T0 = 1_400_075_815_000_000  # UNIX microseconds
ORIGIN = np.array([5_735_000.0, 620_000.0, -100.0])  # UTM-like northing, easting, down
LMS_FRONT = (1.7589, 0.2268, 1.0411, -0.0437, -1.4572, 0.0356)  # SDK extrinsics/lms_front.txt
INS = (-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050)  # SDK extrinsics/ins.txt


def sdk_se3(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """The SDK's build_se3_transform, written out: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos([roll, pitch, yaw]), np.sin([roll, pitch, yaw])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx
    pose[:3, 3] = x, y, z
    return pose


def circle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """10 m/s on a 50 m circle, heading along it (yaw wraps at +-pi), with pitch, roll and height waves."""
    w = 0.2
    xyz = ORIGIN + np.stack([50 * np.cos(w * t), 50 * np.sin(w * t), 0.5 * np.sin(0.2 * t)], axis=1)
    yaw = np.angle(np.exp(1j * (w * t + np.pi / 2)))
    rpy = np.stack([np.radians(2) * np.sin(0.3 * t), np.radians(3) * np.sin(0.5 * t), yaw], axis=1)
    return xyz, rpy


def straight(t: np.ndarray, speed: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Northwards at constant speed with rocking roll, pitch and yaw."""
    xyz = ORIGIN + np.stack([speed * t, np.zeros_like(t), 0.1 * np.sin(t)], axis=1)
    rpy = np.radians(np.stack([1.0 * np.sin(0.7 * t), 1.5 * np.sin(0.5 * t), 2.0 * np.sin(0.3 * t)], axis=1))
    return xyz, rpy


def winding(t: np.ndarray, speed: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """A long sinusoidal road (path length > chord), flat."""
    x = speed * t
    xyz = ORIGIN + np.stack([x, 30 * np.sin(x / 200), np.zeros_like(t)], axis=1)
    rpy = np.stack([np.zeros_like(t), np.zeros_like(t), np.arctan(0.15 * np.cos(x / 200))], axis=1)
    return xyz, rpy


def ins_samples(trajectory, seconds: float, rate: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """INS times (us) and poses T_world_ins sampled from an analytic trajectory."""
    times = T0 + np.arange(0, int(seconds * 1e6) + 1, int(1e6 / rate), dtype=np.int64)
    return times, pose_from_euler(*trajectory((times - T0) / 1e6))


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    relative = np.swapaxes(a[:, :3, :3], 1, 2) @ b[:, :3, :3]
    return np.degrees(Rotation.from_matrix(relative).magnitude())


# ---------------------------------------------------------------------------- interpolation
def test_interpolation_matches_analytic_circle():
    times, poses = ins_samples(circle, 40.0)  # more than a full turn: yaw crosses +-pi
    queries = np.sort(np.random.default_rng(0).integers(times[0], times[-1], 5000))
    result = PoseInterpolator(times, poses)(queries)
    truth = pose_from_euler(*circle((queries - T0) / 1e6))
    assert result.valid.all() and result.poses.shape == (5000, 4, 4)
    assert np.linalg.norm(result.poses[:, :3, 3] - truth[:, :3, 3], axis=1).max() < 1e-3
    assert rotation_error_deg(result.poses, truth).max() < 0.01


def test_interpolation_exact_at_samples_and_inputs_unchanged():
    times, poses = ins_samples(circle, 10.0)
    status = np.array(["INS_SOLUTION_GOOD"] * len(times))
    inputs = times.copy(), poses.copy(), status.copy()
    interpolator = PoseInterpolator(times, poses, status)
    requested = [int(t) for t in times[::7]] + [int(times[-1])]
    requested_copy = list(requested)
    result = interpolator(requested)
    assert requested == requested_copy
    for array, copy in zip((times, poses, status), inputs, strict=True):
        np.testing.assert_array_equal(array, copy)
    expected = np.concatenate([poses[::7], poses[-1:]])
    np.testing.assert_array_equal(result.poses[:, :3, 3], expected[:, :3, 3])
    np.testing.assert_allclose(result.poses[:, :3, :3], expected[:, :3, :3], atol=1e-12)


def test_invalid_times_outside_gap_and_bad_status():
    times, poses = ins_samples(straight, 10.0)  # 50 Hz: 20 ms apart
    keep = np.ones(len(times), dtype=bool)
    keep[100:110] = False  # a 220 ms gap between rows 99 and 110
    status = np.array(["INS_SOLUTION_GOOD"] * keep.sum(), dtype=object)
    status[300] = "INS_BAD_GPS_AGREEMENT"
    good_row = times[keep][299]
    interpolator = PoseInterpolator(times[keep], poses[keep], status, max_gap_us=100_000)
    queries = np.array(
        [
            times[0] - 1,
            times[-1] + 1,
            times[105],
            times[99],
            times[110],
            good_row,
            good_row + 5_000,
            good_row + 25_000,
            times[50] + 10_000,
        ]
    )
    result = interpolator(queries)
    np.testing.assert_array_equal(result.outside, [1, 1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(result.gap, [0, 0, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(result.bad_status, [0, 0, 0, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(result.valid, [0, 0, 0, 1, 1, 1, 0, 0, 1])
    assert result.counts == {"valid": 4, "outside": 2, "gap": 1, "bad_status": 2}
    assert result.poses.shape == (4, 4, 4) and np.isfinite(result.poses).all()
    nan_query = interpolator(np.array([np.nan, float(times[50])]))
    np.testing.assert_array_equal(nan_query.valid, [False, True])
    assert np.isfinite(nan_query.poses).all()
    lenient = PoseInterpolator(
        times[keep],
        poses[keep],
        status,
        max_gap_us=300_000,
        good_statuses={"INS_SOLUTION_GOOD", "INS_BAD_GPS_AGREEMENT"},
    )
    assert lenient(queries).counts["valid"] == 7


# ------------------------------------------------------------------------------- extrinsics
def test_extrinsics_follow_sdk_formula(tmp_path: Path):
    np.testing.assert_allclose(robotcar.load_extrinsics("lms_front"), sdk_se3(*LMS_FRONT), atol=1e-12)
    np.testing.assert_allclose(robotcar.load_extrinsics("ins"), sdk_se3(*INS), atol=1e-12)
    (tmp_path / "lms_front.txt").write_text("1 2 3 0 0 1.5707963267948966\n")
    override = robotcar.load_extrinsics("lms_front", tmp_path)
    np.testing.assert_allclose(transform_points(override, np.array([[1.0, 0, 0]])), [[1, 3, 3]], atol=1e-12)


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


# ---------------------------------------------------------------------------------- readers
def test_scan_layout_and_roundtrips(tmp_path: Path):
    records = np.array([[1.0, 2.0, 10.0], [3.0, 4.0, 20.0], [5.0, 6.0, 30.0]])
    records.astype("<f8").tofile(tmp_path / "scan.bin")  # SDK: flat, reshape (N, 3), transpose
    points, reflectance = robotcar.read_scan(tmp_path / "scan.bin")
    np.testing.assert_array_equal(points, [[1, 2, 0], [3, 4, 0], [5, 6, 0]])
    np.testing.assert_array_equal(reflectance, [10, 20, 30])
    robotcar.write_scan(tmp_path / "copy.bin", points, reflectance)
    assert (tmp_path / "copy.bin").read_bytes() == (tmp_path / "scan.bin").read_bytes()

    times, poses = ins_samples(circle, 1.0)
    xyz, rpy = circle((times - T0) / 1e6)
    ins = robotcar.InsData(times, xyz, rpy, np.array(["INS_SOLUTION_GOOD"] * len(times)))
    robotcar.write_ins(tmp_path / "ins.csv", ins)
    back = robotcar.read_ins(tmp_path / "ins.csv")
    for name in ("timestamps", "xyz", "rpy", "status"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ins, name))
    np.testing.assert_allclose(back.poses(), poses, atol=1e-12)
    robotcar.write_timestamps(tmp_path / "lms_front.timestamps", times)
    np.testing.assert_array_equal(robotcar.read_timestamps(tmp_path / "lms_front.timestamps"), times)


HEADER = ",".join(robotcar.INS_COLUMNS)


def ins_row(t: int, northing: str = "5735000.0") -> str:
    return f"{t},INS_SOLUTION_GOOD,51.7,-1.2,100,{northing},620000.0,-100,30U,0,0,0,0.01,0.02,1.5"


VO_HEADER = ",".join(robotcar.VO_COLUMNS)


def vo_row(source: int, destination: int, x: str = "0.9") -> str:
    return f"{source},{destination},{x},0.01,-0.002,0.001,0.002,0.03"


BAD_INPUTS = {
    "size": ("scan.bin", b"\0" * 100, robotcar.read_scan, None),
    "short_row": ("ins.csv", f"{HEADER}\n{ins_row(1)}\n2,INS_SOLUTION_GOOD,51.7\n", robotcar.read_ins, 3),
    "malformed_row": ("ins.csv", f"{HEADER}\n{ins_row(1, 'north')}\n", robotcar.read_ins, 2),
    "nan_value": ("ins.csv", f"{HEADER}\n{ins_row(1, 'nan')}\n", robotcar.read_ins, 2),
    "missing_column": ("ins.csv", HEADER.replace(",yaw", "") + "\n", robotcar.read_ins, 1),
    "ins_order": ("ins.csv", f"{HEADER}\n{ins_row(1)}\n{ins_row(3)}\n{ins_row(2)}\n", robotcar.read_ins, 4),
    "scan_order": ("lms_front.timestamps", "10 1\n20 1\n20 1\n", robotcar.read_timestamps, 3),
    "bad_timestamp": ("lms_front.timestamps", "10 1\n2e7 1\n", robotcar.read_timestamps, 2),
    "extrinsics": ("lms_front.txt", "1 2 3 0 0\n", robotcar.read_extrinsics, 1),
    "vo_malformed_row": ("vo.csv", f"{VO_HEADER}\n{vo_row(2, 1)}\n{vo_row(3, 2, 'fast')}\n", robotcar.read_vo, 3),
    "vo_short_row": ("vo.csv", f"{VO_HEADER}\n{vo_row(2, 1)}\n3,2,0.5,0,0\n", robotcar.read_vo, 3),
    "vo_nan": ("vo.csv", f"{VO_HEADER}\n{vo_row(2, 1, 'nan')}\n", robotcar.read_vo, 2),
    "vo_header": ("vo.csv", "source_timestamp,x,y,z,roll,pitch,yaw\n", robotcar.read_vo, 1),
    "vo_order": ("vo.csv", f"{VO_HEADER}\n{vo_row(2, 1)}\n{vo_row(4, 2)}\n{vo_row(3, 2)}\n", robotcar.read_vo, 4),
    "vo_backwards": ("vo.csv", f"{VO_HEADER}\n{vo_row(2, 3)}\n", robotcar.read_vo, 2),
}


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_inputs_give_one_line_error_naming_the_file(tmp_path: Path, case: str):
    name, content, reader, line = BAD_INPUTS[case]
    path = tmp_path / name
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ValueError) as error:
        reader(path)
    message = str(error.value)
    assert message.startswith(f"{path}:{line}: " if line else f"{path}: ") and "\n" not in message


def test_vo_chains_as_the_sdk_and_interpolates_without_extrapolating(tmp_path: Path):
    rng = np.random.default_rng(3)
    times = T0 + np.cumsum(rng.integers(60_000, 65_000, 41))  # ~16 Hz stereo frames
    xyzrpy = np.column_stack([rng.uniform(0.5, 1.0, 40), rng.normal(0, 0.02, (40, 2)), rng.normal(0, 0.01, (40, 3))])
    vo = robotcar.VoData(times[1:], times[:-1], xyzrpy[:, :3], xyzrpy[:, 3:])
    robotcar.write_vo(tmp_path / "vo" / "vo.csv", vo)
    assert (tmp_path / "vo" / "vo.csv").read_text().splitlines()[0] == VO_HEADER
    chain_times, poses = robotcar.read_vo(tmp_path / "vo" / "vo.csv").chain()
    expected = [np.eye(4)]
    for row in xyzrpy:  # the SDK: abs_pose = abs_poses[-1] * build_se3_transform(xyzrpy)
        expected.append(expected[-1] @ sdk_se3(*row))
    np.testing.assert_array_equal(chain_times, times)
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    middle = (times[10] + times[11]) // 2
    query = vo.poses_at(np.array([times[0] - 1, times[0], times[10], middle, times[-1], times[-1] + 1]))
    np.testing.assert_array_equal(query.valid, [False, True, True, True, True, False])
    np.testing.assert_allclose(query.poses[[0, 1, 3]], np.array(expected)[[0, 10, 40]], atol=1e-12)
    halfway = (middle - times[10]) / (times[11] - times[10])
    np.testing.assert_allclose(
        query.poses[2][:3, 3], (1 - halfway) * expected[10][:3, 3] + halfway * expected[11][:3, 3]
    )


# --------------------------------------------------------------------------------- planning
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


# ------------------------------------------------------------------------- planar wall, end to end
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
