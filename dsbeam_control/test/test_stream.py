"""The simulator's per-step paths, each against the full solve it stands in for.

Rack stream, float rack map, float Magnus tip, warm-started contact statics.
"""

import numpy as np
import pytest
from dsbeam_control.kinematics import (
    ConfigurationError,
    KinematicsError,
    configuration_from_racks,
    rack_lengths_exact,
    shape,
)
from dsbeam_control.kinematics.contact import SETTLE_ARC, PointContact
from dsbeam_control.kinematics.obstacles import Cylinder
from dsbeam_control.kinematics.racks import ExactRacksFloats, exact_lengths
from dsbeam_control.kinematics.statics import solve_statics
from dsbeam_control.kinematics.stream import (
    REFINE_STEPS,
    REFRESH_RATIO,
    TRACK_CONVERGE,
    TRACK_REANCHOR,
    TRACK_STEPS,
    RackStream,
)
from kin_helpers import random_configurations


def _smooth_path(geometry, rng, step=1e-4):
    """A seeded smooth configuration path whose racks move at most ``step`` per update.

    1e-4 m per update: the rack speed limit (0.05 m/s) at 500 Hz.
    """
    start, end = random_configurations(geometry, rng, 2, bend=0.9)
    travel = np.max(np.abs(rack_lengths_exact(geometry, end) - rack_lengths_exact(geometry,
                                                                                     start)))
    steps = max(2, int(np.ceil(travel * np.pi / 2 / step)) + 1)   # cosine profile peak speed
    s = (1 - np.cos(np.linspace(0, np.pi, steps))) / 2
    return start[None] + s[:, None] * (end - start)[None]


def test_float_rack_map_equals_the_numpy_one(geometry, rng):
    for nodes in (2, 4, 8):
        fast = ExactRacksFloats(geometry, nodes)
        for x in random_configurations(geometry, rng, 200):
            np.testing.assert_allclose(fast(x), exact_lengths(geometry, x, nodes), rtol=0,
                                       atol=1e-15)


@pytest.mark.parametrize('steps', [1, 3, 6, 16])
def test_float_magnus_tip_equals_the_numpy_integration(geometry, rng, steps):
    for x in random_configurations(geometry, rng, 100):
        p, r = shape.tip_pose_3d(x, steps)
        grid = np.linspace(0.0, x[0], steps + 1)
        positions, rotations = shape.integrate_profile(grid, x[1:3] + np.outer(grid, x[3:5]))
        np.testing.assert_allclose(p, positions[-1], rtol=0, atol=1e-14)
        np.testing.assert_allclose(r, rotations[-1], rtol=0, atol=1e-14)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-13)
    # Through straight (|u| = 0) and tiny curvatures: no division by zero, continuous.
    for k in (0.0, 1e-300, 1e-12, 1e-6):
        p, r = shape.tip_pose_3d(np.array([0.2, k, 0.0, 0.0, k]), steps)
        assert np.all(np.isfinite(p)) and abs(p[2] - 0.2) < 1e-9


def test_rack_stream_follows_full_solves_along_smooth_paths(geometry, rng):
    for _ in range(4):
        stream = RackStream(geometry)
        path = _smooth_path(geometry, rng)
        for x_true in path:
            q = rack_lengths_exact(geometry, x_true)
            x, residual, vector = stream.update(q)
            # At the rack speed limit and 500 Hz: within 1e-7 m of a full solve in rack space
            # (a seventieth of an encoder count; stream.py's stated accuracy).
            assert np.max(np.abs(rack_lengths_exact(geometry, x) - q)) < 1e-7
            assert abs(residual) < 1e-7 and np.max(np.abs(vector)) < 1e-7
        assert stream.anchors <= 2 + len(path) // stream.reanchor_every


def test_rack_sets_a_state_rate_apart_converge_like_full_solves(geometry, rng):
    # Rack sets 50 Hz apart along moves at the rack speed limit (up to 1 mm per update, where
    # update() re-anchors at nearly every step): track() stands in for that full solve per
    # update (what the simulator's and the controller's states took before) and must give its
    # answer within the state's budget: 5e-7 m of rack, as for its tip (shape_steps; a
    # fifteenth of an encoder count), with an anchor (a full solve) for a small share of the
    # updates. (A chord's fixed point from an anchor millimetres away is off the solution by
    # 1e-8 m mostly, by up to 1e-7 m at short L and strong bends, where the rack map is
    # ill-conditioned: the module docstring.)
    updates = anchors = 0
    for _ in range(4):
        stream = RackStream(geometry, reanchor_step=TRACK_REANCHOR)
        path = _smooth_path(geometry, rng, step=1e-3)
        previous = None
        for x_true in path:
            q = rack_lengths_exact(geometry, x_true)
            x, residual, vector = stream.track(q)
            # The full solve an anchor takes, from the previous estimate, on the same rack map.
            full = configuration_from_racks(geometry, q, nodes=stream.nodes, tol=1e-10,
                                            initial=previous)
            bound = 5e-7
            assert np.max(np.abs(exact_lengths(geometry, x, stream.nodes) - exact_lengths(
                geometry, full.x, stream.nodes))) < bound
            assert abs(residual - full.residual) < bound
            previous = x
        updates, anchors = updates + len(path), anchors + stream.anchors
    assert anchors <= 0.25 * updates, (anchors, updates)


@pytest.mark.parametrize('step, converge, steps, bounded, reanchor, nodes, share', [
    (1e-3, TRACK_CONVERGE, TRACK_STEPS, True, TRACK_REANCHOR, 4, 0.005),   # states at 50 Hz
    (2e-4, 1e-7, REFINE_STEPS, False, 2e-3, 8, 0.0005)])                 # the drives' check
def test_a_moving_stream_takes_its_jacobian_anew_instead_of_full_solves(
        geometry, step, converge, steps, bounded, reanchor, nodes, share):
    # Along a move the anchor's Jacobian grows stale and the chord steps contract ever more
    # slowly: with the Jacobian taken anew at a converged estimate once they contract by more
    # than REFRESH_RATIO, a moving stream needs a full solve only at its start (5 and 4 here,
    # the bounds leave room for a few more where another CPU rounds differently); without
    # (refresh_ratio inf) these paths take several times as many (30 and 9 here).
    counts = {}
    for ratio in (REFRESH_RATIO, float('inf')):
        rng = np.random.default_rng(20261213)       # the same paths for both
        updates = anchors = refreshes = 0
        for _ in range(4):
            stream = RackStream(geometry, nodes=nodes, reanchor_step=reanchor,
                                reanchor_every=10 ** 6, refresh_ratio=ratio)
            for x_true in _smooth_path(geometry, rng, step=step):
                q = rack_lengths_exact(geometry, x_true)
                if stream.propose(q, converge, steps, bounded) is None:
                    stream.anchor(q)
                else:
                    stream.accept()
                    np.testing.assert_allclose(exact_lengths(geometry, stream.x, nodes), q,
                                               rtol=0, atol=5e-7)
                updates += 1
            anchors, refreshes = anchors + stream.anchors, refreshes + stream.refreshes
        counts[ratio] = anchors, refreshes
    (anchors, refreshes), (without, none) = counts[REFRESH_RATIO], counts[float('inf')]
    assert anchors <= 4 + share * updates < without, (anchors, without, updates)
    assert refreshes > 0 and none == 0


def test_a_stream_refuses_a_refresh_ratio_that_is_not_positive(geometry):
    for bad in (0.0, -1.0, float('nan')):
        with pytest.raises(ValueError, match='refresh_ratio'):
            RackStream(geometry, refresh_ratio=bad)


def test_rack_stream_reanchors_on_a_jump_and_reports_inconsistency(geometry):
    stream = RackStream(geometry)
    a = rack_lengths_exact(geometry, [0.2, 1.0, 0.0, 0.0, 0.0])
    b = rack_lengths_exact(geometry, [0.3, -5.0, 3.0, 10.0, 0.0])     # far away
    stream.update(a)
    anchors = stream.anchors
    x, _, _ = stream.update(b)
    assert stream.anchors == anchors + 1
    np.testing.assert_allclose(rack_lengths_exact(geometry, x), b, atol=1e-10)
    # A rack set that breaks the sixth condition: the residual of the full least squares.
    broken = b + np.array([0, 0, 0, 3e-5, 3e-5, 3e-5])
    for _ in range(3):
        x, residual, _ = stream.update(broken)
    full = configuration_from_racks(geometry, broken)
    assert residual == pytest.approx(full.residual, rel=1e-3)
    np.testing.assert_allclose(x, full.x, rtol=0, atol=1e-6)


def test_rack_stream_refuses_bad_racks_and_keeps_its_state(geometry):
    stream = RackStream(geometry)
    q = rack_lengths_exact(geometry, [0.2, 1.0, 0.0, 0.0, 0.0])
    x0 = stream.update(q)[0].copy()
    for bad, error in (([np.nan] * 6, KinematicsError), ([0.2] * 5, KinematicsError),
                       (np.full(6, 0.9), ConfigurationError)):
        with pytest.raises(error):
            stream.update(bad)
        assert np.array_equal(stream.x, x0)          # a refusal leaves the state untouched
    # The same racks again: the same configuration (its racks to far below an encoder count).
    np.testing.assert_allclose(rack_lengths_exact(geometry, stream.update(q)[0]), q, rtol=0,
                               atol=1e-12)


def test_warm_started_contact_stream_matches_cold_solves(geometry):
    # A post at mid-span, the racks moving a little per step: every warm-started solve meets
    # the contact (no penetration beyond the tolerance) and agrees with a cold solve.
    contact = PointContact([Cylinder(np.array([0.018, 0.0, 0.10]), np.array([0.0, 1.0, 0.0]),
                                     0.01)], 100.0, 0.012)
    warm = None
    for k in range(25):
        x = np.array([0.22 + 0.0002 * k, 2.0 + 0.01 * k, 3.0, 0.0, 0.0])
        q = rack_lengths_exact(geometry, x)
        warm = solve_statics(geometry, racks=q, contact=contact, initial=warm,
                             contact_tol=1e-6)
        # The contact point meets the surface within the tolerance (node depths between two
        # grid nodes may exceed it by the chord's sag).
        assert contact.deepest(warm.s, warm.positions)[0][0] <= 1e-6
        assert contact.max_penetration(warm.positions) <= 1e-5
        if k % 8 == 0:
            # Within the settling tolerance of the contact point (contact.SETTLE_ARC): the
            # stream may lag the cold solve's point by up to 0.3 mm here.
            cold = solve_statics(geometry, racks=q, contact=contact, contact_tol=1e-6)
            assert abs(warm.contact_points[0][0] - cold.contact_points[0][0]) < SETTLE_ARC
            assert warm.contact_forces[0] == pytest.approx(cold.contact_forces[0], rel=1e-2)
            assert np.linalg.norm(warm.tip_position - cold.tip_position) < 3e-5
    assert warm.contact_forces[0] > 0
