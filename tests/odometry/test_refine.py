"""Test-time refinement (`deeplo.odometry.refine`): it recovers known motions, solves the loss's own
association, and needs its coarse gate from metres off."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import deeplo
from deeplo.geometry.se3 import pose_from_euler
from deeplo.maps.projection import ProjectionParams
from deeplo.odometry.refine import RefineParams, refine
from deeplo.training.losses import unsupervised_terms
from tests.helpers.odometry import pose_error

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def icp_loss(pair: dict, pose: np.ndarray) -> float:
    """The training loss's L_icp of a pose on the pair."""
    tensors = [torch.from_numpy(pair[k])[None] for k in ("vertex_t", "normal_t", "vertex_t1")]
    return float(unsupervised_terms(*tensors, torch.from_numpy(pose)[None].float(), ProjectionParams())["icp"])


def test_refinement_recovers_a_known_motion_from_half_a_metre_and_two_degrees_off(generated_pair):
    truth, rng = generated_pair["truth"], np.random.default_rng(1)
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    for _ in range(4):  # random directions of the offset, each 0.5 m and 2 deg
        offset = [
            direction / np.linalg.norm(direction) * size
            for direction, size in ((rng.normal(size=3), 0.5), (rng.normal(size=3), 2.0))
        ]
        start = truth @ pose_from_euler(offset[0], offset[1], degrees=True)
        assert pose_error(truth, start)[0] > 0.49
        refined, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
        translation, rotation = pose_error(truth, refined)
        assert translation < 0.01 and rotation < 0.05, (translation, rotation)
        # it minimises the training loss itself, down to the truth's (which jumps by ~3% under mm-sized moves:
        # projective association is piecewise constant)
        assert (
            icp_loss(generated_pair, refined)
            < 1.05 * icp_loss(generated_pair, truth)
            < 0.2 * icp_loss(generated_pair, start)
        )


@pytest.mark.parametrize("plane_weight", [0.0, RefineParams.plane_weight])
def test_the_solvers_normal_equations_are_those_of_the_losss_association(generated_pair, plane_weight):
    """`refine.normal_equations` against the same sums built from `deeplo.training.losses.associate` in torch, on 1
    and 2 threads."""
    from concurrent.futures import ThreadPoolExecutor

    from deeplo.maps.projection import _constants
    from deeplo.odometry.refine import normal_equations
    from deeplo.training.losses import associate

    params, projection = RefineParams(plane_weight=plane_weight), ProjectionParams()
    points = generated_pair["vertex_t1"].reshape(3, -1)
    points = np.ascontiguousarray(points[:, np.abs(points).sum(0) > 0])
    pose = generated_pair["truth"] @ pose_from_euler([0.3, -0.1, 0.05], [0.5, 0.2, -1.0], degrees=True)
    for gate in (params.initial_distance, params.max_distance):
        pairs = associate(
            *(torch.from_numpy(generated_pair[k])[None] for k in ("vertex_t", "normal_t")),
            torch.from_numpy(points)[None],
            torch.from_numpy(pose)[None].float(),
            projection,
        )
        kept = pairs.kept(gate)[0]
        normal, moved, residual = (
            value[0][..., kept].double() for value in (pairs.normal, pairs.moved, pairs.residual)
        )
        jacobian = torch.cat([normal, torch.linalg.cross(moved, normal, dim=0)])
        weight = (normal * moved).sum(0).abs() ** plane_weight / residual.abs().clamp_min(params.l1_floor)
        expected = ((jacobian * weight) @ jacobian.T).numpy(), ((jacobian * weight) @ residual).numpy()
        equations = (
            generated_pair["vertex_t"],
            generated_pair["normal_t"],
            points,
            pose,
            (*_constants(projection), projection.wraps),
            gate,
            params,
        )
        with ThreadPoolExecutor(2) as pool:
            results = [normal_equations(*equations), normal_equations(*equations, pool)]
        (hessian, gradient, count, absolute), again = results
        assert count == int(kept.sum()) > 10000
        np.testing.assert_allclose(absolute, float(residual.abs().sum()), rtol=1e-4)
        np.testing.assert_allclose(hessian, expected[0], rtol=1e-4, atol=1e-6 * np.abs(expected[0]).max())
        np.testing.assert_allclose(gradient, expected[1], rtol=1e-4, atol=1e-6 * np.abs(expected[1]).max())
        for mine, other in zip(results[0], again, strict=True):
            np.testing.assert_array_equal(mine, other)  # the chunks are summed in one order on any number of threads


@pytest.mark.parametrize("offset", [2.5, -1.75])
def test_refinement_needs_the_coarse_gate_from_metres_off(generated_pair, offset):
    truth = generated_pair["truth"]
    start = truth @ pose_from_euler([offset, 0.0, 0.0], [0.0, 0.0, 0.0])
    maps_of_pair = [generated_pair[k] for k in ("vertex_t", "normal_t", "vertex_t1")]
    coarse, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20))
    fixed, _ = refine(*maps_of_pair, start, ProjectionParams(), RefineParams(iterations=20, initial_distance=1.0))
    assert pose_error(truth, coarse)[0] < 0.01 and pose_error(truth, fixed)[0] > 0.05


def test_a_turn_of_a_fraction_of_a_pixel_is_the_objectives_minimum_from_either_side():
    """On KITTI 00 11-60 both deeplo and KISS-ICP turn 5-8 % less than the ground truth per pair (docs/results.md); on a
    simulated pair with exact truth, a 0.2 deg turn (0.4 of a 0.5 deg pixel) is no such minimum: the minimum
    from no turn and from twice the turn is the same and within 2 % of the truth, and the default stopping rule
    ends within 6 % of it (5.7 % measured)."""
    from deeplo.synth.kitti import simulate_hdl64
    from deeplo.synth.scene import build_street

    scene = build_street(np.column_stack([np.linspace(-60, 60, 241), np.zeros(241)]), seed=7)
    pose_t = pose_from_euler([0.0, 0.0, 1.73], [0.0, 0.0, 0.0])
    truth = pose_from_euler([0.9, 0.0, 0.0], [0.0, 0.0, 0.2], degrees=True)
    rng = np.random.default_rng(0)
    (vertex_t, normal_t), (vertex_t1, _) = (
        deeplo.scan_maps(simulate_hdl64(scene, pose, rng)) for pose in (pose_t, pose_t @ truth)
    )

    def turn(start_deg: float, params: RefineParams) -> float:
        start = pose_from_euler([0.9, 0.0, 0.0], [0.0, 0.0, start_deg], degrees=True)
        pose, _ = refine(vertex_t, normal_t, vertex_t1, start, ProjectionParams(), params)
        return float(np.degrees(Rotation.from_matrix(pose[:3, :3]).as_rotvec()[2]))

    converged = RefineParams(iterations=50, tolerance=1e-6)
    from_none, from_twice = turn(0.0, converged), turn(0.4, converged)
    assert abs(from_none - from_twice) < 1e-3 and abs(from_none - 0.2) < 0.004, (from_none, from_twice)
    assert abs(turn(0.0, RefineParams()) - 0.2) < 0.012
