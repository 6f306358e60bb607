"""Inverse kinematics: round trips, warm starts, unreachable targets, planar targets, bad input."""

import numpy as np
import pytest
from dsbeam_control.kinematics import KinematicsError, make_tier, solve_ik, solve_ik_planar
from kin_helpers import random_configurations


@pytest.mark.parametrize('name', ['planar', 'exact_3d', 'first_order'])
def test_tip_to_configuration_to_tip(geometry, rng, name):
    tier = make_tier(name)
    planar = name != 'exact_3d'
    for x in random_configurations(geometry, rng, 15, bend=0.7, planar=planar):
        p, rot = tier.tip_pose(geometry, x)
        result = solve_ik(geometry, p, rot[:, 2], tier=name)
        assert result.converged, result.message
        assert result.position_error <= 1e-9 and result.direction_error <= 1e-9
        # x -> tip -> x': the solution reaches the same pose (x' may differ from x only where
        # the five-DOF tip pose cannot tell configurations apart, which the tier decides).
        p2, rot2 = tier.tip_pose(geometry, result.x)
        np.testing.assert_allclose(p2, p, atol=1e-9)
        np.testing.assert_allclose(rot2[:, 2], rot[:, 2], atol=1e-9)


def test_warm_start_converges_in_few_iterations(geometry, rng):
    tier = make_tier('exact_3d')
    for x in random_configurations(geometry, rng, 10, bend=0.7):
        p, rot = tier.tip_pose(geometry, x)
        seed = x + rng.normal(scale=1e-3, size=5)
        result = solve_ik(geometry, p, rot[:, 2], tier='exact_3d', seed=seed)
        assert result.converged and result.iterations <= 6
        np.testing.assert_allclose(result.x, x, atol=1e-6)


def test_target_on_the_workspace_boundary(geometry):
    # Fully extended and straight: the farthest point the arm reaches along z.
    result = solve_ik(geometry, [0, 0, geometry.length_max], [0, 0, 1])
    assert result.converged and result.x[0] == pytest.approx(geometry.length_max, abs=1e-12)
    # Fully retracted and straight.
    result = solve_ik(geometry, [0, 0, geometry.length_min], [0, 0, 1])
    assert result.converged and result.x[0] == pytest.approx(geometry.length_min, abs=1e-12)


@pytest.mark.parametrize('position,direction', [
    ([0, 0, 0.5], [0, 0, 1]),          # beyond the longest extension
    ([0, 0, 0.01], [0, 0, 1]),         # closer than the shortest extension
    ([0.2, 0, 0.1], [0, 0, -1]),       # beyond the bend limit at that reach
])
def test_unreachable_target_reports_the_closest_pose(geometry, position, direction):
    result = solve_ik(geometry, position, direction)
    assert not result.converged
    assert 'not reached' in result.message
    assert result.position_error > 1e-3
    # The closest pose found is a valid configuration, and the errors describe it.
    tier = make_tier('exact_3d')
    p, rot = tier.tip_pose(geometry, result.x)
    np.testing.assert_allclose(p, result.position, atol=1e-12)
    assert np.linalg.norm(p - position) == pytest.approx(result.position_error, rel=1e-9)


def test_planar_position_plus_tip_angle(geometry):
    tier = make_tier('planar')
    x = np.array([0.3, -10.0, 0, 15.0, 0])  # bending in the y-z plane (u_x only)
    p, rot = tier.tip_pose(geometry, x)
    tip_angle = np.arctan2(rot[1, 2], rot[2, 2])
    result = solve_ik_planar(geometry, [p[1], p[2]], tip_angle, tier='planar')
    assert result.converged
    np.testing.assert_allclose(tier.tip_pose(geometry, result.x)[0], p, atol=1e-9)


@pytest.mark.parametrize('position,direction,match', [
    ([0, 0, 0.2], [0, 0, 0], 'non-zero'),
    ([0, 0, float('nan')], [0, 0, 1], 'finite'),
    ([0, 0.2], [0, 0, 1], r'shape \(3,\)'),
    ([0, 0, 0.2], [0, 1], r'shape \(3,\)'),
    ('up', [0, 0, 1], 'numeric'),
])
def test_bad_targets_are_refused(geometry, position, direction, match):
    with pytest.raises(KinematicsError, match=match):
        solve_ik(geometry, position, direction)


def test_bad_seed_and_tier_are_refused(geometry):
    with pytest.raises(KinematicsError, match=r'shape \(5,\)'):
        solve_ik(geometry, [0, 0, 0.2], [0, 0, 1], seed=[0.2, 0])
    with pytest.raises(KinematicsError, match='unknown tier'):
        solve_ik(geometry, [0, 0, 0.2], [0, 0, 1], tier='fastest')
