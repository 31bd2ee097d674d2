"""Reference trajectories to put next to DeepLO: identity, constant velocity, RobotCar's stereo VO, and KISS-ICP
(optional).

All return sensor-frame poses (N, 4, 4) of a store group with the first pose the identity,
like `deeplo.odometry.infer`, so they go through the same writer and evaluation (NaN rows: no pose).

- ``identity``: the vehicle never moves (every relative motion is the identity).
- ``constant-velocity``: a motion model with no sensor input, one motion repeated for every
  step. Without an estimator the motion must come from ground truth, and it is its *mean*
  motion (rotations: chordal L2 mean; translations: arithmetic mean, over the pairs with
  ground truth): the best constant velocity in hindsight, with the right path length, but
  blind to turns and speed changes. (The first ground-truth step would be the other
  choice; drives that start from rest, as the synthetic ones do, make it the identity.)
  It is not the per-step prior of ICP pipelines, which repeats the previous *estimate*.
- ``stereo-vo``: the dataset's own stereo visual odometry (RobotCar ``vo/vo.csv`` in the group's raw
  traversal folder), the paper's StereoVO: chained as the SDK does, interpolated at the group's
  timestamps (never extrapolated: frames outside the VO's time range get NaN) and expressed in the
  submaps' robot frame, ``T_vo_stereo(t) @ inv(T_vehicle_stereo) @ T_VEHICLE_ROBOT``, re-anchored so
  that its first posed frame is the identity.
- ``kiss-icp``: KISS-ICP (Vizzo et al., RA-L 2023) on the raw KITTI scans of the group
  (``pip install deeplo[kiss]``), as ``kiss_icp_pipeline --dataloader kitti`` runs it, so it gives that
  pipeline's numbers: the package's default configuration (max range 100 m, voxel 1 m, deskew on)
  and its KITTI dataloader's conventions: each scan through the package's KITTI scan correction
  (the vertical-angle calibration fix, ``_correct_kitti_scan``) and with no per-point timestamps,
  so the deskew step leaves KITTI scans as they are (KITTI odometry scans are motion-compensated).
- ``alignment``: the motion the ``quick`` recipe's alignment reads from each pair's maps before any network
  (`deeplo.network.alignment.MotionAlignment`: the turn and the forward step of the far points' best match, the step
  along the chord of the turn), so DeepLO's rows show what its network adds; `deeplo.odometry.infer.infer_groups`
  runs it on the store.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from torch import nn

from deeplo.config.choices import BASELINES
from deeplo.evaluate.trajectories import GroupPoses, chain
from deeplo.geometry.se3 import invert, make_pose
from deeplo.io.formats import kitti, robotcar
from deeplo.io.submaps import T_VEHICLE_ROBOT


def identity(group: GroupPoses) -> np.ndarray:
    """Every pose the identity."""
    return np.tile(np.eye(4), (len(group), 1, 1))


def constant_velocity(group: GroupPoses) -> np.ndarray:
    """The group's mean ground-truth motion, repeated for every step."""
    motions = group.relative_ground_truth()
    motions = motions[np.isfinite(motions).all(axis=(1, 2))]
    if not len(motions):
        raise ValueError(f"group {group.name}: constant velocity needs pairs with ground truth, found none")
    mean = make_pose(Rotation.from_matrix(motions[:, :3, :3]).mean(), motions[:, :3, 3].mean(axis=0))
    return chain(np.repeat(mean[None], len(group) - 1, axis=0))


def stereo_vo(group: GroupPoses, vo: robotcar.VoData, T_vehicle_stereo: np.ndarray) -> np.ndarray:
    """Robot-frame poses of ``vo`` at the group's timestamps; NaN outside its time range."""
    query = vo.poses_at(np.rint(np.asarray(group.timestamp) * 1e6).astype(np.int64))
    if not query.valid.any():
        raise ValueError(f"group {group.name}: no frame lies within the stereo VO's time range")
    robot = query.poses @ invert(T_vehicle_stereo) @ T_VEHICLE_ROBOT
    poses = np.full((len(group), 4, 4), np.nan)
    poses[query.valid] = invert(robot[0]) @ robot
    return poses


def kiss_icp_available() -> bool:
    """Whether the optional ``kiss-icp`` package is installed."""
    try:
        import kiss_icp  # noqa: F401
    except ImportError:
        return False
    return True


def kiss_icp(
    frames: Iterable[tuple[np.ndarray, np.ndarray]], threads: int = 0, progress: Callable[[int], object] | None = None
) -> np.ndarray:
    """KISS-ICP poses (N, 4, 4) of consecutive ``(points (M, 3), timestamps (M,) or (0,))`` frames, first = identity.

    The package's default configuration, as its ``OdometryPipeline`` loads it; ``threads`` 0: all cores (its default).
    """
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    config = load_config(None)
    config.registration.max_num_threads = threads
    odometry = KissICP(config)
    poses = []
    for points, timestamps in frames:
        odometry.register_frame(points, timestamps)
        poses.append(odometry.last_pose.copy())
        if progress is not None:
            progress(1)
    return np.linalg.inv(poses[0]) @ np.asarray(poses)


def kitti_frames(source: str | Path, group: GroupPoses) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """The raw scans of a KITTI group (``sequences/XX``) as KISS-ICP's KITTI dataloader gives them:
    float64 points through its KITTI scan correction, no per-point timestamps."""
    from kiss_icp.pybind import kiss_icp_pybind

    velodyne = Path(source) / "velodyne"
    for index in group.source_index:
        points = kitti.read_scan(velodyne / f"{index:06d}.bin").points[:, :3].astype(np.float64)
        yield np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(points))), np.zeros(0)


ALIGNMENT_RECIPE = "quick"  # the recipe whose alignment the ``alignment`` baseline is


def motion_alignment() -> nn.Module:
    """The ``alignment`` baseline's network-free model: `MotionAlignment` with the `ALIGNMENT_RECIPE`'s settings."""
    from deeplo.io.catalog import recipe_model_config
    from deeplo.network.alignment import MotionAlignment

    return MotionAlignment(recipe_model_config(ALIGNMENT_RECIPE))


def run_baseline(
    name: str, group: GroupPoses, source: str | Path | None = None, progress: Callable[[int], object] | None = None
) -> np.ndarray:
    """Trajectory of baseline ``name`` (one of `BASELINES`); ``progress`` is called with each scan KISS-ICP registers.

    ``kiss-icp`` reads the group's raw KITTI scans, ``stereo-vo`` its traversal's ``vo/vo.csv``, from
    ``source``, default: the raw folder the store records (``sequences/XX``, ``ROOT/<traversal>``).
    """
    if name == "identity":
        return identity(group)
    if name == "constant-velocity":
        return constant_velocity(group)
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; use one of {', '.join(BASELINES)}")
    if name == "alignment":
        raise ValueError(
            "the alignment baseline reads the store's maps: run it with deeplo.odometry.infer.infer_groups (pipe infer)"
        )
    source = group.source if source is None else source
    if source is None:
        raise ValueError(f"group {group.name}: the store records no raw folder for {name}; give it (--root)")
    source = Path(source)
    if name == "stereo-vo":
        path = source / "vo" / "vo.csv"
        if not path.is_file():
            raise ValueError(f"{path}: not found (group {group.name}'s stereo VO; --root points to another copy)")
        return stereo_vo(group, robotcar.read_vo(path), robotcar.load_extrinsics("stereo"))
    if not kiss_icp_available():
        raise RuntimeError("KISS-ICP is not installed: pip install 'deeplo[kiss]'")
    if not (source / "velodyne").is_dir():
        raise ValueError(f"group {group.name}: KISS-ICP runs on raw KITTI scans; no velodyne folder under {source}")
    return kiss_icp(kitti_frames(source, group), progress=progress)
