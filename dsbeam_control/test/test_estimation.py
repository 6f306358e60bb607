"""Racks to configuration: round trips, the consistency residual, sensitivity, refusals."""

import numpy as np
import pytest
from dsbeam_control.kinematics import (
    TIER_NAMES,
    ConfigurationError,
    KinematicsError,
    configuration_from_racks,
    encoder_sensitivity,
    make_tier,
    rack_lengths_exact,
    rack_lengths_first_order,
)
from dsbeam_control.kinematics.configuration import configuration_problem
from dsbeam_control.kinematics.estimation import (
    COLUMN_SCALE,
    consistency_direction,
    inverse_and_direction,
)
from dsbeam_control.kinematics.racks import rack_jacobian
from kin_helpers import random_configurations


def test_round_trip_x_q_x_exact(geometry, rng):
    for x in random_configurations(geometry, rng, 200):
        est = configuration_from_racks(geometry, rack_lengths_exact(geometry, x))
        # x is recovered to 1e-9 in every component of [m, 1/m, 1/m^2] scaled by L powers.
        scale = np.array([1, x[0], x[0], x[0] ** 2, x[0] ** 2])
        np.testing.assert_allclose(est.x * scale, x * scale, atol=1e-10)
        assert abs(est.residual) < 1e-13


def test_round_trip_x_q_x_first_order_is_closed_form(geometry, rng):
    # The start (the closed-form first-order inverse) is already the answer: the first
    # Gauss-Newton step only confirms it.
    for x in random_configurations(geometry, rng, 100):
        est = configuration_from_racks(geometry, rack_lengths_first_order(geometry, x),
                                       rack_map='first_order')
        scale = np.array([1, x[0], x[0], x[0] ** 2, x[0] ** 2])
        np.testing.assert_allclose(est.x * scale, x * scale, atol=1e-11)
        assert est.iterations == 1


@pytest.mark.parametrize('tier', TIER_NAMES)
def test_round_trip_for_every_tier(geometry, rng, tier):
    # x -> q -> x with each tier's own rack map, and q -> x -> q back.
    model = make_tier(tier)
    for x in random_configurations(geometry, rng, 8 if tier != 'reference' else 3, bend=0.8):
        q = model.rack_lengths(geometry, x)
        est = configuration_from_racks(geometry, q, rack_map=model, tol=1e-13)
        scale = np.array([1, x[0], x[0], x[0] ** 2, x[0] ** 2])
        np.testing.assert_allclose(est.x * scale, x * scale, atol=1e-9)
        np.testing.assert_allclose(model.rack_lengths(geometry, est.x), q, atol=1e-11)


def test_round_trip_q_x_q_of_a_consistent_rack_set(geometry, rng):
    for x in random_configurations(geometry, rng, 50):
        q = rack_lengths_exact(geometry, x)
        est = configuration_from_racks(geometry, q)
        np.testing.assert_allclose(rack_lengths_exact(geometry, est.x), q, atol=1e-13)


def test_inconsistent_racks_report_the_injected_residual(geometry, rng):
    # A rack set off the consistent manifold by delta along the consistency direction gives
    # back the same configuration and a residual of delta (least squares in rack space).
    # Inside the bend limit: the least-squares estimate moves at second order in delta.
    for x in random_configurations(geometry, rng, 30, bend=0.9):
        q = rack_lengths_exact(geometry, x)
        n = consistency_direction(rack_jacobian(geometry, x))
        for delta in (1e-6, -3e-5, 2e-4):
            est = configuration_from_racks(geometry, q + delta * n)
            assert abs(est.residual - delta) < 1e-3 * abs(delta) + 1e-12
            np.testing.assert_allclose(est.x[0], x[0], atol=1e-6 * abs(delta) / 1e-6)


def test_consistency_direction_is_mostly_the_convergent_sum(geometry):
    n = consistency_direction(rack_jacobian(geometry, [0.2, 0, 0, 0, 0]))
    # Straight arm: sum(l_c) = 3 L c + O(u^2) is the broken condition; n weighs the convergent
    # racks equally and the parallel racks against them.
    np.testing.assert_allclose(n[3:], n[3], rtol=1e-9)
    np.testing.assert_allclose(n[:3], n[0], rtol=1e-9)
    assert n[3] > 0 > n[0]


def test_encoder_sensitivity_is_the_same_at_every_length(geometry):
    # Invariant 1 of the paper: the tip angle is U = int u ds, read by the parallel racks alone
    # (l_p - L = P_perp . U), so one count tilts the tip by the same angle at any length. Least
    # squares spreads the count over the three racks: |dU| = (2/3) step / rho. Convergent racks
    # read V, not U: they do not tilt the tip (rounding aside).
    tier = make_tier('exact_3d')
    expected = 2 * geometry.encoder_step / (3 * geometry.rack_circumradius)
    per_length = []
    for length in (0.35, 0.2, 0.05):
        x = np.array([length, 0, 0, 0, 0])
        pos, ang = encoder_sensitivity(geometry, x, tier.tip_jacobian(geometry, x))
        assert pos.shape == ang.shape == (6,) and np.all(np.isfinite(pos)) and np.all(pos > 0)
        np.testing.assert_allclose(ang[:3], expected, rtol=1e-6)
        assert np.all(ang[3:] < 1e-9 * expected)
        per_length.append(pos)
    np.testing.assert_allclose(per_length[0], per_length[1], rtol=1e-6)
    np.testing.assert_allclose(per_length[0], per_length[2], rtol=1e-6)


def test_rack_bounds_contain_every_valid_configuration(geometry):
    rng = np.random.default_rng(7)
    span = geometry.rack_length_range()
    low, high = geometry.rack_position_bounds()
    kmax = geometry.max_curvature
    count = 0
    for _ in range(1000):
        length = rng.uniform(geometry.length_min, geometry.length_max)
        a = rng.uniform(-kmax, kmax, 2)
        b = rng.uniform(-2 * kmax / length, 2 * kmax / length, 2)
        x = np.array([length, *a, *b])
        if configuration_problem(geometry, x):
            continue
        count += 1
        q = rack_lengths_exact(geometry, x)
        assert np.all(q >= span[:, 0] - 1e-12) and np.all(q <= span[:, 1] + 1e-12)
    assert count > 100
    assert low < span[:, 0].min() and high > span[:, 1].max()


def test_refusals(geometry):
    with pytest.raises(KinematicsError, match=r'racks must have shape \(6,\)'):
        configuration_from_racks(geometry, [0.2] * 5)
    with pytest.raises(KinematicsError, match='finite'):
        configuration_from_racks(geometry, [0.2] * 5 + [float('nan')])
    with pytest.raises(ConfigurationError, match='outside the range any rack'):
        configuration_from_racks(geometry, [-0.2] * 6)
    # Finite but absurd racks are refused before any solve (no overflow, no LAPACK loop), and
    # so are racks just past what any configuration reaches.
    low, high = geometry.rack_position_bounds()
    for bad in (1e300, -1e300, 1e30, high * 1.001, low * 0.999, 5e-324):
        for i in range(6):
            racks = np.full(6, 0.2)
            racks[i] = bad
            with pytest.raises(ConfigurationError, match='rack %d position' % i):
                configuration_from_racks(geometry, racks)
    with pytest.raises(ConfigurationError, match='outside the arm.*exposed length'):
        configuration_from_racks(geometry, [0.5] * 6)
    with pytest.raises(ConfigurationError, match='outside the arm.*bend too strong'):
        configuration_from_racks(geometry, [0.3, 0.5, 0.1, 0.3, 0.3, 0.3])
    with pytest.raises(KinematicsError, match='unknown tier'):
        configuration_from_racks(geometry, [0.2] * 6, rack_map='x')
    with pytest.raises(KinematicsError, match='rack_map must be'):
        configuration_from_racks(geometry, [0.2] * 6, rack_map=3)
    # validate=False reports what the racks say instead of refusing.
    # Equal racks are inconsistent (convergent racks are longer when straight): a residual.
    est = configuration_from_racks(geometry, [0.5] * 6, validate=False)
    assert est.x[0] == pytest.approx(0.5, abs=1e-3) and est.residual < -1e-4


def test_one_decomposition_gives_the_pseudo_inverse_and_the_consistency_direction(geometry,
                                                                                   rng):
    # Across the arm (short and long L, strong bends): what np.linalg.pinv and a second SVD
    # gave, scaled and unscaled; and the inverse is a left inverse of the Jacobian.
    for x in random_configurations(geometry, rng, 100):
        jac = rack_jacobian(geometry, x)
        for scale in (COLUMN_SCALE, None):
            inverse, direction = inverse_and_direction(jac, scale)
            expected = (np.linalg.pinv(jac) if scale is None
                        else np.linalg.pinv(jac * scale) * scale[:, None])
            np.testing.assert_allclose(inverse, expected, rtol=1e-9,
                                       atol=1e-12 * np.abs(expected).max())
            np.testing.assert_allclose(direction, consistency_direction(jac), atol=1e-9)
            np.testing.assert_allclose(inverse @ jac, np.eye(5), atol=1e-8)
            assert abs(direction @ jac).max() < 1e-12 * np.abs(jac).max()
    # A rank-deficient matrix: the dropped singular values are dropped as pinv drops them.
    flat = np.zeros((6, 5))
    flat[:, 0] = 1.0
    inverse, direction = inverse_and_direction(flat)
    np.testing.assert_allclose(inverse, np.linalg.pinv(flat), atol=1e-15)
    assert abs(np.linalg.norm(direction) - 1.0) < 1e-12 and abs(direction @ flat).max() < 1e-12
