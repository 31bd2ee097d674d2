"""`pipe infer` on a small ingested sample: chained trajectories, refinement, the alignment and KISS-ICP
baselines, maps and checkpoints it refuses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from deeplo.config.model import ModelConfig
from deeplo.evaluate.trajectories import group_poses, read_trajectory
from deeplo.geometry.se3 import pose_from_euler, relative
from deeplo.io import store
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.network.model import DeepLO
from deeplo.odometry.baselines import kiss_icp_available, motion_alignment, run_baseline
from tests.helpers.cli import run
from tests.helpers.evaluate import refusal


@pytest.fixture(scope="module")
def sample_store(tmp_path_factory) -> str:
    """A small ingested KITTI-format sample: 00 (12 scans) and 01 (6 scans)."""
    folder = tmp_path_factory.mktemp("sample")
    run("make-sample", "--out", folder, "--frames", 12, "--held-out-frames", 6, "--robotcar-length", 0)
    url = str(folder / "kitti.zarr")
    run("ingest-kitti", "--root", folder / "kitti", "--sequences", "00,01", "--out", url, "--dask-workers", 1)
    return url


def save_checkpoint(
    path: Path, model: DeepLO, config: ModelConfig, projection: ProjectionParams, normals: NormalParams
) -> Path:
    """A checkpoint as the trainer writes it, as far as inference reads it."""
    torch.save(
        {
            "model": model.state_dict(),
            "architecture": config.as_dict(),
            "projection": projection.as_dict(),
            "normals": normals.as_dict(),
        },
        path,
    )
    return path


def test_infer_writes_chained_trajectories(sample_store, tmp_path):
    config = ModelConfig(width=8, feature=32, hidden=16)
    torch.manual_seed(0)
    model = DeepLO(config)
    layout = store.read_layout(store.open_group(sample_store, "00"))
    save_checkpoint(tmp_path / "model.pt", model, config, layout.projection, layout.normals)
    result = run(
        "infer",
        "--checkpoint",
        tmp_path / "model.pt",
        "--data",
        sample_store,
        "--sequences",
        "00,01",
        "--out",
        tmp_path / "pred",
        "--batch-size",
        4,
        "--device",
        "cpu",
    )
    assert "frames/s" in result.output and "infer 00:" in result.output  # the summary and the progress bar
    for name, n in (("00", 12), ("01", 6)):
        group = group_poses(sample_store, name)
        poses = np.load(tmp_path / "pred" / f"{name}.npy")
        assert poses.shape == (n, 4, 4)
        np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)
        node = store.open_group(sample_store, name)
        frames = [np.concatenate([node["vertex"][i], node["normal"][i]])[None] for i in (n - 2, n - 1)]
        with torch.no_grad():
            t, q = model.eval()(*(torch.from_numpy(f) for f in frames))
        np.testing.assert_allclose(relative(poses[-2], poses[-1])[:3, 3], t[0].double().numpy(), atol=1e-5)
        np.testing.assert_allclose(read_trajectory(tmp_path / "pred" / f"{name}.txt", group)[0], poses, atol=1e-9)
    run("infer", "--baseline", "identity", "--data", sample_store, "--sequences", "01", "--out", tmp_path / "identity")
    run(
        "evaluate",
        "--pred",
        tmp_path / "pred",
        "--method",
        "DeepLO",
        "--pred",
        tmp_path / "identity",
        "--method",
        "identity",
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "eval",
    )
    assert "| identity |" in (tmp_path / "eval" / "table.md").read_text()


def test_infer_refine_takes_a_guess_to_the_true_motion(sample_store, tmp_path):
    """Test-time refinement of each pair from a guess 0.36 m and 1.1 deg off ends within centimetres of the truth."""
    from deeplo.odometry.infer import refine_motions
    from deeplo.odometry.refine import RefineParams

    truth = group_poses(sample_store, "00").ground_truth
    truth = relative(truth[:-1], truth[1:])
    guess = truth @ pose_from_euler([0.3, -0.2, 0.0], [0.0, 0.0, 0.02])
    refined = refine_motions(sample_store, "00", guess, RefineParams(iterations=20))
    errors = np.linalg.norm(relative(truth, refined)[:, :3, 3], axis=1)
    assert np.median(errors) < 0.02, errors
    result = run(
        "infer",
        "--baseline",
        "identity",
        "--refine",
        2,
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "refined",
    )
    assert "(identity; refined, at most 2 iterations a pair)" in result.output


def test_alignment_baseline_chains_the_alignments_motions(sample_store, tmp_path):
    """`pipe infer --baseline alignment`: each pair's motion is the quick recipe's alignment alone on the pair's maps
    (its accuracy: tests/network/test_alignment.py)."""
    result = run(
        "infer",
        "--baseline",
        "alignment",
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "pred",
        "--device",
        "cpu",
    )
    assert "(alignment, " in result.output and "frames/s on cpu" in result.output
    poses = np.load(tmp_path / "pred" / "01.npy")
    node = store.open_group(sample_store, "01")
    frames = [torch.from_numpy(np.concatenate([node["vertex"][i], node["normal"][i]])[None]) for i in (4, 5)]
    with torch.no_grad():
        t, q = motion_alignment()(*frames)
    motion = relative(poses[-2], poses[-1])
    np.testing.assert_allclose(motion[:3, 3], t[0].double().numpy(), atol=1e-6)
    np.testing.assert_allclose(
        motion[:3, :3], Rotation.from_quat(q[0].double().numpy(), scalar_first=True).as_matrix(), atol=1e-6
    )
    with pytest.raises(ValueError, match="reads the store's maps"):
        run_baseline("alignment", group_poses(sample_store, "01"))


def test_infer_refuses_maps_of_other_parameters_and_foreign_checkpoints(sample_store, tmp_path):
    config = ModelConfig(width=8, feature=32, hidden=16)
    layout = store.read_layout(store.open_group(sample_store, "01"))
    coarse = ProjectionParams(res_h=1.0, res_v=1.0)
    checkpoint = save_checkpoint(tmp_path / "coarse.pt", DeepLO(config), config, coarse, layout.normals)
    args = (
        "infer",
        "--checkpoint",
        checkpoint,
        "--data",
        sample_store,
        "--sequences",
        "01",
        "--out",
        tmp_path / "pred",
        "--device",
        "cpu",
    )
    assert refusal(*args) == (
        f"Error: {sample_store}:01 has projection {layout.projection.as_dict()}, "
        f"but {checkpoint} was trained on projection {coarse.as_dict()} (--allow-other-maps uses it anyway)"
    )
    assert not (tmp_path / "pred").exists()  # refused before anything is written
    run(*args, "--allow-other-maps")
    assert np.load(tmp_path / "pred" / "01.npy").shape == (6, 4, 4)

    unchecked = tmp_path / "unchecked.pt"  # weights without the parameters of their training maps
    torch.save({"model": DeepLO(config).state_dict(), "architecture": config.as_dict()}, unchecked)
    assert "records no projection and normal parameters" in refusal("infer", "--checkpoint", unchecked, *args[3:])
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(checkpoint.read_bytes()[:1000])
    assert refusal("infer", "--checkpoint", corrupt, *args[3:]).startswith(f"Error: {corrupt}: not a deeplo checkpoint")


@pytest.mark.skipif(not kiss_icp_available(), reason="the optional kiss-icp package is not installed")
def test_kiss_icp_baseline(sample_store, tmp_path):
    run("infer", "--baseline", "kiss-icp", "--data", sample_store, "--sequences", "00", "--out", tmp_path)
    group = group_poses(sample_store, "00")
    poses = np.load(tmp_path / "00.npy")
    truth = np.linalg.inv(group.ground_truth[0]) @ group.ground_truth
    # 0.51 m measured: KISS-ICP slips along the generated street's ground rings while the car pulls away from rest
    # (0.5-0.9 m over its first 60 scans on seeds 0 and 1), and its KITTI scan correction bends the simulated scans
    assert np.abs(poses[:, :3, 3] - truth[:, :3, 3]).max() < 0.6
