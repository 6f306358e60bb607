"""Obstacle types: distances against independent formulas, held-normal depth, markers, registry."""

import dataclasses
from typing import ClassVar

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
from dsbeam_control.kinematics.contact import PointContact
from dsbeam_control.kinematics.obstacles import (
    OBSTACLE_TYPES,
    Box,
    Cylinder,
    Field,
    Obstacle,
    Plane,
    Sphere,
    register,
)
from dsbeam_control.kinematics.so3 import (
    exp_so3,
    matrix_from_quaternion,
    quaternion_aligning_z,
)
from dsbeam_control.kinematics.statics import solve_statics

RNG_SEEDS = (0, 1, 2)


def _unit(v):
    return v / np.linalg.norm(v)


def _examples(rng):
    """One obstacle of every registered kind, with random parameters."""
    return {
        'sphere': Sphere(rng.normal(size=3) * 0.1, rng.uniform(0.01, 0.2)),
        'cylinder': Cylinder(rng.normal(size=3) * 0.1, _unit(rng.normal(size=3)),
                             rng.uniform(0.01, 0.2)),
        'plane': Plane(rng.normal(size=3) * 0.1, _unit(rng.normal(size=3))),
        'box': Box(rng.normal(size=3) * 0.1, rng.uniform(0.01, 0.3, size=3),
                   rng.normal(size=3)),
    }


def _reference_distance(ob, p):
    """Signed distance by a formula independent of the types' code."""
    if isinstance(ob, Sphere):
        return np.linalg.norm(p - ob.center) - ob.radius
    if isinstance(ob, Cylinder):
        return np.linalg.norm(np.cross(p - ob.point, ob.axis)) - ob.radius
    if isinstance(ob, Plane):
        return (p - ob.point) @ ob.normal
    local = exp_so3(ob.rotation).T @ (p - ob.center)
    half = ob.size / 2
    nearest = np.clip(local, -half, half)
    if np.any(np.abs(local) > half):
        return np.linalg.norm(local - nearest)
    return -np.min(half - np.abs(local))


def test_every_kind_of_the_registry_is_tested():
    assert set(OBSTACLE_TYPES) == {'sphere', 'cylinder', 'plane', 'box'}


@pytest.mark.parametrize('seed', RNG_SEEDS)
def test_signed_distance_normal_and_held_normal_depth(seed):
    rng = np.random.default_rng(seed)
    for kind, ob in _examples(rng).items():
        points = rng.normal(size=(200, 3)) * 0.2
        distance, normal = ob.signed_distance(points)
        reference = [_reference_distance(ob, p) for p in points]
        np.testing.assert_allclose(distance, reference, atol=1e-12, err_msg=kind)
        np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1.0, atol=1e-12)
        depth, _ = ob.penetration(points, 0.01)
        np.testing.assert_allclose(depth, 0.01 - distance, atol=1e-15)
        # The normal is the distance's gradient: a small step along it adds the step.
        step = 1e-6
        moved, _ = ob.signed_distance(points + step * normal)
        away = np.abs(distance) > 1e-3        # off the box's inner ridges and the axes
        np.testing.assert_allclose(moved[away] - distance[away], step, atol=1e-9, err_msg=kind)
        # At the point itself the held-normal depth is the penetration (support function).
        for p, n, d in zip(points, normal, depth, strict=True):
            assert ob.depth_along(p, n, 0.01) == pytest.approx(d, abs=1e-12), kind


def test_box_faces_edges_and_corners():
    box = Box(np.zeros(3), np.array([0.2, 0.4, 0.6]), np.zeros(3))
    points = np.array([[0.3, 0, 0], [0, -0.5, 0], [0.2, 0.3, 0], [0.2, 0.3, 0.4],
                       [0.05, 0, 0], [0, 0, -0.25]])
    distance, normal = box.signed_distance(points)
    np.testing.assert_allclose(distance, [0.2, 0.3, np.hypot(0.1, 0.1), np.sqrt(3) * 0.1,
                                          -0.05, -0.05], atol=1e-15)
    np.testing.assert_allclose(normal[:2], [[1, 0, 0], [0, -1, 0]])
    np.testing.assert_allclose(normal[3], np.ones(3) / np.sqrt(3))
    np.testing.assert_allclose(normal[4:], [[1, 0, 0], [0, 0, -1]])


@pytest.mark.parametrize('seed', RNG_SEEDS)
def test_markers_place_and_turn_the_primitive(seed):
    rng = np.random.default_rng(seed)
    shapes = {k: ob.marker() for k, ob in _examples(rng).items()}
    obs = _examples(np.random.default_rng(seed))
    assert {k: m.shape for k, m in shapes.items()} == {
        'sphere': 'sphere', 'cylinder': 'cylinder', 'plane': 'cube', 'box': 'cube'}
    z = np.array([0.0, 0.0, 1.0])
    rot = {k: matrix_from_quaternion(*m.orientation) for k, m in shapes.items()}
    np.testing.assert_allclose(rot['cylinder'] @ z, obs['cylinder'].axis, atol=1e-12)
    np.testing.assert_allclose(rot['plane'] @ z, obs['plane'].normal, atol=1e-12)
    np.testing.assert_allclose(rot['box'], exp_so3(obs['box'].rotation), atol=1e-12)
    np.testing.assert_allclose(shapes['box'].scale, obs['box'].size)
    np.testing.assert_allclose(shapes['sphere'].scale, [2 * obs['sphere'].radius] * 3)


@pytest.mark.parametrize('direction', [[0, 0, 1], [0, 0, -1], [1, 0, 0], [1e-14, 0, -1],
                                       [0.3, -0.4, 0.5]])
def test_quaternion_aligning_z_is_a_rotation_onto_the_direction(direction):
    d = _unit(np.array(direction, dtype=float))
    q = quaternion_aligning_z(d)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(matrix_from_quaternion(*q) @ [0, 0, 1], d, atol=1e-12)


def test_registry_refuses_a_kind_twice_and_unknown_field_kinds():
    with pytest.raises(ValueError, match='registered twice'):
        register(Sphere)

    @dataclasses.dataclass(frozen=True, eq=False)
    class Odd(Obstacle):
        kind: ClassVar[str] = 'odd'
        FIELDS: ClassVar[dict] = {'where': Field('somewhere')}
        where: np.ndarray
    with pytest.raises(ValueError, match='unknown kind'):
        register(Odd)
    assert 'odd' not in OBSTACLE_TYPES


def test_a_box_edge_holds_the_arm_like_a_post_of_the_same_reach():
    # The wrap scene's post (cylinder, surface 8 mm from the axis) and a box turned so that its
    # edge is there too: a line contact across the arm in both, the same statics.
    geometry = ArmGeometry.default()
    q = rack_lengths_exact(geometry, [0.2, 0, 0, 0, 0])
    half = 0.01 * np.sqrt(2)
    post = Cylinder(np.array([0.018, 0, 0.1]), np.array([0.0, 1, 0]), 0.01)
    edge = Box(np.array([0.008 + half, 0, 0.1]), np.array([0.02, 0.1, 0.02]),
               np.array([0, np.pi / 4, 0]))
    results = [solve_statics(geometry, racks=q, contact=PointContact([ob], 100.0, 0.012),
                             contact_tol=1e-7) for ob in (post, edge)]
    for result in results:
        assert result.contact_forces[0] > 0
        assert PointContact([edge], 100.0, 0.012).max_penetration(result.positions) < 1e-5
    np.testing.assert_allclose(results[1].positions, results[0].positions, atol=2e-6)
    assert results[1].contact_forces[0] == pytest.approx(results[0].contact_forces[0], rel=1e-3)
