"""The synthetic street (`deeplo.synth.scene`): rays hit the ground, facades, poles and trees where they are;
facades on both sides, a clear path."""

from __future__ import annotations

import numpy as np
import pytest

from deeplo.synth import scene as sc
from deeplo.synth.trajectory import SENSOR_HEIGHT
from tests.helpers.synth import one_box_scene


def test_ray_down_hits_ground(street, poses):
    hits = street.cast(poses[10, :3, 3], np.array([[0.0, 0.0, -1.0]]))
    assert hits.label[0] == sc.GROUND
    assert hits.range[0] == pytest.approx(poses[10, 2, 3])
    np.testing.assert_allclose(hits.normal[0], [0.0, 0.0, 1.0])
    assert poses[10, 2, 3] == pytest.approx(SENSOR_HEIGHT, abs=0.05)


def test_ray_hits_known_facade_with_its_normal():
    # Rotated by 90 deg, the box's facing side (local x = -5) is the plane world x = 10 - 2 = 8.
    scene = one_box_scene()
    origins = np.array([[0.0, 0.0, 1.73], [0.0, 0.0, 1.73], [20.0, 3.0, 1.0]])
    directions = np.array([[1.0, 0.0, 0.0], [8.0, 3.0, 0.0], [-1.0, 0.0, 0.0]])
    hits = scene.cast(origins, directions)
    np.testing.assert_allclose(hits.range, [8.0, np.hypot(8.0, 3.0), 8.0])
    np.testing.assert_allclose(hits.normal, [[-1, 0, 0], [-1, 0, 0], [1, 0, 0]], atol=1e-12)
    np.testing.assert_array_equal(hits.label, [sc.FACADE] * 3)
    over = scene.cast(np.array([0.0, 0.0, 1.73]), np.array([[1.0, 0.0, 0.8]]))  # passes above the roof
    assert over.label[0] == sc.NO_HIT and np.isinf(over.range[0])


def test_cylinder_and_sphere_hits():
    scene = one_box_scene(
        cylinders=sc.Cylinders(np.array([[0.0, 5.0]]), np.array([0.5]), np.array([[0.0, 3.0]]),
                               np.array([sc.POLE], np.int8)),
        spheres=sc.Spheres(np.array([[0.0, -5.0, 4.0]]), np.array([1.0]), np.array([sc.TREE], np.int8)),
    )  # fmt: skip
    origins = np.array([[0.0, 0.0, 1.0], [0.0, 5.0, 10.0], [0.0, 0.0, 4.0]])
    directions = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
    hits = scene.cast(origins, directions)
    np.testing.assert_allclose(hits.range, [4.5, 7.0, 4.0])
    np.testing.assert_allclose(hits.normal, [[0, -1, 0], [0, 0, 1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_array_equal(hits.label, [sc.POLE, sc.POLE, sc.TREE])


def test_street_has_facades_on_both_sides_and_clear_path(street, poses):
    origins = poses[::10, :3, 3]
    lateral = poses[::10, :3, 1]  # the vehicle's left axis in the world
    for side in (1.0, -1.0):
        hits = street.cast(origins, side * lateral)
        facade = hits.label == sc.FACADE
        assert facade.mean() > 0.4
        facing = np.einsum("ij,ij->i", hits.normal[facade], side * lateral[facade])
        assert np.all(facing < 0.0) and np.mean(facing < -0.9) > 0.8  # mostly fronts, some side walls
        assert np.all(hits.normal[facade, 2] == 0.0)
        assert hits.range[facade].min() >= sc.BUILDING_CLEARANCE
    # Nothing within 1.5 m of the path, at any height a vehicle occupies.
    angles = np.radians(np.arange(0, 360, 15))
    fan = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
    for z in (0.3, 1.0, 1.73):
        o = np.repeat(poses[:, :3, 3] * [1, 1, 0] + [0, 0, z], len(fan), axis=0)
        assert np.all(street.cast(o, np.tile(fan, (len(poses), 1)), max_range=1.5).label == sc.NO_HIT)
    labels = set(np.concatenate([street.boxes.label, street.cylinders.label, street.spheres.label]).tolist())
    assert labels == {sc.FACADE, sc.CAR, sc.POLE, sc.TREE}
