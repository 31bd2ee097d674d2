"""Submaps of push-broom LiDAR scans accumulated along the path (the paper's 80 m RobotCar submaps).

Two steps, so that a traversal of any length streams:

1. :func:`plan_submaps` needs only the scan timestamps and the INS. It interpolates each scan's
   vehicle pose, measures path length along those poses, places submap centres on scans at
   spacings drawn from a seeded truncated normal, and gives each submap the scans within
   ``half_length`` of path length of its centre.
2. :func:`iter_submaps` assembles a contiguous block of submaps from the plan alone, reading
   each scan of the block once and holding only the current window of scans in memory, so
   blocks can be computed independently (in parallel).

Frame: a submap is expressed in the robot frame at its centre scan's time (the paper's choice),
a z-up version of the vehicle (stereo camera) frame, as the projection expects: x forward, y left,
z up, ``T_world_robot = T_world_ins @ inv(T_vehicle_ins) @ T_VEHICLE_ROBOT`` with
``T_VEHICLE_ROBOT = Rx(pi)`` (the vehicle frame is x forward, y right, z down). The world stays the
INS's (northing, easting, down); the submap pose is the robot frame's interpolated world pose. A
scan's points reach the submap by ``inv(T_world_robot_centre) @ T_world_robot(t_scan) @ T_robot_laser``
with ``T_robot_laser = T_VEHICLE_ROBOT @ T_vehicle_laser``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from deeplo.config.settings import check, setting
from deeplo.geometry.interpolation import PoseInterpolator
from deeplo.geometry.se3 import invert, transform_points

LoadScan = Callable[[int], np.ndarray]  # scan index -> (N, 3) points in the laser frame
T_VEHICLE_ROBOT = np.diag([1.0, -1.0, -1.0, 1.0])  # Rx(pi): the z-up robot frame in the vehicle frame


@dataclass(frozen=True)
class SubmapParams:
    """Submap extent and centre spacing (metres of path length).

    Spacings between consecutive centres are drawn from a normal (``spacing_mean``,
    ``spacing_sigma``) truncated to ``[spacing_min, spacing_max]``, seeded by ``seed``.
    Scans that advance less than ``min_scan_spacing`` along the path (the vehicle at rest) are
    dropped; 0 keeps every scan.
    """

    half_length: float = setting(40.0, "Metres of path on either side of a centre.", low=0, low_open=True, high=1000)
    spacing_mean: float = setting(1.5, "Mean spacing of centres (m).", low=0, low_open=True, high=1000)
    spacing_sigma: float = setting(0.25, "Spread of the spacing (m).", low=0, low_open=True, high=1000)
    spacing_min: float = setting(1.0, "Shortest spacing (m).", low=0, low_open=True, high=1000)
    spacing_max: float = setting(2.0, "Longest spacing (m).", low=0, low_open=True, high=1000)
    min_scan_spacing: float = setting(0.05, "Scans advancing less along the path (m) are dropped.", low=0, high=1000)
    seed: int = setting(0, "Seed of the spacings.", low=0, high=2**32 - 1)

    def __post_init__(self) -> None:
        check(self)
        if not (
            0 < self.spacing_min < self.spacing_max
            and self.spacing_sigma > 0
            and self.half_length > 0
            and self.min_scan_spacing >= 0
        ):
            raise ValueError(f"invalid submap parameters: {self}")

    def spacing_distribution(self):
        """The frozen ``scipy.stats.truncnorm`` of centre spacings."""
        from scipy.stats import truncnorm  # 1.7 s to import: not for every stage that reads the catalog

        scale = self.spacing_sigma
        return truncnorm(
            (self.spacing_min - self.spacing_mean) / scale,
            (self.spacing_max - self.spacing_mean) / scale,
            loc=self.spacing_mean,
            scale=scale,
        )


@dataclass(frozen=True, eq=False)
class SubmapPlan:
    """Where the submaps of a traversal are, from timestamps and INS only.

    Per scan (S): ``scan_times`` int64 us; ``scan_poses`` ``T_world_robot`` (NaN where the INS
    gives no valid pose); ``path_length`` in m (NaN likewise); ``scan_used`` (has a pose and is
    not dropped at rest). Per submap (M): ``centre_scan`` index, and the scan index range
    ``[scan_start, scan_stop)`` whose used scans it accumulates. ``dropped`` counts the scans not
    used, each under one reason: ``outside_ins`` (time range), ``ins_gap``, ``bad_ins_status``
    (not in a gap), ``at_rest``.
    """

    scan_times: np.ndarray
    scan_poses: np.ndarray
    path_length: np.ndarray
    scan_used: np.ndarray
    centre_scan: np.ndarray
    scan_start: np.ndarray
    scan_stop: np.ndarray
    T_robot_laser: np.ndarray
    params: SubmapParams
    dropped: dict[str, int]

    def __len__(self) -> int:
        return len(self.centre_scan)

    @property
    def centre_times(self) -> np.ndarray:
        """``(M,)`` int64 us: the centre scans' times."""
        return self.scan_times[self.centre_scan]

    @property
    def centre_poses(self) -> np.ndarray:
        """``(M, 4, 4)``: the submap poses ``T_world_robot`` at the centre scans."""
        return self.scan_poses[self.centre_scan]


@dataclass(frozen=True, eq=False)
class Submap:
    """One assembled submap: ``points`` ``(P, 3)`` float32 in the frame of ``pose`` (``T_world_robot``)."""

    index: int
    centre_scan: int
    time: int
    pose: np.ndarray
    points: np.ndarray


def plan_submaps(
    scan_times: np.ndarray,
    ins: PoseInterpolator,
    T_vehicle_ins: np.ndarray,
    T_vehicle_laser: np.ndarray,
    params: SubmapParams = SubmapParams(),
) -> SubmapPlan:
    """Plan the submaps of one laser's scans from their times and an INS ``T_world_ins`` interpolator.

    Only full submaps are planned: the first centre is ``half_length`` along the path, the last
    at most ``half_length`` before its end. Scans without a valid INS pose are skipped (path
    length then runs straight across them).
    """
    scan_times = np.array(scan_times, dtype=np.int64)
    if np.any(np.diff(scan_times) <= 0):
        raise ValueError("scan times must be strictly increasing")
    query = ins(scan_times)
    poses = np.full((len(scan_times), 4, 4), np.nan)
    poses[query.valid] = query.poses @ invert(T_vehicle_ins) @ T_VEHICLE_ROBOT
    valid = np.flatnonzero(query.valid)
    path = np.full(len(scan_times), np.nan)
    xyz = poses[valid, :3, 3]
    path[valid] = np.cumsum(np.linalg.norm(np.diff(xyz, axis=0, prepend=xyz[:1]), axis=1))
    used = valid[_moving(path[valid], params.min_scan_spacing)]
    s = path[used]
    centres = _centres(s, params)
    first = np.searchsorted(s, s[centres] - params.half_length, side="left")
    last = np.searchsorted(s, s[centres] + params.half_length, side="right") - 1
    scan_used = np.zeros(len(scan_times), dtype=bool)
    scan_used[used] = True
    dropped = {
        "outside_ins": int(query.outside.sum()),
        "ins_gap": int(query.gap.sum()),
        "bad_ins_status": int((query.bad_status & ~query.gap).sum()),
        "at_rest": len(valid) - len(used),
    }
    return SubmapPlan(
        scan_times,
        poses,
        path,
        scan_used,
        used[centres],
        used[first],
        used[last] + 1,
        T_VEHICLE_ROBOT @ np.asarray(T_vehicle_laser, dtype=np.float64),
        params,
        dropped,
    )


def _moving(s: np.ndarray, min_spacing: float) -> np.ndarray:
    """Mask keeping the first scan in each ``min_spacing`` bin of path length."""
    if min_spacing == 0 or not len(s):
        return np.ones(len(s), dtype=bool)
    bins = np.floor(s / min_spacing)
    return np.concatenate([[True], np.diff(bins) > 0])


def _centres(s: np.ndarray, params: SubmapParams) -> np.ndarray:
    """Indices into the non-decreasing path lengths ``s`` of the submap centres.

    Each next centre is the scan nearest to the previous one plus a drawn spacing, among the scans
    whose spacing lies within the bounds (the first beyond ``spacing_min`` where none does).
    """
    if not len(s) or s[-1] - s[0] < 2 * params.half_length:
        return np.zeros(0, dtype=np.int64)
    end = s[-1] - params.half_length
    k = int(np.searchsorted(s, s[0] + params.half_length))
    n_max = int(max(end - s[k], 0.0) / params.spacing_min) + 1  # each spacing is >= spacing_min
    rng = np.random.default_rng(params.seed)
    draws = iter(params.spacing_distribution().rvs(size=n_max, random_state=rng))
    centres = []
    while k < len(s) and s[k] <= end:
        centres.append(k)
        target = s[k] + next(draws)
        lo = int(np.searchsorted(s, s[k] + params.spacing_min, side="left"))
        hi = int(np.searchsorted(s, s[k] + params.spacing_max, side="right"))
        if lo < hi:
            j = int(np.searchsorted(s, target))
            candidates = np.clip([j - 1, j], lo, hi - 1)
            k = int(candidates[np.argmin(np.abs(s[candidates] - target))])
        else:
            k = lo
    return np.asarray(centres, dtype=np.int64)


def iter_submaps(plan: SubmapPlan, scan_loader: LoadScan, start: int = 0, stop: int | None = None) -> Iterator[Submap]:
    """Assemble submaps ``start .. stop-1`` of ``plan`` in order.

    Each scan of the block is read and transformed once, into the robot frame of the block's
    first centre, kept while a submap still needs it, then dropped: memory holds one submap's
    window of scans. Points are float32 (what the projection takes), so they are kept relative
    to that local frame (within ~100 m: < 10 um of rounding), never in world coordinates.
    """
    stop = len(plan) if stop is None else stop
    if not 0 <= start <= stop <= len(plan):
        raise ValueError(f"submap range [{start}, {stop}) outside [0, {len(plan)})")
    if start == stop:
        return
    T_block_world = invert(plan.scan_poses[plan.centre_scan[start]])
    window: deque[tuple[int, np.ndarray]] = deque()
    loaded = 0  # scans below this index have been read (or were not needed)
    for i in range(start, stop):
        first, end = int(plan.scan_start[i]), int(plan.scan_stop[i])
        while window and window[0][0] < first:
            window.popleft()
        for j in range(max(loaded, first), end):
            if plan.scan_used[j]:
                T_block_laser = (T_block_world @ plan.scan_poses[j] @ plan.T_robot_laser).astype(np.float32)
                window.append((j, transform_points(T_block_laser, scan_loader(j).astype(np.float32))))
        loaded = max(loaded, end)
        centre = int(plan.centre_scan[i])
        pose = plan.scan_poses[centre].copy()
        T_centre_block = invert(T_block_world @ pose).astype(np.float32)
        points = np.concatenate([points for _, points in window]) @ T_centre_block[:3, :3].T
        points += T_centre_block[:3, 3]  # in place: half the time of transform_points on ~300k points
        yield Submap(i, centre, int(plan.scan_times[centre]), pose, points)


def assemble_submap(plan: SubmapPlan, index: int, scan_loader: LoadScan) -> Submap:
    """Assemble the one submap ``index`` of ``plan``."""
    return next(iter_submaps(plan, scan_loader, index, index + 1))
