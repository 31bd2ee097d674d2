"""Trajectories from a trained DeepLO: the motion of every consecutive pair of a store group, chained.

``predict_motions`` runs the network over the group's pairs ``(t, t+1)`` in batches and
returns ``T_t_t+1`` (float64, built from the predicted translation and unit quaternion);
`deeplo.evaluate.trajectories.chain` turns them into sensor-frame poses with the first one the identity.
``refine_motions`` refines each pair's motion by test-time refinement (`deeplo.odometry.refine`) from a guess.
``check_group`` refuses a group whose maps were made with other parameters than the model's training maps.
``infer_groups`` writes the trajectories of store groups, from a checkpoint or a baseline, as `pipe infer` does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
    from tqdm import tqdm

    from deeplo.evaluate.trajectories import chain, group_poses, write_trajectory
    from deeplo.geometry.se3 import relative
    from deeplo.network.checkpoint import build_model, load_checkpoint
    from deeplo.odometry.baselines import motion_alignment, run_baseline

    if (checkpoint is None) == (baseline is None):
        raise ValueError("give exactly one of a checkpoint and a baseline")
    model = None
    if checkpoint is not None:
        trained = load_checkpoint(checkpoint)
        if not allow_other_maps:
            for name in groups:
                check_group(trained, checkpoint, data, name)
        model = build_model(trained, mirror_average)
    elif baseline == "alignment":  # no network, but it reads the maps as one does
        model = motion_alignment()
    if model is not None:
        torch_device = resolve_device(device)
        model = model.to(torch_device)
    speeds: dict[str, float | None] = {}
    for name in groups:
        group = group_poses(data, name)
        slow = model is not None or baseline == "kiss-icp"  # the others take no time to show
        with tqdm(
            total=len(group) - (model is not None), unit="frame", desc=f"infer {name}", leave=False, disable=not slow
        ) as bar:
            if model is not None:
                prediction = predict_motions(model, data, name, batch_size, torch_device, workers, progress=bar.update)
                poses, speeds[name] = chain(prediction.motions), prediction.frames_per_second
                how = (
                    f"{baseline + ', ' if baseline else ''}{prediction.frames_per_second:.1f} frames/s on "
                    f"{torch_device}"
                )
            else:
                source = None if raw_root is None else raw_root / name
                poses, speeds[name], how = run_baseline(baseline, group, source, progress=bar.update), None, baseline
                missing = int((~np.isfinite(poses).all(axis=(1, 2))).sum())
                how += f"; {missing} frames outside its data, left out" if missing else ""
        if refine:
            if not np.isfinite(poses).all():
                raise ValueError(f"{data}:{name}: refining needs a pose of every frame ({how})")
            with tqdm(total=len(poses) - 1, unit="pair", desc=f"refine {name}", leave=False) as bar:
                motions = refine_motions(
                    data, name, relative(poses[:-1], poses[1:]), RefineParams(iterations=refine), progress=bar.update
                )
            poses, how = poses[0] @ chain(motions), f"{how}; refined, at most {refine} iterations a pair"
        paths = write_trajectory(out, group, poses)
        others = ", ".join(path.name for kind, path in paths.items() if kind != "txt")
        notice(f"infer: {name}: {len(group)} frames ({how}) -> {paths['txt']} (+ {others})")
    return speeds
