"""What the synthetic-data tests share: a scene of one facade box."""

from __future__ import annotations

import numpy as np

from deeplo.synth import scene as sc


def one_box_scene(**primitives) -> sc.Scene:
    """A scene with one facade box of half extents (5, 2, 4) at (10, 0, 4), rotated 90 deg, plus extras."""
    empty = dict(
        boxes=sc.Boxes(np.array([[10.0, 0.0, 4.0]]), np.array([[5.0, 2.0, 4.0]]), np.array([np.pi / 2]),
                       np.array([sc.FACADE], np.int8)),
        cylinders=sc.Cylinders(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(0, np.int8)),
        spheres=sc.Spheres(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8)),
    )  # fmt: skip
    return sc.Scene(**{**empty, **primitives})
