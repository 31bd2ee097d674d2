"""A simulated HDL-64E and a writer for synthetic sequences in the native KITTI odometry layout.

``write_kitti_sequence(root)`` fills ``root`` (KITTI's ``dataset`` folder) with::

    sequences/<seq>/velodyne/NNNNNN.bin   float32 x, y, z, reflectance (Velodyne frame)
    sequences/<seq>/calib.txt             P0..P3 and Tr (velo -> cam0) of KITTI sequence 00
    sequences/<seq>/times.txt             seconds, 10 Hz
    poses/<seq>.txt                       cam0 poses relative to frame 0, row-major 3x4
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from deeplo.geometry.se3 import relative
from deeplo.io.formats.kitti import ELEVATION_CORRECTION_DEG, correct_elevation
from deeplo.synth.scene import Scene, build_street, reflectance
from deeplo.synth.trajectory import vehicle_path

RATE_HZ = 10.0
MAX_RANGE = 80.0
RANGE_NOISE = 0.02  # m, 1 sigma
# The HDL-64E S2's nominal table: 32 upper lasers at 1/3 deg spacing, 32 lower ones at 1/2 deg, so at KITTI's 0.5 deg
# rows every row of the map holds a laser (a lower block at 0.515 deg would leave row 33 empty, as no real scan does).
ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.33, 32)])
N_AZIMUTH = 2000

# Calibration of KITTI odometry sequence 00 (calib.txt), row-major 3x4.
KITTI_00_CALIB = {
    "P0": [718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P1": [718.856, 0.0, 607.1928, -386.1448, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P2": [718.856, 0.0, 607.1928, 45.38225, 0.0, 718.856, 185.2157, -0.1130887, 0.0, 0.0, 1.0, 0.003779761],
    "P3": [718.856, 0.0, 607.1928, -337.2877, 0.0, 718.856, 185.2157, 2.369057, 0.0, 0.0, 1.0, 0.004915215],
    "Tr": [
        4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
        -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
        9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
    ],
}  # fmt: skip


@dataclass(frozen=True)
class Sensor:
    """How the simulated HDL-64E departs from an ideal, instantaneous one (``SENSORS`` names the settings)."""

    elevation_offset_deg: float = 0.0  # every point reported this much lower in elevation than it was measured
    sweep: bool = False  # each column measured at its own time of the 0.1 s sweep, from the pose then (no deskew)
    grazing_dropout: float = 0.0  # extra drop-out probability at grazing incidence: this * (1 - |cos incidence|)^4
    elevations_deg: tuple[float, ...] = tuple(ELEVATIONS_DEG)  # the lasers, top first
    shadow: bool = False  # the vehicle's own shadow: no returns below -20 deg behind, few below -22.5 deg ahead right
    lower_block_dropout: tuple[float, float] = (
        0.0,
        0.0,
    )  # extra drop-out probability of the lower block, top to bottom


SENSORS = {
    "ideal": Sensor(),
    # KITTI's odometry scans: beams ~0.2 deg low (what KISS-ICP's loader corrects), one sweep spread over 0.1 s with
    # the seam behind the car and no motion compensation, few returns from surfaces hit at grazing angles, the car's
    # own shadow in the lowest rows and the lower block's weaker returns (its rows 0.9 to 0.5 occupied, the upper
    # block's 0.95: measured on real frames 11-40).
    "kitti": Sensor(
        elevation_offset_deg=ELEVATION_CORRECTION_DEG,
        sweep=True,
        grazing_dropout=0.3,
        shadow=True,
        lower_block_dropout=(0.1, 0.4),
    ),
}


def velo_to_cam0() -> np.ndarray:
    """KITTI sequence 00 ``Tr`` (Velodyne -> camera 0) as a 4x4 matrix."""
    return np.vstack([np.reshape(KITTI_00_CALIB["Tr"], (3, 4)), [0.0, 0.0, 0.0, 1.0]])


def beam_directions(azimuth_offset_deg: float = 0.0, elevations_deg: np.ndarray = ELEVATIONS_DEG) -> np.ndarray:
    """Unit ray directions (64 * N_AZIMUTH, 3) in the Velodyne frame, laser by laser from the top."""
    elevation = np.radians(elevations_deg)[:, None]
    azimuth = np.radians(azimuth_offset_deg + np.arange(N_AZIMUTH) * 360.0 / N_AZIMUTH)[None, :]
    direction = np.stack(np.broadcast_arrays(
        np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)
    ), axis=-1)  # fmt: skip
    return direction.reshape(-1, 3)


def simulate_hdl64(
    scene: Scene,
    pose_world_velo: np.ndarray,
    rng: np.random.Generator,
    sensor: Sensor = Sensor(),
    sweep_motion: np.ndarray | None = None,
) -> np.ndarray:
    """One HDL-64E sweep (M, 4) float32: x, y, z, reflectance in the Velodyne frame.

    64 lasers (+2.0 .. -24.33 deg) x 2000 columns from a random start azimuth; no return
    beyond 80 m or with probability 2-12 % growing with range; 2 cm range noise. ``sensor``
    adds KITTI's departures from that; with ``sensor.sweep``, ``sweep_motion`` is the motion
    ``T_t_t1`` over one 0.1 s sweep, and the column at azimuth ``a`` (deg, 0 ahead, +90 left) is
    measured at ``-a / 360`` of a sweep from ``pose_world_velo`` (the sensor spins clockwise; its
    seam is behind the car), its point reported in the frame it was measured in.
    """
    offset = rng.uniform(0.0, 360.0 / N_AZIMUTH)
    local = beam_directions(offset, np.asarray(sensor.elevations_deg))
    origin, rotation = pose_world_velo[:3, 3], pose_world_velo[:3, :3]
    if sensor.sweep and sweep_motion is not None:
        origin, rotation = _sweep_poses(pose_world_velo, sweep_motion, offset)
        world = np.einsum("nij,nj->ni", rotation, local)
    else:
        world = np.einsum("ij,nj->ni", rotation, local)  # no BLAS threads for a 3x3
    hits = scene.cast(origin, world, MAX_RANGE)
    measured = hits.range + rng.normal(0.0, RANGE_NOISE, len(local))
    p_drop = 0.02 + 0.10 * (np.minimum(hits.range, MAX_RANGE) / MAX_RANGE) ** 2
    if sensor.grazing_dropout > 0:
        p_drop = p_drop + sensor.grazing_dropout * (1.0 - np.abs(np.einsum("ij,ij->i", hits.normal, world))) ** 4
    if any(sensor.lower_block_dropout):
        top, bottom = sensor.lower_block_dropout
        laser = np.repeat(np.arange(len(sensor.elevations_deg)), N_AZIMUTH) - 32  # 0: the lower block's top laser
        p_drop = p_drop + np.where(laser >= 0, top + (bottom - top) * laser / 31, 0.0)
    if sensor.shadow:
        p_drop = np.maximum(p_drop, _shadow(local))
    keep = np.isfinite(hits.range) & (measured < MAX_RANGE) & (rng.random(len(local)) >= p_drop)
    intensity = reflectance(hits, world)[keep] + rng.normal(0.0, 0.02, int(keep.sum()))
    points = local[keep] * measured[keep, None]
    if sensor.elevation_offset_deg:
        points = correct_elevation(points, -sensor.elevation_offset_deg)
    return np.column_stack([points, np.clip(intensity, 0.0, 1.0)]).astype(np.float32)


def _shadow(local: np.ndarray) -> np.ndarray:
    """Drop-out probability of rays (N, 3) in the Velodyne frame blocked by the vehicle itself."""
    elevation = np.degrees(np.arcsin(local[:, 2]))
    azimuth = np.degrees(np.arctan2(local[:, 1], local[:, 0]))
    behind = (np.abs(azimuth) > 150.0) & (elevation < -20.0)
    ahead_right = (azimuth > -60.0) & (azimuth < 30.0) & (elevation < -22.5)
    return np.where(behind, 1.0, np.where(ahead_right, 0.7, 0.0))


def _sweep_poses(
    pose_world_velo: np.ndarray, sweep_motion: np.ndarray, offset_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per ray (laser-major, as `beam_directions`): the world origin (N, 3) and rotation (N, 3, 3) it is measured
    from."""
    azimuth = (offset_deg + np.arange(N_AZIMUTH) * 360.0 / N_AZIMUTH + 180.0) % 360.0 - 180.0
    fraction = -azimuth / 360.0  # of a sweep, relative to the moment the sensor looks ahead
    turn = Rotation.from_rotvec(fraction[:, None] * Rotation.from_matrix(sweep_motion[:3, :3]).as_rotvec()[None])
    column_rotation = pose_world_velo[:3, :3] @ turn.as_matrix()
    column_origin = pose_world_velo[:3, 3] + (fraction[:, None] * sweep_motion[:3, 3]) @ pose_world_velo[:3, :3].T
    lasers = len(ELEVATIONS_DEG)  # every table has 64
    return np.tile(column_origin, (lasers, 1)), np.tile(column_rotation, (lasers, 1, 1))


def write_kitti_sequence(
    root: Path,
    sequence: str = "00",
    n_frames: int = 300,
    seed: int = 0,
    progress: Callable[[Iterable], Iterable] | None = None,
    sensor: Sensor = Sensor(),
) -> np.ndarray:
    """Write a synthetic sequence under ``root`` in KITTI's odometry layout; byte-identical per seed and ``sensor``.

    ``progress`` wraps the frame loop (e.g. ``tqdm``). Returns the Velodyne poses (N, 4, 4)
    relative to frame 0, i.e. ``inv(Tr) @ T_cam @ Tr`` of the written ``poses/<seq>.txt``.
    """
    path_seed, scene_seed, sensor_seed = np.random.SeedSequence(seed).generate_state(3)
    poses = vehicle_path(n_frames, int(path_seed), RATE_HZ)
    ahead = poses[-1, :2, 3] + poses[-1, :2, 0]  # 1 m on: even a 1-frame path has a direction
    scene = build_street(np.vstack([poses[:, :2, 3], ahead]), int(scene_seed))
    rng = np.random.default_rng(sensor_seed)
    folder = Path(root) / "sequences" / sequence
    (folder / "velodyne").mkdir(parents=True, exist_ok=True)
    (Path(root) / "poses").mkdir(parents=True, exist_ok=True)
    frames = range(n_frames) if progress is None else progress(range(n_frames))
    for i in frames:
        step = (
            relative(poses[i], poses[i + 1])
            if i + 1 < n_frames
            else relative(poses[i - 1], poses[i])
            if i
            else np.eye(4)
        )
        scan = simulate_hdl64(scene, poses[i], rng, sensor, sweep_motion=step)
        scan.astype("<f4").tofile(folder / "velodyne" / f"{i:06d}.bin")
    for stale in sorted((folder / "velodyne").glob("*.bin"))[n_frames:]:  # from an earlier, longer write
        stale.unlink()
    _write_calib(folder / "calib.txt")
    np.savetxt(folder / "times.txt", np.arange(n_frames) / RATE_HZ, fmt="%e")
    velo = relative(poses[0], poses)
    tr = velo_to_cam0()
    cam = tr @ velo @ np.linalg.inv(tr)
    cam[0] = np.eye(4)  # exactly, as in KITTI (instead of round-off)
    np.savetxt(Path(root) / "poses" / f"{sequence}.txt", cam[:, :3].reshape(n_frames, 12), fmt="%.12e")
    return velo


def _write_calib(path: Path) -> None:
    lines = (f"{key}: " + " ".join(f"{v:.12e}" for v in values) for key, values in KITTI_00_CALIB.items())
    path.write_text("\n".join(lines) + "\n")
