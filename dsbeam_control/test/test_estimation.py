"""Racks to configuration: round trips, the consistency residual, sensitivity, refusals."""

import numpy as np
import pytest
from dsbeam_control.kinematics import (
    ConfigurationError,
    KinematicsError,
    configuration_from_racks,
    encoder_sensitivity,
    make_tier,
    rack_lengths_exact,
    rack_lengths_first_order,
)
from dsbeam_control.kinematics.estimation import consistency_direction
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
    for x in random_configurations(geometry, rng, 100):
        est = configuration_from_racks(geometry, rack_lengths_first_order(geometry, x),
                                       method='first_order')
        scale = np.array([1, x[0], x[0], x[0] ** 2, x[0] ** 2])
        np.testing.assert_allclose(est.x * scale, x * scale, atol=1e-11)
        assert est.iterations == 0


@pytest.mark.parametrize('tier,method', [('first_order', 'first_order'), ('planar', 'exact'),
                                         ('exact_3d', 'exact'), ('disk_chain', 'disk_chain'),
                                         ('reference', 'exact')])
def test_round_trip_for_every_tier(geometry, rng, tier, method):
    # x -> q -> x with each tier's own rack map, and q -> x -> q back.
    model = make_tier(tier)
    for x in random_configurations(geometry, rng, 8 if tier != 'reference' else 3, bend=0.8):
        q = model.rack_lengths(geometry, x)
        est = configuration_from_racks(geometry, q, method=method, tol=1e-13)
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


def test_encoder_sensitivity_worsens_as_the_arm_retracts(geometry):
    tier = make_tier('exact_3d')
    worst = []
    for length in (0.35, 0.2, 0.05):
        x = np.array([length, 0, 0, 0, 0])
        pos, ang = encoder_sensitivity(geometry, x, tier.tip_jacobian(geometry, x))
        assert pos.shape == ang.shape == (6,) and np.all(np.isfinite(pos)) and np.all(pos > 0)
        worst.append(ang.max())
    # V is seen through the slope |d'|: one count tilts the mean angle by ~ step / (|d'| L).
    slope = np.linalg.norm(geometry.convergent_slopes[0])
    assert worst[0] < worst[1] < worst[2]
    assert 0.1 < worst[2] / (geometry.encoder_step / (slope * 0.05)) < 10


def test_refusals(geometry):
    with pytest.raises(KinematicsError, match=r'racks must have shape \(6,\)'):
        configuration_from_racks(geometry, [0.2] * 5)
    with pytest.raises(KinematicsError, match='finite'):
        configuration_from_racks(geometry, [0.2] * 5 + [float('nan')])
    with pytest.raises(ConfigurationError, match='must be positive'):
        configuration_from_racks(geometry, [-0.2] * 6)
    with pytest.raises(ConfigurationError, match='outside the arm.*exposed length'):
        configuration_from_racks(geometry, [0.5] * 6)
    with pytest.raises(ConfigurationError, match='outside the arm.*bend too strong'):
        configuration_from_racks(geometry, [0.3, 0.5, 0.1, 0.3, 0.3, 0.3])
    with pytest.raises(KinematicsError, match='method'):
        configuration_from_racks(geometry, [0.2] * 6, method='x')
    # validate=False reports what the racks say instead of refusing.
    # Equal racks are inconsistent (convergent racks are longer when straight): a residual.
    est = configuration_from_racks(geometry, [0.5] * 6, validate=False)
    assert est.x[0] == pytest.approx(0.5, abs=1e-3) and est.residual < -1e-4
