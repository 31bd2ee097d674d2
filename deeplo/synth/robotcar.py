"""A simulated LMS-151 push-broom scanner and INS, and a writer for RobotCar-format traversals.

``write_robotcar_traversal(root, name)`` fills ``root/<name>/`` (``name`` a RobotCar datetime,
``YYYY-MM-DD-HH-MM-SS``, which also fixes the UNIX start time) with::

    lms_front/<timestamp>.bin   float64 x, y, reflectance in the laser frame, one 270 deg scan each
    lms_front.timestamps        ``<timestamp> <chunk>``, 50 Hz, between the INS rows
    gps/ins.csv                 the SDK's 15 columns at 50 Hz, INS_SOLUTION_GOOD, with noise
    vo/vo.csv                   stereo VO at the camera's own ~16 Hz times: the true motion with noise

The street (:func:`~deeplo.synth.scene.build_street`) lies in a z-up scene frame (x east, y north,
z up, ground z = 0), driven along a :func:`~deeplo.synth.trajectory.vehicle_path` of the robot
frame (x forward, y left, z up, 1.73 m above the road; the vehicle (stereo camera) frame is it
turned by Rx(pi)). The
INS world is (northing, easting, down) around a UTM origin near Oxford. The laser and the INS
sit at the SDK's ``lms_front`` and ``ins`` extrinsics; the laser is pitched towards the road. The VO
is a stereo-VO-like estimate: each frame-to-frame motion of the stereo camera (the vehicle frame)
with white noise and a per-traversal scale and heading bias, so that its chained trajectory drifts
by about 1-2 % of the distance, as RobotCar's does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import euler_from_pose, invert, make_pose
from deeplo.io.formats import robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT
from deeplo.synth.scene import Scene, build_street, reflectance
from deeplo.synth.trajectory import vehicle_path

RATE_HZ = 50.0  # INS rows and LMS scans
PERIOD_US = int(1e6 / RATE_HZ)
SCAN_OFFSET_US = 7_300  # a scan's time after the previous INS row, +- SCAN_JITTER_US
SCAN_JITTER_US = 500
BEAM_ANGLES = np.radians(np.arange(-135.0, 135.25, 0.5))  # 541 beams around the laser's x axis
MIN_RANGE, MAX_RANGE = 0.5, 50.0  # m; no return outside (none is written)
RANGE_NOISE = 0.01  # m, 1 sigma (the LMS-151's statistical error is ~1 cm)
REFLECTANCE_SCALE = 1000.0  # scene reflectance [0, 1] to LMS-like raw values
CAST_BATCH = 64  # scans per ray-casting call (the caster culls the scene around each batch)

# INS noise: white jitter per row plus a smooth drift (PCHIP through knots every DRIFT_KNOT_S).
POSITION_JITTER = 0.002  # m, 1 sigma per axis
ATTITUDE_JITTER = np.radians(0.005)
DRIFT_KNOT_S = 20.0
POSITION_DRIFT = np.array([0.05, 0.05, 0.01])  # m, 1 sigma at the knots (north, east, down)
ATTITUDE_DRIFT = np.radians([0.02, 0.02, 0.05])  # roll, pitch, yaw
# Stereo camera (Bumblebee XB3) frames, and the VO's errors: per frame white noise on the motion, per
# traversal a scale error and a heading drift per metre (1 sigma each).
STEREO_PERIOD_US, STEREO_JITTER_US, STEREO_OFFSET_US = 62_500, 300, 3_100  # ~16 Hz, its own clock phase
VO_TRANSLATION_NOISE = 0.01  # of the step, per axis
VO_ROTATION_NOISE = np.radians(0.02)  # per axis and frame
VO_SCALE_ERROR = 0.01
VO_HEADING_DRIFT = np.radians(0.005)  # per metre
# The INS world (northing, easting, down) of the scene frame (x east, y north, z up).
T_NED_SCENE = make_pose(
    np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]), np.array([5_735_000.0, 620_000.0, -65.0])
)  # UTM 30U, ground 65 m above the geoid


@dataclass(frozen=True, eq=False)
class SyntheticTraversal:
    """What was written: the folder, the scan times (int64 us) and the true robot poses
    ``T_world_robot`` at them in the INS world (northing, easting, down)."""

    path: Path
    scan_times: np.ndarray
    poses: np.ndarray


def write_robotcar_traversal(
    root: Path,
    name: str = "2014-05-14-13-50-20",
    seed: int = 0,
    length_m: float = 300.0,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> SyntheticTraversal:
    """Write ``root/<name>/`` with about ``length_m`` of driving; byte-identical per seed.

    ``progress`` wraps the loop over scans (e.g. ``tqdm``).
    """
    start_us = int(datetime.strptime(name, "%Y-%m-%d-%H-%M-%S").replace(tzinfo=UTC).timestamp() * 1e6)
    path_seed, scene_seed, sensor_seed, ins_seed, vo_seed = np.random.SeedSequence(seed).generate_state(5)
    robot = _path(length_m, int(path_seed))  # T_scene_robot at the INS rows
    scene = build_street(robot[:, :2, 3], int(scene_seed))
    ins_times = start_us + PERIOD_US * np.arange(len(robot), dtype=np.int64)
    rng = np.random.default_rng(sensor_seed)
    jitter = rng.integers(-SCAN_JITTER_US, SCAN_JITTER_US + 1, len(robot) - 1)
    scan_times = ins_times[:-1] + SCAN_OFFSET_US + jitter
    robot_at_scans = PoseInterpolator(ins_times, robot)(scan_times).poses

    folder = Path(root) / name
    scans = folder / "lms_front"
    scans.mkdir(parents=True, exist_ok=True)
    (folder / "gps").mkdir(exist_ok=True)
    T_vehicle_ins = robotcar.load_extrinsics("ins")
    T_robot_laser = T_VEHICLE_ROBOT @ robotcar.load_extrinsics("lms_front")
    lasers = robot_at_scans @ T_robot_laser
    indices = range(len(scan_times)) if progress is None else progress(range(len(scan_times)))
    for i in indices:
        if i % CAST_BATCH == 0:
            batch = simulate_lms(scene, lasers[i : i + CAST_BATCH], rng)
        robotcar.write_scan(scans / f"{scan_times[i]}.bin", *batch[i % CAST_BATCH])
    written = {f"{t}.bin" for t in scan_times}
    for stale in scans.glob("*.bin"):  # from an earlier, longer write
        if stale.name not in written:
            stale.unlink()
    robotcar.write_timestamps(folder / "lms_front.timestamps", scan_times)
    ins_poses = T_NED_SCENE @ robot @ T_VEHICLE_ROBOT @ T_vehicle_ins
    robotcar.write_ins(folder / "gps" / "ins.csv", _noisy_ins(ins_times, ins_poses, np.random.default_rng(ins_seed)))
    robotcar.write_vo(folder / "vo" / "vo.csv", _stereo_vo(ins_times, robot, np.random.default_rng(vo_seed)))
    return SyntheticTraversal(folder, scan_times, T_NED_SCENE @ robot_at_scans)


def simulate_lms(
    scene: Scene, poses_scene_laser: np.ndarray, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """LMS-151 scans from laser poses (K, 4, 4) in the scene: per scan, laser-frame points (N, 2)
    and reflectance (N,).

    541 beams over 270 deg in the laser's xy plane, returns from 0.5 to 50 m with 1 cm range
    noise; each scan is taken at one instant (no motion within the 20 ms sweep).
    """
    local = np.column_stack([np.cos(BEAM_ANGLES), np.sin(BEAM_ANGLES), np.zeros_like(BEAM_ANGLES)])
    world = np.einsum("kij,nj->kni", poses_scene_laser[:, :3, :3], local).reshape(-1, 3)
    origins = np.repeat(poses_scene_laser[:, :3, 3], len(local), axis=0)
    hits = scene.cast(origins, world, MAX_RANGE)
    measured = hits.range + rng.normal(0.0, RANGE_NOISE, len(world))
    keep = np.isfinite(hits.range) & (measured > MIN_RANGE) & (measured < MAX_RANGE)
    intensity = REFLECTANCE_SCALE * reflectance(hits, world)
    xy = local[:, :2] * np.where(keep, measured, 0.0).reshape(len(poses_scene_laser), -1, 1)
    keep, intensity = keep.reshape(len(poses_scene_laser), -1), intensity.reshape(len(poses_scene_laser), -1)
    return [
        (points[mask], values[mask].astype(np.float64))
        for points, values, mask in zip(xy, intensity, keep, strict=True)
    ]


def _path(length_m: float, seed: int) -> np.ndarray:
    """Robot poses at ``RATE_HZ`` along a :func:`vehicle_path` cut where it has covered ``length_m``."""
    n = int(RATE_HZ * (1.0 + length_m / 4.0))  # the path drives at 3-12 m/s after a short creep
    while True:
        poses = vehicle_path(n, seed, RATE_HZ)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))])
        if s[-1] >= length_m:
            return poses[: int(np.searchsorted(s, length_m)) + 1]
        n *= 2


def _noisy_ins(times: np.ndarray, poses: np.ndarray, rng: np.random.Generator) -> robotcar.InsData:
    """INS rows of true ``T_world_ins`` poses with white jitter and a smooth drift added."""
    seconds = (times - times[0]) / 1e6
    knots = np.arange(0.0, seconds[-1] + 2 * DRIFT_KNOT_S, DRIFT_KNOT_S)
    drift = PchipInterpolator(
        knots, rng.normal(0.0, 1.0, (len(knots), 6)) * np.concatenate([POSITION_DRIFT, ATTITUDE_DRIFT])
    )
    jitter = rng.normal(0.0, 1.0, (len(times), 6)) * np.repeat([POSITION_JITTER, ATTITUDE_JITTER], 3)
    noise = drift(seconds) + jitter
    rpy = euler_from_pose(poses) + noise[:, 3:]
    rpy[:, 2] = np.angle(np.exp(1j * rpy[:, 2]))  # yaw in (-pi, pi]
    status = np.full(len(times), "INS_SOLUTION_GOOD")
    return robotcar.InsData(times, poses[:, :3, 3] + noise[:, :3], rpy, status)


def _stereo_vo(ins_times: np.ndarray, robot: np.ndarray, rng: np.random.Generator) -> robotcar.VoData:
    """VO rows between consecutive stereo frames of the true robot poses ``T_scene_robot`` at ``ins_times``."""
    count = int((ins_times[-1] - ins_times[0] - STEREO_OFFSET_US - STEREO_JITTER_US) // STEREO_PERIOD_US)
    times = (
        ins_times[0]
        + STEREO_OFFSET_US
        + STEREO_PERIOD_US * np.arange(count + 1)
        + rng.integers(-STEREO_JITTER_US, STEREO_JITTER_US + 1, count + 1)
    )
    T_robot_stereo = T_VEHICLE_ROBOT @ robotcar.load_extrinsics("stereo")  # Rx(pi) is its own inverse
    stereo = PoseInterpolator(ins_times, robot)(times).poses @ T_robot_stereo
    motion = invert(stereo[:-1]) @ stereo[1:]  # T_destination_source: source the later frame
    step = np.linalg.norm(motion[:, :3, 3], axis=1, keepdims=True)
    translation = motion[:, :3, 3] * (1.0 + VO_SCALE_ERROR * rng.normal()) + VO_TRANSLATION_NOISE * step * rng.normal(
        size=(count, 3)
    )
    error = VO_ROTATION_NOISE * rng.normal(size=(count, 3))
    error[:, 2] += VO_HEADING_DRIFT * rng.normal() * step[:, 0]
    noisy = make_pose(motion[:, :3, :3] @ Rotation.from_rotvec(error).as_matrix(), translation)
    return robotcar.VoData(times[1:], times[:-1], noisy[:, :3, 3], euler_from_pose(noisy))
