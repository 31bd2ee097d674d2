"""What the training tests share: a store of simulated drives (`pairs_store` in tests/conftest.py builds it), a
small run's configuration, `pipe train` on the command line and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from click.testing import CliRunner
from torch.utils.data import DataLoader

from deeplo.config.model import ModelConfig
from deeplo.config.training import TrainConfig
from deeplo.geometry.se3 import pose_from_euler
from deeplo.io import store
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.maps.scan import scan_maps
from deeplo.network.model import DeepLO
from deeplo.synth.kitti import simulate_hdl64
from deeplo.synth.scene import build_street
from deeplo.training.data import FramePairs
from deeplo.training.validation import evaluate
from pipelines.train import command
from tests.helpers import REPO_CATALOG

SMALL = ProjectionParams(fov_h=360.0, fov_up=2.0, fov_down=24.0, res_h=2.0, res_v=2.0)  # 13 x 180
TINY = ModelConfig(width=8, feature=128, hidden=128)
N_FRAMES = 17  # 16 pairs


def random_drive(n: int, seed: int) -> np.ndarray:
    """World poses of a drive whose every step differs: 0.3-1.2 m forward, +-3 deg yaw, small roll/pitch."""
    rng = np.random.default_rng(seed)
    m = n - 1
    translation = np.column_stack([rng.uniform(0.3, 1.2, m), rng.uniform(-0.05, 0.05, m), rng.uniform(-0.02, 0.02, m)])
    rotation = np.column_stack([rng.uniform(-0.3, 0.3, m), rng.uniform(-0.3, 0.3, m), rng.uniform(-3.0, 3.0, m)])
    poses = [pose_from_euler([0.0, 0.0, 1.73], np.zeros(3))]
    for step in pose_from_euler(translation, rotation, degrees=True):
        poses.append(poses[-1] @ step)
    return np.array(poses)


def write_group(
    url: str,
    group: str,
    poses: np.ndarray,
    projection: ProjectionParams,
    seed: int,
    gt: bool = True,
    normals: NormalParams = NormalParams(),
) -> None:
    """Simulated HDL-64E scans along ``poses`` as one store group (ground truth NaN unless ``gt``)."""
    scene = build_street(poses[:, :2, 3], seed)
    rng = np.random.default_rng(seed)
    layout = GroupLayout(projection, normals, MapCodec(name="lossless"))  # the loop, not the codec, is tested
    n = len(poses)
    frames = FrameTable(poses if gt else np.full_like(poses, np.nan), np.arange(n) / 10.0, np.arange(n))
    store.prepare_group(url, group, layout, frames, {"dataset": "synthetic", "sensor": "hdl64e"})
    scans = [scan_maps(simulate_hdl64(scene, pose, rng), layout.projection, layout.normals) for pose in poses]
    store.write_block(
        url, group, 0, {"vertex": np.stack([m[0] for m in scans]), "normal": np.stack([m[1] for m in scans])}
    )
    store.finalize(url)


NAN_FRAME = 8  # the frame of group "nanmap" with a NaN vertex: only its pair (7, 8) is poisoned


def config(url: str, out: Path, groups=("00",), **changes) -> TrainConfig:
    values = dict(
        train=[(url, g) for g in groups], val=[(url, "00")], out=str(out), epochs=10**6, batch_size=8, lr=1e-3,
        lr_step_epochs=10**6, workers=0, model=TINY, log_every=1,
    )  # fmt: skip
    return TrainConfig(**{**values, **changes})


def pair_errors(model: DeepLO, url: str) -> dict[str, float]:
    return evaluate(model, DataLoader(FramePairs([(url, "00")]), batch_size=16), torch.device("cpu"))


def train_cli(*args: str):
    """`pipe train` on the command line, small: CPU, no loader workers, a width-8 network."""
    return CliRunner().invoke(command, [*map(str, args), "--loader-workers", "0", "--device", "cpu"])


def error_line(result) -> str:
    """The one line `pipe train` ends with on a refusal (no traceback anywhere)."""
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), (result.output, result.exception)
    assert "Traceback" not in result.output, result.output
    return [line for line in result.output.splitlines() if line.startswith("Error: ")][-1]


def replace_config(out: Path, **changes) -> TrainConfig:
    """The run's recorded config, resumed with ``changes``."""
    recorded = json.loads((out / "config.json").read_text())
    return TrainConfig.from_dict({**recorded, **changes, "resume": True})


def print_config(*args: str, catalog: Path = REPO_CATALOG) -> dict:
    """The configuration ``pipe train ARGS --print-config`` resolves (no store needed: the catalog's split)."""
    from pipelines.cli import main

    result = CliRunner().invoke(main, ["--catalog", str(catalog), "train", "--print-config", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def random_pairs(has_gt: bool) -> dict[str, torch.Tensor]:
    """A batch of two pairs of random frames at the identity pose."""
    frames = torch.from_numpy(
        np.random.default_rng(0).normal(size=(2, 2, 6, SMALL.height, SMALL.width)).astype(np.float32)
    )
    return {
        "frame_t": frames[:, 0],
        "frame_t1": frames[:, 1],
        "pose": torch.eye(4).repeat(2, 1, 1),
        "has_gt": torch.tensor([has_gt, has_gt]),
    }
