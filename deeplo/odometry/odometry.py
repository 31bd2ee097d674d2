"""DeepLO odometry on a stream of point clouds: ``Odometry.register_frame(points) -> pose``.

Each step of `Odometry.register_frame` is one step of the method:

1. maps (`Odometry.prepare`): project the scan (eq. 1); with a checkpoint also its normals and the
   network's ``T_t_t1`` from the previous scan (`deeplo.scan_maps`, `deeplo.odometry.infer`);
2. initial guess: the network's motion (with a checkpoint), else the previous motion (constant
   velocity; the identity for the first pair), over as many frames as have passed (below);
   ``start="alignment"``: the alignment's reading of the pair instead (`deeplo.odometry.start`);
3. refinement: minimise the unsupervised ``L_icp`` of the scan against the local map of the last
   ``local_map`` scans, rendered from the guessed pose (`deeplo.odometry.local_map`, `deeplo.odometry.refine`;
   ``local_map=1``: against the previous scan; ``refine=0`` keeps the guess: the paper's
   network-only output);
4. re-try (``retry``): where the registration looks failed, it is run again from the alignment's
   start, which is kept where it does not look failed, or has the smaller residual (below);
5. update: chain the motion onto the last registered pose and add the scan to the local map.

A registration looks failed when its pairs pin the pose down poorly (`Registration.constraint` under
`MIN_CONSTRAINT`: a start metres off leaves the road to decide, and the road holds no forward motion
or turn) or when their mean ``|r|`` is over `RETRY_RESIDUAL` times the median of the last
`REFERENCE_FRAMES` registered scans'. A start beyond the refinement's reach (about 2 m and a few
degrees) is what fails it: a stop, a reversal or a corner taken at speed, a change of speed, scans far
apart, and the first pair. Each registered scan's `Check` is in ``checks``; ``flags`` lists the frames
re-tried, those still poorly constrained and those whose residual stayed high, by kind.

Broken input is noticed and left out of the local map, its frames given the predicted pose
(``anomalies``: frame indices by kind): a scan identical to the previous one (``repeated``), one
whose registration did not move though the scans before it did (``still``: under a tenth of the
previous motion, when stopping from it within one scan period would take over `MAX_DECELERATION`: 0.2 m
at 10 Hz; no vehicle brakes that hard), one with under
a quarter of the previous scan's points or under 100 (``empty``), and a timestamp not after every
earlier one (``out of order``; such a scan is registered from the prediction its timestamp gives).
The next good scan is predicted over the whole gap (from the timestamps where they and the
previous motion's period are known, else the number of scans) and registered against the local
map, so a gap costs no more than its own frames' error.

Poses are ``T_world_sensor`` (4, 4) float64 in the frame of the first scan, which is the identity.
Stage times (seconds, summed) are in ``seconds``, the refinement's iteration counts in ``iterations``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project
from deeplo.odometry.local_map import LocalMap
from deeplo.odometry.refine import RefineParams, Registration, refine, register
from deeplo.odometry.start import alignment_start
from deeplo.runtime.allocator import keep_freed_memory

if TYPE_CHECKING:
    import torch

DEFAULT_REFINE = 10  # Gauss-Newton iterations at most; real KITTI pairs converge in about 7 from the previous motion
DEFAULT_LOCAL_MAP = 5  # scans; on a generated training drive (make-sample --seed 11, 100 scans) the drift fell from
# 2.2 % scan to scan to 0.63 / 0.31 / 0.23 / 0.14 % with 2 / 4 / 5 / 8 scans: 5 takes most of it for little rendering
MAX_DECELERATION = (
    20.0  # m/s^2: a registration that stops faster (moves under STILL of the previous motion) is a stale scan
)
STILL = 0.1
NOMINAL_PERIOD = 0.1  # s a scan where the timestamps do not tell (KITTI's 10 Hz)
MIN_CONSTRAINT = 0.05  # `Registration.constraint` below it: poorly constrained; on real KITTI 00 pairs 0.12-0.25
# registered, 0.015-0.03 from starts 2-5 m off
RETRY_RESIDUAL, REFERENCE_FRAMES = 1.5, 10  # a mean |r| over 1.5x the median of the last 10 scans' is re-tried; on real
# KITTI 00 pairs 2.7-4 cm registered, 6-9 cm from starts 2-5 m off
STARTS = ("motion", "alignment")  # the network's or the previous motion; the alignment's (`deeplo.odometry.start`)
EMPTY_SHARE, MIN_POINTS = (
    0.25,
    100,
)  # a scan with fewer valid pixels than this share of the previous scan's, or than these
ANOMALIES = ("repeated", "still", "empty", "out of order")


@dataclass(frozen=True)
class Scan:
    """A scan made ready for registration by `Odometry.prepare`."""

    vertex: np.ndarray  # (3, H, W) float32
    points: int  # valid pixels
    repeated: bool  # the same vertex map as the previous scan
    empty: bool  # too few points
    network_motion: np.ndarray | None = None  # the network's T from scan ``network_from`` (with a checkpoint)
    network_from: int = -1  # the index of that scan


@dataclass(frozen=True)
class Check:
    """How a scan's registration went: its start, whether it was re-tried, and what its last iteration saw."""

    start: str  # "velocity", "network" or "alignment": where the kept registration started
    retried: bool  # the first start's registration looked failed and the alignment's was tried too
    weak: bool  # poorly constrained (`Registration.constraint` under MIN_CONSTRAINT)
    residual_high: bool  # mean |r| over RETRY_RESIDUAL x the recent median
    residual: float  # m, mean |r| of the kept pairs
    inliers: float  # share of the scan's points paired
    constraint: float  # `Registration.constraint`


FLAGS = ("retried", "weak", "residual_high")


@dataclass(frozen=True)
class _PreviousScan:
    """The last good scan prepared: what the next scan is compared with and, with a checkpoint, predicted from."""

    index: int
    vertex: np.ndarray  # (3, H, W) float32
    points: int  # valid pixels
    frame: np.ndarray | None  # the network's input: (6, H, W) vertex stacked on normal (None without a checkpoint)


@dataclass(frozen=True)
class _Anchor:
    """The last registered scan: the motion of the next one is chained onto its pose."""

    index: int
    pose: np.ndarray  # (4, 4) T_world_sensor
    timestamp: float  # s; nan where unknown


class Odometry:
    """DeepLO odometry: maps, network (with a checkpoint), refinement against a local map, chaining.

    ``projection`` and ``normals`` default to the checkpoint's training maps (KITTI's without a
    checkpoint); maps of other parameters than a checkpoint's are refused unless ``allow_other_maps``.
    ``mirror_average``: see `deeplo.network.checkpoint.build_model` (None: as the checkpoint was trained);
    ``plane_weight``: see `deeplo.odometry.refine` (0: the training loss's unweighted objective). ``start``: one of
    `STARTS`; ``retry``: re-try a registration that looks failed from the alignment's start.
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        refine: int = DEFAULT_REFINE,
        projection: ProjectionParams | None = None,
        normals: NormalParams | None = None,
        device: str = "cpu",
        allow_other_maps: bool = False,
        local_map: int = DEFAULT_LOCAL_MAP,
        mirror_average: bool | None = None,
        plane_weight: float = RefineParams.plane_weight,
        start: str = "motion",
        retry: bool = True,
    ) -> None:
        if start not in STARTS:
            raise ValueError(f"unknown start {start!r}; use one of {', '.join(STARTS)}")
        keep_freed_memory()
        self.model = None
        if checkpoint is not None:
            from deeplo.runtime.devices import resolve_device

            device = resolve_device(device)
            self.model, trained = _load(Path(checkpoint), device, mirror_average)
            projection = projection or _trained_projection(trained, checkpoint)
            normals = normals or NormalParams(**trained["normals"])
            if not allow_other_maps:
                from deeplo.network.checkpoint import check_maps

                check_maps(trained, Path(checkpoint), projection, normals, "Odometry(projection, normals)")
        self.projection = projection or ProjectionParams()
        self.normals = normals or NormalParams()
        self.refine_params = RefineParams(iterations=refine, plane_weight=plane_weight)
        self.local_map = LocalMap(local_map, self.projection, self.normals)
        self.device, self.start, self.retry = device, start, retry
        self._poses: list[np.ndarray] = []
        self.timestamps: list[float | None] = []
        self.seconds = {"maps": 0.0, "network": 0.0, "alignment": 0.0, "refinement": 0.0, "local map": 0.0}
        self.iterations: list[int] = []
        self.anomalies: dict[str, list[int]] = {kind: [] for kind in ANOMALIES}
        self.checks: dict[int, Check] = {}  # by frame index, the registered scans after the first
        self._residuals: deque[float] = deque(maxlen=REFERENCE_FRAMES)
        self._prepared = 0  # scans prepared so far
        self._previous: _PreviousScan | None = None
        self._anchor: _Anchor | None = None
        self._last_motion, self._period = np.eye(4), math.nan  # per scan, and its seconds
        self._latest = -math.inf  # the latest timestamp seen
        self._load_kernels()

    def _load_kernels(self) -> None:
        """Run the compiled steps once on an empty scan, so that numba loads them (about 0.3 s, once a process)
        now rather than at the first scans, which would otherwise wait for them."""
        empty, _ = project(np.zeros((1, 3), np.float32), self.projection)
        refine(
            empty,
            compute_normals(empty, self.normals, self.projection.wraps),
            empty,
            np.eye(4),
            self.projection,
            self.refine_params,
        )

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) poses of the frames registered so far."""
        return np.array(self._poses).reshape(-1, 4, 4)

    @property
    def flags(self) -> dict[str, list[int]]:
        """The frames of each flag of `FLAGS` (`Check`)."""
        return {flag: [index for index, check in self.checks.items() if getattr(check, flag)] for flag in FLAGS}

    @property
    def mean_iterations(self) -> float:
        """Refinement iterations a refined scan, on average (0 before any)."""
        return sum(self.iterations) / max(len(self.iterations), 1)

    def register_frame(self, points: np.ndarray, timestamp: float | None = None) -> np.ndarray:
        """Register an (N, 3+) scan (sensor frame, metres); return its pose (4, 4)."""
        return self.register(self.prepare(points), timestamp)

    def prepare(self, points: np.ndarray) -> Scan:
        """Step 1 of the next scan, which needs no pose: `register` may run on the scan before meanwhile.

        Scans must be prepared in order, each once, and registered in the same order.
        """
        started = time.perf_counter()
        vertex, _ = project(points, self.projection)
        count = int((np.abs(vertex).sum(0) > 0).sum())
        index, self._prepared = self._prepared, self._prepared + 1
        previous = self._previous
        repeated = previous is not None and np.array_equal(vertex, previous.vertex)
        empty = count < max(MIN_POINTS, EMPTY_SHARE * (previous.points if previous is not None else 0))
        if repeated or empty:
            self.seconds["maps"] += time.perf_counter() - started
            return Scan(vertex, count, repeated, empty)
        frame = (
            np.concatenate([vertex, compute_normals(vertex, self.normals, self.projection.wraps)])
            if self.model
            else None
        )
        self.seconds["maps"] += time.perf_counter() - started
        self._previous = _PreviousScan(index, vertex, count, frame)
        if frame is None or previous is None:
            return Scan(vertex, count, False, False)
        started = time.perf_counter()
        from deeplo.odometry.infer import predict_pair

        motion = predict_pair(self.model, previous.frame, frame, self.device)
        self.seconds["network"] += time.perf_counter() - started
        return Scan(vertex, count, False, False, motion, previous.index)

    def register(self, scan: Scan, timestamp: float | None = None) -> np.ndarray:
        """Steps 2-4 of a prepared scan; return its pose (4, 4)."""
        index, time_known = len(self._poses), timestamp is not None and math.isfinite(timestamp)
        if time_known and timestamp <= self._latest:
            self.anomalies["out of order"].append(index)
        self._latest = max(self._latest, timestamp) if time_known else self._latest
        steps = self._steps(index, timestamp)
        prediction = (
            np.eye(4) if self._anchor is None else self._anchor.pose @ np.linalg.matrix_power(self._last_motion, steps)
        )
        problem = "repeated" if scan.repeated else "empty" if scan.empty else None
        if problem is None and self._anchor is not None:
            motion, check = self._motion(scan, steps)
            if check is not None:
                self.checks[index] = check
            if self._still(motion, steps):
                problem = "still"
            else:
                prediction = self._anchor.pose @ motion
                if steps == 1:
                    self._last_motion = motion
                    period = timestamp - self._anchor.timestamp if time_known else math.nan
                    self._period = period if period > 0 else math.nan
        if problem is None:
            started = time.perf_counter()
            self.local_map.add(scan.vertex, prediction)
            self.seconds["local map"] += time.perf_counter() - started
            self._anchor = _Anchor(index, prediction, timestamp if time_known else math.nan)
            if index in self.checks:
                self._residuals.append(self.checks[index].residual)
        else:
            self.anomalies[problem].append(index)
        self._poses.append(prediction)
        self.timestamps.append(timestamp)
        return prediction.copy()

    def _steps(self, index: int, timestamp: float | None) -> int:
        """Scans of motion from the last registered one: by the timestamps where they and the last motion's period are
        known (negative for a scan out of order), else by the count."""
        if self._anchor is None:
            return 1
        gap = (timestamp - self._anchor.timestamp) / self._period if timestamp is not None else math.nan
        return round(gap) if math.isfinite(gap) else index - self._anchor.index

    def _motion(self, scan: Scan, steps: int) -> tuple[np.ndarray, Check | None]:
        """The refined ``T`` from the last registered scan to this one, re-tried from the alignment's start where it
        looks failed, and its `Check` (None unrefined)."""
        velocity = np.linalg.matrix_power(self._last_motion, steps)
        if self.start == "alignment":
            guess, start = self._alignment(scan, velocity), "alignment"
        elif scan.network_motion is not None and scan.network_from == self._anchor.index:
            guess, start = scan.network_motion, "network"
        else:
            guess, start = velocity, "velocity"
        if not self.refine_params.iterations:
            return guess, None
        motion, registration = self._refined(scan, guess)
        iterations, retried = (
            registration.iterations,
            self.retry and start != "alignment" and self._failed(registration),
        )
        if retried:
            other, again = self._refined(scan, self._alignment(scan, velocity))
            iterations += again.iterations
            if self._better(again, registration):
                motion, registration, start = other, again, "alignment"
        self.iterations.append(iterations)
        return motion, Check(
            start=start,
            retried=retried,
            weak=registration.constraint < MIN_CONSTRAINT,
            residual_high=self._residual_high(registration),
            residual=registration.residual,
            inliers=registration.inliers,
            constraint=registration.constraint,
        )

    def _refined(self, scan: Scan, guess: np.ndarray) -> tuple[np.ndarray, Registration]:
        """The motion refined from ``guess`` against the local map rendered there, and its `Registration`."""
        started = time.perf_counter()
        map_vertex, map_normal = self.local_map.render(self._anchor.pose @ guess)
        rendered = time.perf_counter()
        registration = register(map_vertex, map_normal, scan.vertex, np.eye(4), self.projection, self.refine_params)
        self.seconds["local map"] += rendered - started
        self.seconds["refinement"] += time.perf_counter() - rendered
        return guess @ registration.pose, registration

    def _alignment(self, scan: Scan, velocity: np.ndarray) -> np.ndarray:
        """The alignment's ``T`` of the local map seen from the last registered pose and the scan, its steps reaching
        twice the ``velocity`` guess's either way (a reversal, a doubled speed)."""
        started = time.perf_counter()
        vertex, normal = self.local_map.render(self._anchor.pose)
        motion = alignment_start(vertex, normal, scan.vertex, 2 * float(np.linalg.norm(velocity[:3, 3])))
        self.seconds["alignment"] += time.perf_counter() - started
        return motion

    def _failed(self, registration: Registration) -> bool:
        """Whether a registration looks failed: poorly constrained, its residual high, or no pairs at all."""
        return (
            registration.constraint < MIN_CONSTRAINT
            or self._residual_high(registration)
            or not registration.residual < math.inf
        )

    def _better(self, registration: Registration, than: Registration) -> bool:
        """Whether a registration is to be kept over another: it does not look failed where the other does, or both or
        neither do and its residual is the smaller (a start metres off can settle where the road alone matches, at a
        small residual)."""
        return (self._failed(than), -registration.residual) > (self._failed(registration), -than.residual)

    def _residual_high(self, registration: Registration) -> bool:
        """Whether the mean |r| is over RETRY_RESIDUAL times the median of the last registered scans' (False before
        any)."""
        return bool(self._residuals) and registration.residual > RETRY_RESIDUAL * float(np.median(self._residuals))

    def _still(self, motion: np.ndarray, steps: int) -> bool:
        """Whether a motion over ``steps`` scans hardly moved though stopping from the last one within a scan period
        would take over MAX_DECELERATION."""
        last = float(np.linalg.norm(self._last_motion[:3, 3]))
        period = self._period if math.isfinite(self._period) else NOMINAL_PERIOD
        return (
            steps >= 1 and last > MAX_DECELERATION * period**2 and np.linalg.norm(motion[:3, 3]) < STILL * last * steps
        )


def _load(path: Path, device: torch.device, mirror_average: bool | None):
    """The network of a checkpoint (`deeplo.network.checkpoint.build_model`, its BatchNorms folded:
    `deeplo.network.fusion`) and the checkpoint's record (torch is imported only here)."""
    from deeplo.network.checkpoint import build_model, load_checkpoint
    from deeplo.network.fusion import fold_batch_norms

    trained = load_checkpoint(path)
    return fold_batch_norms(build_model(trained, mirror_average)).to(device), trained


def _trained_projection(trained: dict, path: str | Path) -> ProjectionParams:
    if "projection" not in trained or "normals" not in trained:
        raise ValueError(f"{path}: the checkpoint records no projection and normal parameters; pass them")
    return ProjectionParams(**{k: v for k, v in trained["projection"].items() if k not in ("width", "height")})
