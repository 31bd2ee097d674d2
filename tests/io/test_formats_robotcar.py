"""The RobotCar readers (`deeplo.io.formats.robotcar`): extrinsics and VO as the SDK computes them, scans,
INS and timestamps round trips, bad input in one line naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from deeplo.geometry.se3 import transform_points
from deeplo.io.formats import robotcar
from tests.helpers.robotcar import INS, LMS_FRONT, T0, circle, ins_samples, sdk_se3


def test_extrinsics_follow_sdk_formula(tmp_path: Path):
    np.testing.assert_allclose(robotcar.load_extrinsics("lms_front"), sdk_se3(*LMS_FRONT), atol=1e-12)
    np.testing.assert_allclose(robotcar.load_extrinsics("ins"), sdk_se3(*INS), atol=1e-12)
    (tmp_path / "lms_front.txt").write_text("1 2 3 0 0 1.5707963267948966\n")
    override = robotcar.load_extrinsics("lms_front", tmp_path)
    np.testing.assert_allclose(transform_points(override, np.array([[1.0, 0, 0]])), [[1, 3, 3]], atol=1e-12)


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
