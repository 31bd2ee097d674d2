"""The odometry tests' pair of simulated scans, as maps."""

from __future__ import annotations

import pytest

import deeplo


@pytest.fixture(scope="module")
def generated_pair(street_scans) -> dict:
    """Maps of two simulated HDL-64E scans of a street and their true ``T_t_t1`` (0.8 m, 1.5 deg of yaw)."""
    points_t, points_t1, truth = street_scans
    vertex_t, normal_t = deeplo.scan_maps(points_t)
    vertex_t1, _ = deeplo.scan_maps(points_t1)
    return {"vertex_t": vertex_t, "normal_t": normal_t, "vertex_t1": vertex_t1, "truth": truth}
