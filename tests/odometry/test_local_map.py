"""The local map (`deeplo.odometry.local_map`): rendering scans, nearest wins, its normals."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.geometry.se3 import pose_from_euler
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams
from deeplo.odometry.local_map import LocalMap

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def test_a_scan_rendered_at_its_own_pose_is_its_own_maps_and_the_nearest_wins(generated_pair):
    vertex, normal = generated_pair["vertex_t"], generated_pair["normal_t"]
    somewhere = pose_from_euler([30.0, -4.0, 1.0], [1.0, -2.0, 40.0], degrees=True)
    local_map = LocalMap(2, ProjectionParams(), NormalParams())
    local_map.add(vertex, somewhere)
    rendered, rendered_normal = local_map.render(somewhere)
    np.testing.assert_allclose(rendered, vertex, atol=1e-4)  # float64 moves there and back
    assert (np.abs(rendered).sum(0) > 0).sum() == (np.abs(vertex).sum(0) > 0).sum()
    np.testing.assert_allclose(rendered_normal, normal, atol=1e-3)
    # the next scan, 0.8 m on, seen from its own (true) pose: its pixels are its own or the nearer of the two
    later = somewhere @ generated_pair["truth"]
    local_map.add(generated_pair["vertex_t1"], later)
    both, _ = local_map.render(later)
    own = generated_pair["vertex_t1"]
    own_range, both_range = np.linalg.norm(own, axis=0), np.linalg.norm(both, axis=0)
    assert (both_range[own_range > 0] <= own_range[own_range > 0] + 1e-3).all()
    assert (both_range > 0).sum() > (own_range > 0).sum()  # the earlier scan fills pixels this one left empty
    local_map.add(vertex, somewhere)  # a third scan: the oldest leaves
    assert len(local_map) == 2
    with pytest.raises(ValueError, match="at least one scan"):
        LocalMap(0, ProjectionParams(), NormalParams())


def test_the_local_maps_normals_are_those_of_its_rendered_vertex_map(generated_pair):
    local_map = LocalMap(2, ProjectionParams(), NormalParams())
    local_map.add(generated_pair["vertex_t"], np.eye(4))
    local_map.add(generated_pair["vertex_t1"], generated_pair["truth"])
    vertex, normal = local_map.render(pose_from_euler([0.4, 0.1, 0.0], [0.0, 0.0, 0.7], degrees=True))
    assert (np.abs(vertex).sum(0) > 0).mean() > 0.3
    np.testing.assert_array_equal(normal, compute_normals(vertex, NormalParams()))
