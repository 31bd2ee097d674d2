"""What the evaluation tests share: generated trajectories, stores of ground-truth poses, `pipe evaluate`
on the command line and the one line `pipe evaluate` and `pipe infer` refuse with."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from deeplo.evaluate.trajectory_io import write_kitti_poses
from deeplo.geometry.se3 import make_pose, pose_from_euler
from deeplo.io import store
from deeplo.io.store import FrameTable, GroupLayout, MapCodec
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.synth.kitti import velo_to_cam0
from deeplo.synth.trajectory import vehicle_path
from pipelines import evaluate, infer
from pipelines.cli import main

for stage in (evaluate, infer):  # until pipelines/cli.py registers them
    if stage.command.name not in main.commands:
        main.add_command(stage.command)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_pose(Rotation.random(n, random_state=seed), rng.normal(scale=50.0, size=(n, 3)))


def smooth_trajectory(n: int = 1200) -> np.ndarray:
    """A car-like drive: ~1 m a frame, slowly turning, small pitch/roll."""
    t = np.arange(n)
    yaw = 0.002 * t + 0.3 * np.sin(t / 150.0)
    rpy = np.column_stack([0.01 * np.sin(t / 40.0), 0.02 * np.sin(t / 90.0), yaw])
    steps = np.column_stack([np.cos(yaw), np.sin(yaw), 0.01 * np.cos(t / 30.0)])
    return pose_from_euler(np.cumsum(steps, axis=0), rpy)


def evaluate_cli(
    tmp_path: Path,
    prediction: np.ndarray,
    *extra: str,
    lines: list[str] | None = None,
    frames: np.ndarray | None = None,
):
    """`pipe evaluate` of one prediction (of ``frames``) of sequence 00 against `smooth_trajectory(300)`."""
    from click.testing import CliRunner

    from pipelines.cli import main

    (tmp_path / "gt").mkdir(exist_ok=True)
    (tmp_path / "pred").mkdir(exist_ok=True)
    write_kitti_poses(tmp_path / "gt" / "00.txt", smooth_trajectory(300))
    write_kitti_poses(tmp_path / "pred" / "00.txt", prediction, frames)
    if lines is not None:
        (tmp_path / "pred" / "00.txt").write_text("\n".join(lines) + "\n")
    args = [
        "evaluate",
        "--pred",
        tmp_path / "pred",
        "--data",
        tmp_path / "gt",
        "--sequences",
        "00",
        "--out",
        tmp_path / "e",
        *extra,
    ]
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(result) -> str:
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    return line


def refusal(*args: str) -> str:
    """The one error line of a command that must refuse (exit 1, no traceback)."""
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), (result.output, result.exception)
    assert "Traceback" not in result.output and "weights_only" not in result.output, result.output
    (line,) = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    return line


def pose_store(path: Path, groups: dict[str, int], kitti: bool = True, source_index: np.ndarray | None = None) -> str:
    """A store of groups with synthetic ground-truth poses (maps left unwritten)."""
    url = str(path)
    layout = GroupLayout(ProjectionParams(), NormalParams(), MapCodec())
    for seed, (name, n) in enumerate(groups.items()):
        index = np.arange(n) if source_index is None else source_index
        frames = FrameTable(vehicle_path(n, seed=seed), np.arange(n) * 0.1, index)
        attributes = {"dataset": "kitti" if kitti else "oxford"}
        if kitti:
            attributes["velo_to_cam"] = velo_to_cam0().tolist()
        store.prepare_group(url, name, layout, frames, attributes)
    store.finalize(url)
    return url
