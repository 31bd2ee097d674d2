"""DeepLO odometry on a stream of point clouds: ``Odometry.register_frame(points) -> pose``.

Each step of `Odometry.register_frame` is one step of the method:

1. maps: project the scan (eq. 1) and estimate its normals (`deeplo.maps`);
2. initial guess: the network's ``T_t_t1`` of the previous and this scan (with a checkpoint),
   else the previous motion (constant velocity; the identity for the first pair);
3. refinement: minimise the unsupervised ``L_icp`` of the scan against the local map of the last
   ``local_map`` scans, rendered from the guessed pose (`deeplo.local_map`, `deeplo.refine`;
   ``local_map=1``: against the previous scan; ``refine=0`` keeps the guess: the paper's
   network-only output);
4. update: chain the motion onto the last pose and add the scan to the local map.

Poses are ``T_world_sensor`` (4, 4) float64 in the frame of the first scan, which is the identity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from deeplo.local_map import LocalMap
from deeplo.normals import NormalParams
from deeplo.projection import ProjectionParams
from deeplo.refine import RefineParams, refine
from deeplo.scan_maps import maps

DEFAULT_REFINE = 10  # Gauss-Newton iterations at most; real KITTI pairs converge in about 7 from the previous motion
DEFAULT_LOCAL_MAP = 5  # scans; on a generated training drive (make-sample --seed 11, 100 scans) the drift fell from
# 2.2 % scan to scan to 0.63 / 0.31 / 0.23 / 0.14 % with 2 / 4 / 5 / 8 scans: 5 takes most of it for little rendering


class Odometry:
    """DeepLO odometry: maps, network (with a checkpoint), refinement against a local map, chaining.

    ``projection`` and ``normals`` default to the checkpoint's training maps (KITTI's without a
    checkpoint); maps of other parameters than a checkpoint's are refused unless ``allow_other_maps``.
    ``mirror_average``: see `deeplo.train.build_model` (None: as the checkpoint was trained);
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
        self.model = None
        if checkpoint is not None:
            self.model, trained = _load(Path(checkpoint), device, mirror_average)
            projection = projection or _trained_projection(trained, checkpoint)
            normals = normals or NormalParams(**trained["normals"])
            if not allow_other_maps:
                from deeplo.train import check_maps

                check_maps(trained, Path(checkpoint), projection, normals, "Odometry(projection, normals)")
        self.projection = projection or ProjectionParams()
        self.normals = normals or NormalParams()
        self.refine_params = RefineParams(iterations=refine, plane_weight=plane_weight)
        self.local_map = LocalMap(local_map, self.projection, self.normals)
        self.device = device
        self._poses: list[np.ndarray] = []
        self.timestamps: list[float | None] = []
        self._last_maps: tuple[np.ndarray, np.ndarray] | None = None
        self._last_motion = np.eye(4)

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) poses of the frames registered so far."""
        return np.array(self._poses).reshape(-1, 4, 4)

    def register_frame(self, points: np.ndarray, timestamp: float | None = None) -> np.ndarray:
        """Register an (N, 3+) scan (sensor frame, metres); return its pose (4, 4)."""
        vertex, normal = maps(points, self.projection, self.normals)
        if self._last_maps is None:
            pose = np.eye(4)
        else:
            motion = self._initial_guess(*self._last_maps, vertex, normal)
            if self.refine_params.iterations:
                motion = motion @ self._refinement(vertex, self._poses[-1] @ motion)
            self._last_motion = motion
            pose = self._poses[-1] @ motion
        self._last_maps = vertex, normal
        self.local_map.add(vertex, pose)
        self._poses.append(pose)
        self.timestamps.append(timestamp)
        return pose.copy()

    def _refinement(self, vertex: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """The correction ``inv(guess) @ pose`` that registers a scan's vertex map to the local map seen from ``guess``."""
        map_vertex, map_normal = self.local_map.render(guess)
        return refine(map_vertex, map_normal, vertex, np.eye(4), self.projection, self.refine_params)

    def _initial_guess(self, vertex_t: np.ndarray, normal_t: np.ndarray, vertex_t1: np.ndarray,
                       normal_t1: np.ndarray) -> np.ndarray:
        """The network's ``T_t_t1`` with a checkpoint, else the previous motion."""
        if self.model is None:
            return self._last_motion
        from deeplo.infer import predict_pair

        return predict_pair(self.model, np.concatenate([vertex_t, normal_t]), np.concatenate([vertex_t1, normal_t1]),
                            self.device)


def _load(path: Path, device: str, mirror_average: bool | None):
    """The network of a checkpoint (`deeplo.train.build_model`) and the checkpoint's record (torch is imported only here)."""
    from deeplo.train import build_model, load_checkpoint

    trained = load_checkpoint(path)
    return build_model(trained, mirror_average).to(device), trained


def _trained_projection(trained: dict, path: str | Path) -> ProjectionParams:
    if "projection" not in trained or "normals" not in trained:
        raise ValueError(f"{path}: the checkpoint records no projection and normal parameters; pass them")
    return ProjectionParams(**{k: v for k, v in trained["projection"].items() if k not in ("width", "height")})
