"""The submaps `pipe build-oxford-submaps` plans and writes: a planar road below a z-up robot, the centre
scan's interpolated pose, scans without a valid INS pose dropped and counted."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert
from deeplo.io.catalog import layout as catalog_layout, load_catalog
from deeplo.io.formats import robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT, assemble_submap
from deeplo.maps.projection import project
from deeplo.synth import robotcar as synth
from deeplo.synth.trajectory import SENSOR_HEIGHT
from tests.helpers import REPO_CATALOG
from tests.helpers.robotcar import NAME, planned, read_group


def test_road_accumulated_over_80_m_is_planar_and_below_a_z_up_robot(root, catalog):
    traversal = planned(root, catalog, half_length=40.0)
    plan = traversal.plan
    assert len(plan) >= 10

    def downward_beams(index: int) -> np.ndarray:  # within 40 deg of straight down: the road just below the laser
        points = traversal.loader(index)
        return points[np.abs(np.arctan2(points[:, 1], points[:, 0])) < np.radians(40.0)]

    road = assemble_submap(plan, len(plan) // 2, downward_beams).points.astype(np.float64)
    assert np.linalg.norm(np.ptp(road[:, :2], axis=0)) > 70.0 and len(road) > 20_000  # 80 m of road, with turns
    centred = road - road.mean(axis=0)
    _, singular, axes = np.linalg.svd(centred, full_matrices=False)
    assert singular[-1] / np.sqrt(len(road)) < 1.5 * synth.RANGE_NOISE  # plane-fit residual (rms)
    assert abs(axes[-1][2]) > np.cos(np.radians(2.0))  # the road's normal is the robot's z axis ...
    assert road[:, 2].mean() == pytest.approx(-SENSOR_HEIGHT, abs=0.1)  # ... and the road below it

    whole = assemble_submap(plan, len(plan) // 2, traversal.loader)
    layout = catalog_layout(load_catalog(REPO_CATALOG)["oxford"])
    assert project(whole.points, layout.projection)[1].share_inside > 0.93  # the catalog's FOV keeps most


def test_centre_pose_is_the_interpolated_pose_of_the_centre_scan(generated, root, one_worker):
    stored = read_group(one_worker[0])
    folder = root / NAME
    ins = robotcar.read_ins(folder / "gps" / "ins.csv")
    scan_times = robotcar.read_timestamps(folder / "lms_front.timestamps")
    centre_times = scan_times[stored["source_index"]]
    np.testing.assert_allclose(stored["timestamp"] * 1e6, centre_times, rtol=0, atol=1.0)
    interpolated = PoseInterpolator(ins.timestamps, ins.poses(), ins.status)(centre_times)
    assert interpolated.valid.all()
    expected = interpolated.poses @ invert(robotcar.load_extrinsics("ins")) @ T_VEHICLE_ROBOT
    np.testing.assert_allclose(stored["pose"], expected, rtol=0, atol=1e-9)
    truth = generated.poses[stored["source_index"]]
    assert np.abs(stored["pose"][:, :3, 3] - truth[:, :3, 3]).max() < 0.3  # INS noise
    relative = np.swapaxes(stored["pose"][:, :3, :3], 1, 2) @ truth[:, :3, :3]
    assert np.degrees(Rotation.from_matrix(relative).magnitude()).max() < 0.3
    np.testing.assert_allclose(stored["pose"][:, :3, 2], np.tile([0, 0, -1], (len(truth), 1)), atol=0.05)  # z up


def test_scans_without_a_valid_ins_pose_are_dropped_and_counted(root, catalog, tmp_path):
    copy = tmp_path / "robotcar"
    shutil.copytree(root, copy)
    path = copy / NAME / "gps/ins.csv"
    lines = path.read_text().splitlines()
    lines[300:303] = [line.replace("INS_SOLUTION_GOOD", "INS_BAD_GPS_AGREEMENT") for line in lines[300:303]]
    del lines[500:510]  # a 220 ms gap
    path.write_text("\n".join(lines[:1] + lines[60:]) + "\n")  # and the INS starts 1.2 s after the scans
    dropped = planned(copy, catalog).plan.dropped
    assert dropped["outside_ins"] == 59 and dropped["ins_gap"] == 11 and dropped["bad_ins_status"] == 4
