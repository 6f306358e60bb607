"""Inverse kinematics: round trips, warm starts, unreachable targets, planar targets, bad input."""

import numpy as np
import pytest
from dsbeam_control.kinematics import KinematicsError, make_tier, solve_ik, solve_ik_planar
from dsbeam_control.kinematics.configuration import (
    boundary_configurations,
    configuration_problem,
    uniform_configurations,
)
from dsbeam_control.kinematics.ik import start_table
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
        # The same configuration: the length to 1e-6 m and the curvature at both ends, u(0) = a
        # and u(L) = a + b L, to 1e-6 1/m (b itself is resolved only to 1e-6 / L 1/m^2 by the
        # pose: on a short arm the tolerance of 1e-9 m leaves it a few 1e-6 1/m^2).
        def ends(v):
            return np.concatenate([[v[0]], v[1:3], v[1:3] + v[3:5] * v[0]])
        np.testing.assert_allclose(ends(result.x), ends(x), atol=1e-6)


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


@pytest.mark.parametrize('name', ['planar', 'exact_3d'])
@pytest.mark.parametrize('sampler', [uniform_configurations, boundary_configurations])
def test_cold_start_converges_over_the_workspace_and_its_boundary(geometry, name, sampler):
    # No seed: the solver finds its own start (the table of cold starts). The targets are
    # reachable by construction, anywhere inside the limits or on them (full length, the bend
    # limit at either end of the arm, the corners where they meet).
    tier = make_tier(name)
    xs = sampler(geometry, np.random.default_rng(21), 60)
    if name == 'planar':
        xs[:, [2, 4]] = 0.0   # the planar tier's targets: bending in one plane
    # Arms curled into a loop are the solver's known limit (the kinematics benchmark: the few
    # targets of its sweeps left unsolved turn by 4.7 rad or more); near them the path of the
    # iteration depends on rounding. The rest converge, every one.
    s = np.linspace(0.0, 1.0, 201)[:, None]
    turning = [x[0] * np.mean(np.linalg.norm(x[1:3] + s * x[0] * x[3:5], axis=1)) for x in xs]
    xs = xs[np.array(turning) < 4.5]
    assert len(xs) >= 20
    for x in xs:
        p, rot = tier.tip_pose(geometry, x)
        result = solve_ik(geometry, p, rot[:, 2], tier=name, position_tol=1e-6,
                          direction_tol=1e-6)
        assert result.converged, (x, result.message)
        assert not configuration_problem(geometry, result.x)


def test_a_solution_on_the_length_limit_is_reached_without_crawling(geometry):
    # The arm at full length with a strong planar S-bend. Clipping the solver's steps back onto
    # the length limit used to cost 831 iterations here (steps that cross a limit are now
    # solved with the limit held).
    x = np.array([geometry.length_max, 30.485, 0.0, -67.119, 0.0])
    p, rot = make_tier('planar').tip_pose(geometry, x)
    result = solve_ik(geometry, p, rot[:, 2], tier='planar', position_tol=1e-6,
                      direction_tol=1e-6)
    assert result.converged and result.iterations <= 30, result
    assert result.x[0] == pytest.approx(geometry.length_max, abs=1e-6)


def test_start_table_picks_nearby_and_distinct_starts(geometry):
    tier = make_tier('exact_3d')
    table = start_table(geometry, tier)
    assert start_table(geometry, tier) is table   # built once per geometry and tier
    x = np.array([0.3, 10.0, -5.0, -20.0, 30.0])
    p, rot = tier.tip_pose(geometry, x)
    starts, distances = table.nearest(p, rot[:, 2], 6, 32, 0.25)
    assert len(starts) == 6 and np.all(np.diff(distances) >= 0)
    assert not any(configuration_problem(geometry, s) for s in starts)
    # Each distance is the IK residual at that start, of the model the table holds (the
    # tier's coarse one: exact_3d at eight Magnus steps).
    assert tier.coarse is not None
    for start, distance in zip(starts, distances, strict=True):
        q, r = tier.coarse.tip_pose(geometry, start)
        residual = np.concatenate([q - p, (r[:, 2] - rot[:, 2]) * 0.1])
        assert np.linalg.norm(residual) == pytest.approx(distance, rel=1e-9, abs=1e-15)
    scaled = np.column_stack([(starts[:, 0] - geometry.length_min)
                              / (geometry.length_max - geometry.length_min),
                              starts[:, 1:3] / geometry.max_curvature,
                              (starts[:, 1:3] + starts[:, 3:5] * starts[:, :1])
                              / geometry.max_curvature])
    gaps = np.linalg.norm(scaled[:, None] - scaled[None], axis=2)
    assert np.all(gaps[~np.eye(6, dtype=bool)] >= 0.25)
    # Without a spread the nearest come first, whatever their configurations.
    nearest, near_distances = table.nearest(p, rot[:, 2], 3)
    assert near_distances[0] == pytest.approx(distances[0]) and len(nearest) == 3


@pytest.mark.parametrize('sampler', [uniform_configurations, boundary_configurations])
def test_configuration_samplers_stay_inside_the_limits(geometry, sampler):
    xs = sampler(geometry, np.random.default_rng(3), 2000)
    assert xs.shape == (2000, 5)
    assert not any(configuration_problem(geometry, x) for x in xs)
    u0 = np.linalg.norm(xs[:, 1:3], axis=1)
    u1 = np.linalg.norm(xs[:, 1:3] + xs[:, 3:5] * xs[:, :1], axis=1)
    on_bend_limit = np.maximum(u0, u1) >= geometry.max_curvature * (1 - 1e-8)
    if sampler is boundary_configurations:
        # Every one on the bend limit at an end; a quarter at either length limit.
        assert on_bend_limit.all()
        assert 0.2 < np.mean(xs[:, 0] == geometry.length_max) < 0.3
        assert 0.2 < np.mean(xs[:, 0] == geometry.length_min) < 0.3
    else:
        assert not on_bend_limit.any()
        assert xs[:, 0].min() < geometry.length_min + 0.01 and xs[:, 0].max() > (
            geometry.length_max - 0.01)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match='count must be a positive integer'):
            sampler(geometry, np.random.default_rng(3), bad)


def test_start_table_has_no_start_for_a_target_at_an_overflowing_distance(geometry):
    table = start_table(geometry, make_tier('planar'))
    starts, distances = table.nearest(np.array([0.0, 0.0, 1e200]), np.array([0.0, 0.0, 1.0]),
                                      6, 32, 0.25)
    assert starts.shape == (0, 5) and distances.shape == (0,)


def _tried(x, converged, iterations):
    from dsbeam_control.kinematics.ik import IKResult
    return IKResult(np.asarray(x, dtype=float), converged, 1e-3, 1e-3, iterations,
                    np.zeros(3), np.eye(3), '')


def test_a_try_that_ran_out_of_iterations_restarts_from_its_end_a_few_times():
    from dsbeam_control.kinematics import ik
    tries = []
    starts = ik.resumed_starts(tries, [0.2, 1, 2, 3, 4], 60)
    assert next(starts)[0] == [0.2, 1, 2, 3, 4]
    for k in range(ik.RESTARTS):          # each time out of iterations: again from its end
        tries.append((_tried([0.2, k, 0, 0, 0], False, 60), 60))
        x, cap = next(starts)
        np.testing.assert_array_equal(x, [0.2, k, 0, 0, 0])
        assert cap == 60
    tries.append((_tried([0.2, 9, 0, 0, 0], False, 60), 60))
    assert list(starts) == []             # at most RESTARTS restarts
    for ended in (_tried([0.2, 0, 0, 0, 0], True, 7), _tried([0.2, 0, 0, 0, 0], False, 31)):
        tries = []
        starts = ik.resumed_starts(tries, [0.2, 0, 0, 0, 0], 60)
        next(starts)
        tries.append((ended, 60))         # converged, or stopped with no descent left
        assert list(starts) == []
