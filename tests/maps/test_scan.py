"""`deeplo.scan_maps` (`deeplo.maps.scan`): a scan's maps, without a store or torch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import deeplo
from deeplo.maps.normals import NormalParams, compute_normals
from deeplo.maps.projection import ProjectionParams, project

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # torch on one thread (tests/conftest.py)


def test_import_deeplo_is_cheap_and_maps_needs_no_store():
    code = "import sys, deeplo; print(sorted({'torch', 'numba', 'zarr'} & set(sys.modules)))"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    )
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-30, 30, (5000, 2)), rng.uniform(-2, 1, 5000)]).astype(np.float32)
    projection = ProjectionParams(fov_h=180.0, res_h=1.0)
    vertex, normal = deeplo.scan_maps(points, projection, NormalParams(window_cols=5))
    expected, _ = project(points, projection)
    np.testing.assert_array_equal(vertex, expected)
    np.testing.assert_array_equal(normal, compute_normals(expected, NormalParams(window_cols=5), wraps=False))
    with_reflectance = np.column_stack([points, np.ones(len(points), np.float32)])
    np.testing.assert_array_equal(
        deeplo.scan_maps(with_reflectance, projection, NormalParams(window_cols=5))[0], vertex
    )
    assert vertex.shape == (3, 26 * 2, 180)
