"""`deeplo.Odometry`: the local map and the plane weight on a generated drive, a checkpoint's network as the
start of refinement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import deeplo
from deeplo import Odometry
from deeplo.config.model import ModelConfig
from deeplo.geometry.se3 import invert
from deeplo.io.formats import kitti
from deeplo.maps.normals import NormalParams
from deeplo.maps.projection import ProjectionParams
from deeplo.network.model import DeepLO
from deeplo.odometry.infer import predict_pair
from deeplo.odometry.odometry import DEFAULT_LOCAL_MAP
from deeplo.odometry.refine import RefineParams
from deeplo.synth.kitti import write_kitti_sequence
from tests.helpers.odometry import pose_error

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def rotation_errors_on_a_generated_drive(folder: Path, seed: int, **options) -> tuple[float, float]:
    """Mean per-pair and end-point rotation error (deg) of `Odometry(**options)` on a generated 30-scan drive."""
    truth = write_kitti_sequence(folder, "00", n_frames=30, seed=seed)
    odometry = Odometry(**options)
    for path in kitti.open_sequence(folder, "00").scan_paths:
        odometry.register_frame(kitti.read_scan(path).points)
    poses = odometry.poses
    per_pair = [
        pose_error(t, p)[1] for t, p in zip(invert(truth[:-1]) @ truth[1:], invert(poses[:-1]) @ poses[1:], strict=True)
    ]
    return float(np.mean(per_pair)), pose_error(truth[-1], poses[-1])[1]


def test_the_local_map_halves_scan_to_scan_heading_drift_on_a_generated_drive(tmp_path):
    (pair_1, end_1), (pair_map, end_map) = (
        rotation_errors_on_a_generated_drive(tmp_path / str(frames), 2, local_map=frames)
        for frames in (1, DEFAULT_LOCAL_MAP)
    )
    assert pair_map < 0.7 * pair_1 and end_map < 0.6 * end_1, (pair_1, end_1, pair_map, end_map)  # 0.0047 / 0.0078 deg


def test_the_plane_weight_halves_the_unweighted_rotation_error_per_pair(tmp_path):
    (unweighted, _), (weighted, _) = (
        rotation_errors_on_a_generated_drive(tmp_path / str(weight), 0, plane_weight=weight)
        for weight in (0.0, RefineParams.plane_weight)
    )
    assert weighted < 0.6 * unweighted, (weighted, unweighted)  # measured 0.0043 against 0.0095 deg
    with pytest.raises(ValueError, match="plane_weight"):
        RefineParams(plane_weight=-1.0)


def test_odometry_from_a_checkpoint_starts_at_the_network_refine_0_keeps_it(generated_pair, tmp_path):
    torch.manual_seed(0)
    config = ModelConfig(width=8, blocks=(1, 1), feature=32, hidden=16, groups=4)
    path = tmp_path / "tiny.pt"
    torch.save(
        {
            "model": DeepLO(config).state_dict(),
            "architecture": config.as_dict(),
            "projection": ProjectionParams().as_dict(),
            "normals": NormalParams().as_dict(),
        },
        path,
    )
    clouds = [generated_pair["vertex_t"].reshape(3, -1).T, generated_pair["vertex_t1"].reshape(3, -1).T]
    network = Odometry(checkpoint=path, refine=0)
    for cloud in clouds:
        network.register_frame(cloud)
    frames = [np.concatenate(deeplo.scan_maps(cloud)) for cloud in clouds]
    np.testing.assert_allclose(network.poses[1], predict_pair(network.model, *frames), atol=1e-9)
    refined = Odometry(checkpoint=path, refine=20)
    for cloud in clouds:
        refined.register_frame(cloud)
    assert (
        pose_error(generated_pair["truth"], refined.poses[1])[0]
        < 0.01
        < pose_error(generated_pair["truth"], network.poses[1])[0]
    )
    with pytest.raises(ValueError, match="was trained on"):
        Odometry(checkpoint=path, projection=ProjectionParams(fov_up=3.0))
