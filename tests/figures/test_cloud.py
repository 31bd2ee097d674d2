"""Point clouds of the figures (`deeplo.figures.cloud`)."""

from __future__ import annotations

import numpy as np

from deeplo.figures.cloud import write_ply
from tests.helpers.figures import read_ply


def test_write_ply_round_trip(tmp_path):
    points = np.random.default_rng(0).normal(size=(10, 3))
    colours = np.arange(30, dtype=np.uint8).reshape(10, 3)
    _, vertices = read_ply(write_ply(tmp_path / "a.ply", points, colours))
    np.testing.assert_allclose(vertices["x"], points[:, 0].astype(np.float32))
    np.testing.assert_array_equal(vertices["blue"], colours[:, 2])
