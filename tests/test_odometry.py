"""deeplo.maps, test-time refinement, deeplo.Odometry and `pipe odometry`."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import deeplo
from deeplo.geometry import invert, pose_from_euler
from deeplo.losses import unsupervised_terms
from deeplo.normals import NormalParams, compute_normals
from deeplo.projection import ProjectionParams, project
from deeplo.refine import RefineParams, refine
from deeplo.synth.kitti import simulate_hdl64
from deeplo.synth.scene import build_street


def test_import_deeplo_is_cheap_and_maps_needs_no_store():
    code = "import sys, deeplo; print(sorted({'torch', 'numba', 'zarr'} & set(sys.modules)))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-30, 30, (5000, 2)), rng.uniform(-2, 1, 5000)]).astype(np.float32)
    projection = ProjectionParams(fov_h=180.0, res_h=1.0)
    vertex, normal = deeplo.maps(points, projection, NormalParams(window_cols=5))
    expected, _ = project(points, projection)
    np.testing.assert_array_equal(vertex, expected)
    np.testing.assert_array_equal(normal, compute_normals(expected, NormalParams(window_cols=5), wraps=False))
    with_reflectance = np.column_stack([points, np.ones(len(points), np.float32)])
    np.testing.assert_array_equal(deeplo.maps(with_reflectance, projection, NormalParams(window_cols=5))[0], vertex)
    assert vertex.shape == (3, 26 * 2, 180)


@pytest.fixture(scope="module")
def generated_pair() -> dict:
    """Maps of two simulated HDL-64E scans of a street and their true ``T_t_t1`` (0.8 m, 1.5 deg of yaw)."""
    scene = build_street(np.column_stack([np.linspace(-60, 60, 241), np.zeros(241)]), seed=7)
    pose_t = pose_from_euler([0.0, 0.0, 1.73], [0.0, 0.0, 0.0])
    truth = pose_from_euler([0.8, 0.05, 0.01], [0.3, -0.2, 1.5], degrees=True)
    rng = np.random.default_rng(0)
    vertex_t, normal_t = deeplo.maps(simulate_hdl64(scene, pose_t, rng))
    vertex_t1, _ = deeplo.maps(simulate_hdl64(scene, pose_t @ truth, rng))
    return {"vertex_t": vertex_t, "normal_t": normal_t, "vertex_t1": vertex_t1, "truth": truth}


def pose_error(truth: np.ndarray, estimate: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``inv(truth) @ estimate``."""
    difference = invert(truth) @ estimate
    return float(np.linalg.norm(difference[:3, 3])), float(np.degrees(Rotation.from_matrix(difference[:3, :3]).magnitude()))


def icp_loss(pair: dict, pose: np.ndarray) -> float:
    """The training loss's L_icp of a pose on the pair."""
    tensors = [torch.from_numpy(pair[k])[None] for k in ("vertex_t", "normal_t", "vertex_t1")]
    return float(unsupervised_terms(*tensors, torch.from_numpy(pose)[None].float(), ProjectionParams())["icp"])


def test_refinement_recovers_a_known_motion_from_half_a_metre_and_two_degrees_off(generated_pair):
    truth, rng = generated_pair["truth"], np.random.default_rng(1)
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    for _ in range(4):  # random directions of the offset, each 0.5 m and 2 deg
        offset = [direction / np.linalg.norm(direction) * size for direction, size in ((rng.normal(size=3), 0.5),
                                                                                        (rng.normal(size=3), 2.0))]
        start = truth @ pose_from_euler(offset[0], offset[1], degrees=True)
        assert pose_error(truth, start)[0] > 0.49
        refined = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
        translation, rotation = pose_error(truth, refined)
        assert translation < 0.01 and rotation < 0.05, (translation, rotation)
        # it minimises the training loss itself, down to the truth's (which jumps by ~3% under mm-sized moves:
        # projective association is piecewise constant)
        assert icp_loss(generated_pair, refined) < 1.05 * icp_loss(generated_pair, truth) < 0.2 * icp_loss(generated_pair, start)


@pytest.mark.parametrize("offset", [2.0, -1.5])
def test_refinement_needs_the_coarse_gate_from_metres_off(generated_pair, offset):
    truth = generated_pair["truth"]
    start = truth @ pose_from_euler([offset, 0.0, 0.0], [0.0, 0.0, 0.0])
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    coarse = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
    fixed = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20, initial_distance=1.0))
    assert pose_error(truth, coarse)[0] < 0.01 and pose_error(truth, fixed)[0] > 0.05
