"""DeepLO odometry on a stream of point clouds: ``Odometry.register_frame(points) -> pose``.

Each step of `Odometry.register_frame` is one step of the method:

1. maps (`Odometry.prepare`): project the scan (eq. 1); with a checkpoint also its normals and the
   network's ``T_t_t1`` from the previous scan (`deeplo.maps`, `deeplo.infer`);
2. initial guess: the network's motion (with a checkpoint), else the previous motion (constant
   velocity; the identity for the first pair), over as many frames as have passed (below);
3. refinement: minimise the unsupervised ``L_icp`` of the scan against the local map of the last
   ``local_map`` scans, rendered from the guessed pose (`deeplo.local_map`, `deeplo.refine`;
   ``local_map=1``: against the previous scan; ``refine=0`` keeps the guess: the paper's
   network-only output);
4. update: chain the motion onto the last registered pose and add the scan to the local map.

Broken input is noticed and left out of the local map, its frames given the predicted pose
(``anomalies``: frame indices by kind): a scan identical to the previous one (``repeated``), one
whose registration did not move though the scans before it did (``still``: under a tenth of the
previous motion, when that was over 0.2 m; no vehicle brakes that hard in one scan), one with under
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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from deeplo.allocator import keep_freed_memory
from deeplo.local_map import LocalMap
from deeplo.normals import NormalParams, compute_normals
from deeplo.projection import ProjectionParams, project
from deeplo.refine import RefineParams, refine

if TYPE_CHECKING:
    import torch

DEFAULT_REFINE = 10  # Gauss-Newton iterations at most; real KITTI pairs converge in about 7 from the previous motion
DEFAULT_LOCAL_MAP = 5  # scans; on a generated training drive (make-sample --seed 11, 100 scans) the drift fell from
# 2.2 % scan to scan to 0.63 / 0.31 / 0.23 / 0.14 % with 2 / 4 / 5 / 8 scans: 5 takes most of it for little rendering
MOVING = 0.2  # m a scan: above it, a registration that moves under STILL of the previous motion is a stale scan
STILL = 0.1
EMPTY_SHARE, MIN_POINTS = 0.25, 100  # a scan with fewer valid pixels than this share of the previous scan's, or than these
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


class Odometry:
    """DeepLO odometry: maps, network (with a checkpoint), refinement against a local map, chaining.

    ``projection`` and ``normals`` default to the checkpoint's training maps (KITTI's without a
    checkpoint); maps of other parameters than a checkpoint's are refused unless ``allow_other_maps``.
    ``mirror_average``: see `deeplo.checkpoint.build_model` (None: as the checkpoint was trained);
    ``plane_weight``: see `deeplo.refine` (0: the training loss's unweighted objective).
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
    ) -> None:
        keep_freed_memory()
        self.model = None
        if checkpoint is not None:
            from deeplo.devices import resolve_device

            device = resolve_device(device)
            self.model, trained = _load(Path(checkpoint), device, mirror_average)
            projection = projection or _trained_projection(trained, checkpoint)
            normals = normals or NormalParams(**trained["normals"])
            if not allow_other_maps:
                from deeplo.checkpoint import check_maps

                check_maps(trained, Path(checkpoint), projection, normals, "Odometry(projection, normals)")
        self.projection = projection or ProjectionParams()
        self.normals = normals or NormalParams()
        self.refine_params = RefineParams(iterations=refine, plane_weight=plane_weight)
        self.local_map = LocalMap(local_map, self.projection, self.normals)
        self.device = device
        self._poses: list[np.ndarray] = []
        self.timestamps: list[float | None] = []
        self.seconds = {"maps": 0.0, "network": 0.0, "refinement": 0.0, "local map": 0.0}
        self.iterations: list[int] = []
        self.anomalies: dict[str, list[int]] = {kind: [] for kind in ANOMALIES}
        self._prepared = 0  # scans prepared so far
        self._previous: tuple[int, np.ndarray, int, np.ndarray | None] | None = None  # the last good scan's index,
        # vertex map, valid pixels and network input
        self._anchor: tuple[int, np.ndarray, float] | None = None  # index, pose, timestamp of the last registered scan
        self._last_motion, self._period = np.eye(4), math.nan  # per scan, and its seconds
        self._latest = -math.inf  # the latest timestamp seen
        self._load_kernels()

    def _load_kernels(self) -> None:
        """Run the compiled steps once on an empty scan, so that numba loads them (about 0.3 s, once a process)
        now rather than at the first scans, which would otherwise wait for them."""
        empty, _ = project(np.zeros((1, 3), np.float32), self.projection)
        refine(empty, compute_normals(empty, self.normals, self.projection.wraps), empty, np.eye(4), self.projection,
               self.refine_params)

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) poses of the frames registered so far."""
        return np.array(self._poses).reshape(-1, 4, 4)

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
        repeated = previous is not None and np.array_equal(vertex, previous[1])
        empty = count < max(MIN_POINTS, EMPTY_SHARE * (previous[2] if previous is not None else 0))
        if repeated or empty:
            self.seconds["maps"] += time.perf_counter() - started
            return Scan(vertex, count, repeated, empty)
        frame = np.concatenate([vertex, compute_normals(vertex, self.normals, self.projection.wraps)]) if self.model else None
        self.seconds["maps"] += time.perf_counter() - started
        self._previous = index, vertex, count, frame
        if frame is None or previous is None:
            return Scan(vertex, count, False, False)
        started = time.perf_counter()
        from deeplo.infer import predict_pair

        motion = predict_pair(self.model, previous[3], frame, self.device)
        self.seconds["network"] += time.perf_counter() - started
        return Scan(vertex, count, False, False, motion, previous[0])

    def register(self, scan: Scan, timestamp: float | None = None) -> np.ndarray:
        """Steps 2-4 of a prepared scan; return its pose (4, 4)."""
        index, time_known = len(self._poses), timestamp is not None and math.isfinite(timestamp)
        if time_known and timestamp <= self._latest:
            self.anomalies["out of order"].append(index)
        self._latest = max(self._latest, timestamp) if time_known else self._latest
        steps = self._steps(index, timestamp)
        prediction = np.eye(4) if self._anchor is None else self._anchor[1] @ np.linalg.matrix_power(self._last_motion, steps)
        problem = "repeated" if scan.repeated else "empty" if scan.empty else None
        if problem is None and self._anchor is not None:
            motion = self._motion(scan, steps)
            if self._still(motion, steps):
                problem = "still"
            else:
                prediction = self._anchor[1] @ motion
                if steps == 1:
                    self._last_motion = motion
                    period = timestamp - self._anchor[2] if time_known else math.nan
                    self._period = period if period > 0 else math.nan
        if problem is None:
            started = time.perf_counter()
            self.local_map.add(scan.vertex, prediction)
            self.seconds["local map"] += time.perf_counter() - started
            self._anchor = index, prediction, timestamp if time_known else math.nan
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
        gap = (timestamp - self._anchor[2]) / self._period if timestamp is not None else math.nan
        return round(gap) if math.isfinite(gap) else index - self._anchor[0]

    def _motion(self, scan: Scan, steps: int) -> np.ndarray:
        """The refined ``T`` from the last registered scan to this one."""
        from_network = scan.network_motion is not None and scan.network_from == self._anchor[0]
        guess = scan.network_motion if from_network else np.linalg.matrix_power(self._last_motion, steps)
        if not self.refine_params.iterations:
            return guess
        started = time.perf_counter()
        map_vertex, map_normal = self.local_map.render(self._anchor[1] @ guess)
        rendered = time.perf_counter()
        correction, iterations = refine(map_vertex, map_normal, scan.vertex, np.eye(4), self.projection,
                                        self.refine_params)
        self.seconds["local map"] += rendered - started
        self.seconds["refinement"] += time.perf_counter() - rendered
        self.iterations.append(iterations)
        return guess @ correction

    def _still(self, motion: np.ndarray, steps: int) -> bool:
        """Whether a motion over ``steps`` scans hardly moved though the last one moved over MOVING."""
        last = float(np.linalg.norm(self._last_motion[:3, 3]))
        return steps >= 1 and last > MOVING and np.linalg.norm(motion[:3, 3]) < STILL * last * steps


def _load(path: Path, device: torch.device, mirror_average: bool | None):
    """The network of a checkpoint (`deeplo.checkpoint.build_model`, its BatchNorms folded: `deeplo.fusion`) and the
    checkpoint's record (torch is imported only here)."""
    from deeplo.checkpoint import build_model, load_checkpoint
    from deeplo.fusion import fold_batch_norms

    trained = load_checkpoint(path)
    return fold_batch_norms(build_model(trained, mirror_average)).to(device), trained


def _trained_projection(trained: dict, path: str | Path) -> ProjectionParams:
    if "projection" not in trained or "normals" not in trained:
        raise ValueError(f"{path}: the checkpoint records no projection and normal parameters; pass them")
    return ProjectionParams(**{k: v for k, v in trained["projection"].items() if k not in ("width", "height")})
