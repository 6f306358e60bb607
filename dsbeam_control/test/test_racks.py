"""Configuration to racks: identities, tiers against each other, Jacobians, limits, bad input."""

import numpy as np
import pytest
from dsbeam_control.kinematics import (
    ConfigurationError,
    KinematicsError,
    rack_jacobian,
    rack_lengths_adaptive,
    rack_lengths_batch,
    rack_lengths_exact,
    rack_lengths_first_order,
)
from dsbeam_control.kinematics.configuration import bend_ratio, min_fold_margin
from kin_helpers import random_configurations


def test_mean_of_parallel_racks_is_length_exactly(geometry, rng):
    for x in random_configurations(geometry, rng, 200):
        for q in (rack_lengths_exact(geometry, x), rack_lengths_first_order(geometry, x)):
            assert abs(q[:3].mean() - x[0]) <= 1e-12


def test_straight_arm_racks(geometry):
    for length in (geometry.length_min, 0.2, geometry.length_max):
        q = rack_lengths_exact(geometry, [length, 0, 0, 0, 0])
        np.testing.assert_allclose(q[:3], length, atol=1e-15)
        slope = np.linalg.norm(geometry.convergent_slopes[0])
        np.testing.assert_allclose(q[3:], length * np.sqrt(1 + slope ** 2), atol=1e-15)


def test_exact_gauss_agrees_with_adaptive_quadrature(geometry, rng):
    # 8 Gauss nodes reach 1e-9 m at typical bends (half the bend limit) ...
    for x in random_configurations(geometry, rng, 30, bend=0.5):
        np.testing.assert_allclose(rack_lengths_exact(geometry, x, nodes=8),
                                   rack_lengths_adaptive(geometry, x, tol=1e-14), atol=1e-9)
    # ... and 32 nodes at the strongest bends.
    for x in random_configurations(geometry, rng, 30, bend=1.0):
        np.testing.assert_allclose(rack_lengths_exact(geometry, x, nodes=32),
                                   rack_lengths_adaptive(geometry, x, tol=1e-14), atol=1e-11)


def test_first_order_error_is_second_order_in_u(geometry, rng):
    for x in random_configurations(geometry, rng, 20, bend=0.5):
        errors = []
        for scale in (1.0, 0.5, 0.25):
            xs = x.copy()
            xs[1:] *= scale
            errors.append(np.max(np.abs(rack_lengths_first_order(geometry, xs)
                                        - rack_lengths_exact(geometry, xs, nodes=32))))
        # Halving u divides the error by 4 (O(|u|^2)), within a margin for the higher terms.
        assert 3.0 < errors[0] / errors[1] < 5.0
        assert 3.5 < errors[1] / errors[2] < 4.5


def _finite_difference(fn, x, step=1e-7):
    return np.array([(fn(x + step * e) - fn(x - step * e)) / (2 * step) for e in np.eye(5)]).T


@pytest.mark.parametrize('method', ['exact', 'first_order'])
def test_rack_jacobian_matches_finite_differences(geometry, rng, method):
    fn = rack_lengths_exact if method == 'exact' else rack_lengths_first_order
    for x in random_configurations(geometry, rng, 20, bend=0.9):
        analytic = rack_jacobian(geometry, x, method=method)
        numeric = _finite_difference(lambda y: fn(geometry, y), x)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-8)


def test_batch_equals_single_calls(geometry, rng):
    xs = random_configurations(geometry, rng, 50)
    for method, single in (('first_order', rack_lengths_first_order),
                           ('exact', rack_lengths_exact)):
        batch = rack_lengths_batch(geometry, xs, method=method)
        np.testing.assert_allclose(batch, [single(geometry, x) for x in xs], atol=1e-15)


def test_length_limits(geometry):
    for length in (geometry.length_min, geometry.length_max):
        rack_lengths_exact(geometry, [length, 0, 0, 0, 0])  # at the limit: accepted
    for length in (geometry.length_min * (1 - 1e-9), geometry.length_max * (1 + 1e-9), 0.0, -0.1):
        with pytest.raises(ConfigurationError,
                           match=r'exposed length L = .* outside \[0.05, 0.35\]'):
            rack_lengths_exact(geometry, [length, 0, 0, 0, 0])


def test_bend_limit(geometry):
    kmax = geometry.max_curvature
    at_limit = np.array([0.3, 0.0, kmax, 0.0, 0.0])
    rack_lengths_exact(geometry, at_limit)
    # Curvature growing along s: the limit binds at the tip, a + b L.
    tip_limited = np.array([0.3, 0.0, 0.0, kmax / 0.3, 0.0])
    rack_lengths_exact(geometry, tip_limited)
    for x in (at_limit * [1, 1, 1 + 1e-9, 1, 1], tip_limited * [1, 1, 1, 1 + 1e-9, 1]):
        with pytest.raises(ConfigurationError, match='bend too strong.*limit is 0.4'):
            rack_lengths_first_order(geometry, x)
    with pytest.raises(ConfigurationError, match='configuration 1 of the batch: bend too strong'):
        rack_lengths_batch(geometry, [at_limit, at_limit * [1, 1, 2, 1, 1]])


def test_no_rack_folds_inside_the_bend_limit(geometry, rng):
    # The validity argument: w >= 1 - rho |u| everywhere, so the bend limit excludes folding.
    xs = random_configurations(geometry, rng, 2000)
    assert np.all(min_fold_margin(geometry, xs) >= 1 - bend_ratio(geometry, xs) - 1e-12)


@pytest.mark.parametrize('bad,match', [
    ([0.2, 0, 0, 0], r'shape \(5,\)'),
    ([0.2, 0, 0, 0, 0, 0], r'shape \(5,\)'),
    ([0.2, float('nan'), 0, 0, 0], 'finite'),
    ([0.2, 0, float('inf'), 0, 0], 'finite'),
    ('0.2 0 0 0 0', 'numeric'),
    (None, 'numeric'),
    ([0.2, 'a', 0, 0, 0], 'numeric'),
    ({'length': 0.2}, 'numeric'),
])
def test_bad_input_is_refused_with_a_specific_error(geometry, bad, match):
    for fn in (rack_lengths_exact, rack_lengths_first_order, rack_lengths_adaptive):
        with pytest.raises(KinematicsError, match=match):
            fn(geometry, bad)


def test_bad_resolution_is_refused(geometry):
    x = [0.2, 0, 0, 0, 0]
    for nodes in (0, 1000, 2.5, True):
        with pytest.raises(KinematicsError, match='node count'):
            rack_lengths_exact(geometry, x, nodes=nodes)
    with pytest.raises(KinematicsError, match='tolerance'):
        rack_lengths_adaptive(geometry, x, tol=0.0)
    with pytest.raises(KinematicsError, match='method'):
        rack_lengths_batch(geometry, [x], method='magic')
