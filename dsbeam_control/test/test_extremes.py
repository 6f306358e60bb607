"""Numerical stability at the extremes: no NaN anywhere, near folding, batches of 100,000."""

import numpy as np
import pytest
from dsbeam_control.kinematics import (
    ArmGeometry,
    configuration_from_racks,
    make_tier,
    rack_lengths_adaptive,
    rack_lengths_batch,
    rack_lengths_exact,
    shape,
)
from dsbeam_control.kinematics.configuration import min_fold_margin, valid_mask
from kin_helpers import random_configurations


def extreme_configurations(geometry):
    """Straight, retracted, extended, strongest bends, tiny curvatures, in every direction."""
    kmax = geometry.max_curvature
    rows = []
    for length in (geometry.length_min, geometry.length_max, 0.2):
        for mag in (0.0, 1e-300, 1e-200, 1e-12, 1e-8, 1.0):
            for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
                e = np.array([np.cos(angle), np.sin(angle)])
                rows.append([length, *(mag * kmax * e), 0, 0])                  # constant bend
                rows.append([length, 0, 0, *(mag * kmax / length * e)])          # growing bend
                rows.append([length, *(mag * kmax * e), *(-2 * mag * kmax / length * e)])  # S
                side = np.array([-e[1], e[0]])                                   # 3D: a _|_ b
                rows.append([length, *(mag * kmax / 2 * e), *(mag * kmax / 2 / length * side)])
    return np.array(rows, dtype=float)


def test_no_nan_over_100000_seeded_configurations(geometry, rng):
    xs = np.concatenate([random_configurations(geometry, rng, 100000 - 864),
                         extreme_configurations(geometry)])
    assert len(xs) == 100000 and np.all(valid_mask(geometry, xs))
    for method in ('first_order', 'exact'):
        q = rack_lengths_batch(geometry, xs, method=method)
        assert np.all(np.isfinite(q))
        np.testing.assert_allclose(q[:, :3].mean(axis=1), xs[:, 0], atol=1e-12)
    p, rot = shape.tip_pose_planar(xs)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(rot))
    np.testing.assert_allclose(np.linalg.norm(rot[:, :, 2], axis=1), 1, atol=1e-12)
    # The slower single-call paths on a seeded subset that includes every extreme.
    subset = np.concatenate([xs[::500], extreme_configurations(geometry)[::4]])
    tier3d = make_tier('exact_3d')
    for x in subset:
        q = rack_lengths_exact(geometry, x)
        est = configuration_from_racks(geometry, q)
        p3, r3 = tier3d.tip_pose(geometry, x)
        jac = tier3d.tip_jacobian(geometry, x)
        for arr in (q, est.x, p3, r3, jac, np.array([est.residual])):
            assert np.all(np.isfinite(arr))


def test_extremes_round_trip(geometry):
    for x in extreme_configurations(geometry):
        q = rack_lengths_exact(geometry, x, nodes=32)
        est = configuration_from_racks(geometry, q, nodes=32)
        scale = np.array([1, x[0], x[0], x[0] ** 2, x[0] ** 2])
        assert np.max(np.abs((est.x - x) * scale)) < 1e-10, x


def test_near_folding_arm_stays_finite_and_accurate():
    # An arm allowed to bend almost to folding: w drops to 0.001 somewhere along a rack.
    g = ArmGeometry.load(bend_limit=0.999)
    kmax = g.max_curvature
    # u at 90 degrees ahead of a vertex P_i (phi_i = pi/2 + 2 pi i / 3) puts rack p_i at
    # w = 1 - rho |u| = 0.001.
    for angle in np.pi + 2 * np.pi * np.arange(3) / 3:
        x = np.array([0.3, kmax * np.cos(angle), kmax * np.sin(angle), 0, 0])
        assert 0 < min_fold_margin(g, x) < 0.01
        reference = rack_lengths_adaptive(g, x, tol=1e-13)
        assert np.all(np.isfinite(reference))
        np.testing.assert_allclose(rack_lengths_exact(g, x, nodes=64), reference, atol=1e-8)
        est = configuration_from_racks(g, reference, nodes=64)
        np.testing.assert_allclose(est.x[1:3], x[1:3], rtol=0, atol=1e-8 * kmax)
        p, rot = make_tier('exact_3d').tip_pose(g, x)
        assert np.all(np.isfinite(p))


@pytest.mark.parametrize('name', ['first_order', 'planar', 'exact_3d', 'disk_chain'])
def test_strongest_bend_every_tier(geometry, name):
    tier = make_tier(name)
    kmax = geometry.max_curvature
    for x in ([0.35, 0, kmax, 0, 0], [0.35, -kmax, 0, 2 * kmax / 0.35, 0],
              [0.05, kmax / np.sqrt(2), kmax / np.sqrt(2), 0, 0]):
        q = tier.rack_lengths(geometry, x)
        p, rot = tier.tip_pose(geometry, x)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(p))
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
