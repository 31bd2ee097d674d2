"""Validation metrics of a training run: the model's poses of the validation pairs against their ground truth."""

from __future__ import annotations

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from deeplo.evaluate.ate_rpe import rotation_angle
from deeplo.evaluate.kitti_metric import SegmentErrors, segment_errors
from deeplo.evaluate.trajectories import chain
from deeplo.geometry.rotations import pose_matrix
from deeplo.network.model import DeepLO
from deeplo.training.data import Batches, FramePairs


@torch.no_grad()
def evaluate(model: DeepLO, loader: Batches | DataLoader, device: torch.device, amp: bool = False) -> dict[str, float]:
    """Validation metrics (`pair_metrics`) of the model's poses for the loader's pairs, over all ranks."""
    model.eval()
    predicted: dict[int, np.ndarray] = {}
    for batch in loader:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            t, q = model(batch["frame_t"].to(device), batch["frame_t1"].to(device))
        poses = pose_matrix(t.float(), q.float()).double().cpu().numpy()
        predicted.update(zip(batch["index"].tolist(), poses, strict=True))
    model.train()
    if dist.is_initialized():
        shares: list[dict[int, np.ndarray]] = [{} for _ in range(dist.get_world_size())]
        dist.all_gather_object(shares, predicted)
        predicted = {index: pose for share in shares for index, pose in share.items()}
    return pair_metrics(loader.dataset, predicted)


def pair_metrics(data: FramePairs, predicted: dict[int, np.ndarray]) -> dict[str, float]:
    """Mean translation (m) and rotation (deg) error per ground-truth pair of ``predicted`` (pair index -> T_t_t1).

    The rotation error is `rotation_angle`'s ``atan2``: the devkit's ``acos`` of the trace would read the float32
    rounding of the stored poses as about 0.004 deg a pair, near the errors measured on generated drives.

    Runs of consecutive frame pairs are also chained into trajectories for the KITTI
    devkit metric, ``val_t_rel`` (%) and ``val_r_rel`` (deg/100 m), when they span 100 m.
    """
    indices = [i for i in sorted(predicted) if data.has_gt[i]]
    if not indices:
        return {}
    prediction, truth = np.stack([predicted[i] for i in indices]), data.poses[indices].astype(np.float64)
    metrics = {
        "val_t_err": float(np.linalg.norm(prediction[:, :3, 3] - truth[:, :3, 3], axis=1).mean()),
        "val_r_err": float(np.degrees(rotation_angle(np.linalg.inv(prediction) @ truth)).mean()),
        "val_pairs": len(indices),
    }
    pairs = data.pairs[indices]
    consecutive = (pairs[1:, 0] == pairs[:-1, 0]) & (pairs[1:, 1] == pairs[:-1, 2]) & (pairs[1:, 2] - pairs[1:, 1] == 1)
    runs = np.split(np.arange(len(indices)), np.flatnonzero(~consecutive) + 1)
    segments = SegmentErrors.concatenate(segment_errors(chain(truth[run]), chain(prediction[run])) for run in runs)
    if len(segments):
        metrics |= {"val_t_rel": segments.t_rel, "val_r_rel": segments.r_rel}
    return metrics
