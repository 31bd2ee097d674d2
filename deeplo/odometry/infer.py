"""Trajectories from a trained DeepLO: the motion of every consecutive pair of a store group, chained.

``predict_motions`` runs the network over the group's pairs ``(t, t+1)`` in batches and
returns ``T_t_t+1`` (float64, built from the predicted translation and unit quaternion);
`deeplo.evaluate.trajectories.chain` turns them into sensor-frame poses with the first one the identity.
``refine_motions`` refines each pair's motion by test-time refinement (`deeplo.odometry.refine`) from a guess.
``check_group`` refuses a group whose maps were made with other parameters than the model's training maps.
``infer_groups`` writes the trajectories of store groups, from a checkpoint or a baseline, as `pipe infer` does: it
loads the estimator (`load_estimator`), estimates each group's poses (`estimate_group`), refines them where asked
(`refine_estimate`) and writes them (`write_estimate`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from deeplo.geometry.rotations import pose_matrix
from deeplo.io import store
from deeplo.network.checkpoint import check_maps
from deeplo.network.fusion import fold_batch_norms
from deeplo.odometry.refine import RefineParams, refine
from deeplo.runtime.allocator import keep_freed_memory
from deeplo.runtime.devices import resolve_device
from deeplo.training.data import Batches, FramePairs

if TYPE_CHECKING:
    from deeplo.evaluate.trajectories import GroupPoses


@dataclass(frozen=True)
class Prediction:
    """The motions of one group's consecutive pairs and how long predicting them took (reading the maps included)."""

    motions: np.ndarray  # (N-1, 4, 4) float64 T_t_t+1
    seconds: float

    @property
    def frames_per_second(self) -> float:
        return len(self.motions) / max(self.seconds, 1e-9)


def check_group(checkpoint: dict[str, Any], path: Path, url: str, group: str) -> None:
    """Refuse ``url/group`` when its maps have other projection or normal parameters than ``path`` was trained on."""
    layout = store.read_layout(store.open_group(url, group))
    check_maps(checkpoint, path, layout.projection, layout.normals, f"{url}:{group}")


@torch.no_grad()
def predict_motions(
    model: nn.Module,
    url: str,
    group: str,
    batch_size: int = 8,
    device: torch.device | str = "cpu",
    workers: int = 0,
    progress: Callable[[int], object] | None = None,
) -> Prediction:
    """``T_t_t+1`` of every consecutive pair of ``url/group`` (all frames must be done).

    ``workers`` threads read batches ahead (`deeplo.training.data.Batches`; 0: each when it is needed). ``progress``
    is called with the number of pairs of each batch done (e.g. a tqdm bar's ``update``). The network
    runs with its BatchNorms folded into its convolutions (`deeplo.network.fusion`; ``model`` itself is left as it is).
    """
    done = store.read_checked(url, group, store.open_group(url, group), "done")
    if len(done) < 2 or not done.all():
        raise ValueError(f"{url}/{group}: inference needs two or more frames, all written (finish the ingest stage)")
    pairs = FramePairs([(url, group)], skips=(1,))  # (t, t+1) in order of t
    keep_freed_memory()
    device = torch.device(device)
    model = fold_batch_norms(model.to(device).eval())
    loader = Batches(pairs, range(len(pairs)), batch_size, workers, pin_memory=device.type == "cuda")
    motions = []
    started = time.perf_counter()
    for batch in loader:
        motions.append(_motions(model, batch["frame_t"], batch["frame_t1"], device))
        if progress is not None:
            progress(len(motions[-1]))
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return Prediction(np.concatenate(motions), time.perf_counter() - started)


def refine_motions(
    url: str,
    group: str,
    motions: np.ndarray,
    params: RefineParams = RefineParams(),
    progress: Callable[[int], object] | None = None,
) -> np.ndarray:
    """``T_t_t+1`` of every consecutive pair of ``url/group`` refined from ``motions`` (N-1, 4, 4): the pair's ``L_icp``
    minimised (`deeplo.odometry.refine.refine`) on its own vertex and normal maps."""
    pairs = FramePairs([(url, group)], skips=(1,))
    if len(motions) != len(pairs):
        raise ValueError(f"{url}/{group}: {len(pairs)} pairs but {len(motions)} motions to refine")
    refined = np.empty((len(pairs), 4, 4))
    for index in range(len(pairs)):
        sample = pairs.batch([index])
        frame_t, frame_t1 = sample["frame_t"][0].numpy(), sample["frame_t1"][0].numpy()
        refined[index], _ = refine(frame_t[:3], frame_t[3:], frame_t1[:3], motions[index], pairs.projection, params)
        if progress is not None:
            progress(1)
    return refined


@torch.no_grad()
def predict_pair(
    model: nn.Module, frame_t: np.ndarray, frame_t1: np.ndarray, device: torch.device | str = "cpu"
) -> np.ndarray:
    """``T_t_t+1`` (4, 4) of one pair of (6, H, W) frames (vertex stacked on normal)."""
    model = model.to(device).eval()
    frames = (torch.from_numpy(np.ascontiguousarray(f, dtype=np.float32))[None] for f in (frame_t, frame_t1))
    return _motions(model, *frames, torch.device(device))[0]


def _motions(model: nn.Module, frame_t: torch.Tensor, frame_t1: torch.Tensor, device: torch.device) -> np.ndarray:
    """The network's ``(t, q)`` of a batch as float64 4x4 motions."""
    t, q = model(frame_t.to(device, non_blocking=True), frame_t1.to(device, non_blocking=True))
    return pose_matrix(t.double(), q.double()).cpu().numpy()


def infer_groups(
    data: str,
    groups: list[str],
    out: Path,
    checkpoint: Path | None = None,
    baseline: str | None = None,
    batch_size: int = 8,
    device: str = "auto",
    workers: int = 0,
    allow_other_maps: bool = False,
    raw_root: Path | None = None,
    mirror_average: bool | None = None,
    refine: int = 0,
    notice: Callable[[str], object] = print,
) -> dict[str, float | None]:
    """Write ``out/<group>.{txt,frames.txt,tum,npy}`` for each group, from ``checkpoint`` or ``baseline``.

    A group whose maps have other projection or normal parameters than the checkpoint's
    training data is refused (before anything is written) unless ``allow_other_maps``.
    A baseline that reads raw data reads ``raw_root/<group>/`` when given, else the source the store records.
    ``mirror_average``: see `deeplo.network.checkpoint.build_model` (None: as the checkpoint was trained).
    ``refine`` > 0: each pair's motion (the network's or the baseline's) is refined by test-time refinement of at most
    that many Gauss-Newton iterations on the pair's own maps (`deeplo.odometry.infer.refine_motions`).
    ``notice`` gets a line per group. Returns the network's (or the alignment's) frames/s per group (None for
    another baseline).
    """
    from deeplo.evaluate.trajectories import group_poses

    estimator = load_estimator(data, groups, checkpoint, baseline, device, allow_other_maps, mirror_average)
    speeds: dict[str, float | None] = {}
    for name in groups:
        group = group_poses(data, name)
        estimate = estimate_group(estimator, data, group, batch_size, workers, raw_root)
        if refine:
            estimate = refine_estimate(data, name, estimate, refine)
        write_estimate(out, group, estimate, notice)
        speeds[name] = estimate.frames_per_second
    return speeds


@dataclass(frozen=True)
class Estimator:
    """What estimates a group's motions: a network on ``device`` (a checkpoint's, or the alignment baseline's, which
    reads the maps as a network does), else the baseline ``baseline`` alone (``model`` None)."""

    model: nn.Module | None
    device: torch.device | None
    baseline: str | None

    @property
    def slow(self) -> bool:
        """Whether it takes long enough to show a progress bar (the other baselines take no time to show)."""
        return self.model is not None or self.baseline == "kiss-icp"


@dataclass(frozen=True)
class GroupEstimate:
    """A group's sensor-frame poses (NaN where the estimator has none), what made them (for the notice line) and the
    network's frames/s (None for a baseline without one)."""

    poses: np.ndarray  # (N, 4, 4) float64
    how: str
    frames_per_second: float | None


def load_estimator(
    data: str,
    groups: list[str],
    checkpoint: Path | None,
    baseline: str | None,
    device: str,
    allow_other_maps: bool,
    mirror_average: bool | None,
) -> Estimator:
    """The network of ``checkpoint`` (refusing ``data``'s ``groups`` whose maps differ from its training maps, unless
    ``allow_other_maps``), the alignment baseline's network, or ``baseline`` alone; exactly one of the two is given."""
    from deeplo.network.checkpoint import build_model, load_checkpoint
    from deeplo.odometry.baselines import motion_alignment

    if (checkpoint is None) == (baseline is None):
        raise ValueError("give exactly one of a checkpoint and a baseline")
    if checkpoint is not None:
        trained = load_checkpoint(checkpoint)
        if not allow_other_maps:
            for name in groups:
                check_group(trained, checkpoint, data, name)
        model = build_model(trained, mirror_average)
    elif baseline == "alignment":  # no network, but it reads the maps as one does
        model = motion_alignment()
    else:
        return Estimator(None, None, baseline)
    torch_device = resolve_device(device)
    return Estimator(model.to(torch_device), torch_device, baseline)


def estimate_group(
    estimator: Estimator, data: str, group: GroupPoses, batch_size: int, workers: int, raw_root: Path | None
) -> GroupEstimate:
    """The poses of ``group``: the network's motions of its pairs chained, or the baseline's trajectory (read from
    ``raw_root/<group>/`` where given), with a progress bar where the estimator is slow."""
    from tqdm import tqdm

    from deeplo.evaluate.trajectories import chain
    from deeplo.odometry.baselines import run_baseline

    network = estimator.model is not None
    with tqdm(
        total=len(group) - network, unit="frame", desc=f"infer {group.name}", leave=False, disable=not estimator.slow
    ) as bar:
        if network:
            prediction = predict_motions(
                estimator.model, data, group.name, batch_size, estimator.device, workers, progress=bar.update
            )
            speed = prediction.frames_per_second
            named = f"{estimator.baseline}, " if estimator.baseline else ""
            return GroupEstimate(chain(prediction.motions), f"{named}{speed:.1f} frames/s on {estimator.device}", speed)
        source = None if raw_root is None else raw_root / group.name
        poses = run_baseline(estimator.baseline, group, source, progress=bar.update)
    missing = int((~np.isfinite(poses).all(axis=(1, 2))).sum())
    left_out = f"; {missing} frames outside its data, left out" if missing else ""
    return GroupEstimate(poses, f"{estimator.baseline}{left_out}", None)


def refine_estimate(data: str, name: str, estimate: GroupEstimate, iterations: int) -> GroupEstimate:
    """``estimate`` with each pair's motion refined by at most ``iterations`` Gauss-Newton iterations on the pair's own
    maps (`refine_motions`), chained from its first pose; every frame needs a pose."""
    from tqdm import tqdm

    from deeplo.evaluate.trajectories import chain
    from deeplo.geometry.se3 import relative

    poses = estimate.poses
    if not np.isfinite(poses).all():
        raise ValueError(f"{data}:{name}: refining needs a pose of every frame ({estimate.how})")
    with tqdm(total=len(poses) - 1, unit="pair", desc=f"refine {name}", leave=False) as bar:
        motions = refine_motions(
            data, name, relative(poses[:-1], poses[1:]), RefineParams(iterations=iterations), progress=bar.update
        )
    how = f"{estimate.how}; refined, at most {iterations} iterations a pair"
    return replace(estimate, poses=poses[0] @ chain(motions), how=how)


def write_estimate(out: Path, group: GroupPoses, estimate: GroupEstimate, notice: Callable[[str], object]) -> None:
    """Write the group's trajectory files (`deeplo.evaluate.trajectories.write_trajectory`) and give ``notice`` a line
    saying how many frames, how they were estimated and where they went."""
    from deeplo.evaluate.trajectories import write_trajectory

    paths = write_trajectory(out, group, estimate.poses)
    others = ", ".join(path.name for kind, path in paths.items() if kind != "txt")
    notice(f"infer: {group.name}: {len(group)} frames ({estimate.how}) -> {paths['txt']} (+ {others})")
