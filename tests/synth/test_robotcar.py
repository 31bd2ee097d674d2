"""The generated RobotCar traversal (`deeplo.synth.robotcar`): native files, INS and VO as noisy truth,
deterministic per seed."""

from __future__ import annotations

import numpy as np

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert
from deeplo.io.formats import robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT
from deeplo.synth import robotcar as synth
from tests.helpers import tree_digest
from tests.helpers.robotcar import NAME


def test_generated_traversal_is_native_and_deterministic(generated, tmp_path):
    folder = generated.path
    header = (folder / "gps" / "ins.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == robotcar.INS_COLUMNS
    ins = robotcar.read_ins(folder / "gps" / "ins.csv")
    scan_times = robotcar.read_timestamps(folder / "lms_front.timestamps")
    assert set(np.diff(ins.timestamps)) == {20_000} and set(ins.status) == {"INS_SOLUTION_GOOD"}  # 50 Hz
    assert np.all((np.diff(scan_times) > 15_000) & (np.diff(scan_times) < 25_000))  # 50 Hz, between INS rows
    assert ins.timestamps[0] < scan_times[0] and scan_times[-1] < ins.timestamps[-1]
    assert scan_times[0] // 1_000_000 == 1_400_075_420  # the traversal's name as UNIX time
    points, reflectance = robotcar.read_scan(folder / "lms_front" / f"{scan_times[len(scan_times) // 2]}.bin")
    assert 200 < len(points) <= 541 and np.all(points[:, 2] == 0) and np.all(reflectance >= 0)
    assert np.all(np.linalg.norm(points, axis=1) < synth.MAX_RANGE)
    # the INS is the truth plus noise: millimetres of jitter, centimetres of drift
    T_world_ins = generated.poses @ T_VEHICLE_ROBOT @ robotcar.load_extrinsics("ins")
    truth = PoseInterpolator(scan_times, T_world_ins)(ins.timestamps[1:-1]).poses[:, :3, 3]
    error = np.linalg.norm(ins.xyz[1:-1] - truth, axis=1)
    assert 1e-3 < np.median(error) and error.max() < 0.3

    # stereo VO at the camera's own ~16 Hz, chained rows, drifting by a few per cent of the distance
    vo = robotcar.read_vo(folder / "vo" / "vo.csv")
    assert np.all((np.diff(vo.source) > 61_000) & (np.diff(vo.source) < 64_000))
    np.testing.assert_array_equal(vo.destination[1:], vo.source[:-1])
    assert ins.timestamps[0] < vo.destination[0] and vo.source[-1] < ins.timestamps[-1]
    times, chained = vo.chain()
    truth = PoseInterpolator(scan_times, generated.poses)(times)  # within the scans' times
    stereo, chained = truth.poses @ T_VEHICLE_ROBOT, chained[truth.valid]  # the truth in the vehicle frame
    stereo, chained = invert(stereo[0]) @ stereo, invert(chained[0]) @ chained
    drift = np.linalg.norm(chained[:, :3, 3] - stereo[:, :3, 3], axis=1)
    assert 0.1 < drift[-1] < 0.05 * np.linalg.norm(np.diff(stereo[:, :3, 3], axis=0), axis=1).sum()

    again = synth.write_robotcar_traversal(tmp_path / "same", NAME, seed=5, length_m=120.0)
    assert tree_digest(again.path) == tree_digest(folder)
    other = synth.write_robotcar_traversal(tmp_path / "other", NAME, seed=6, length_m=120.0)
    assert (other.path / "gps/ins.csv").read_bytes() != (folder / "gps/ins.csv").read_bytes()
