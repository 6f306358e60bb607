"""Tip pose and backbone: tiers against the reference, continuity through straight, Jacobians."""

import numpy as np
import pytest
from dsbeam_control.kinematics import KinematicsError, make_tier, shape
from dsbeam_control.kinematics.so3 import log_so3, rotation_angle_between
from kin_helpers import random_configurations

REFERENCE = make_tier('reference')


def _pose_error(p1, r1, p2, r2):
    return np.linalg.norm(p1 - p2), rotation_angle_between(r1, r2)


def test_straight_arm(geometry):
    for name in ('first_order', 'planar', 'exact_3d', 'disk_chain', 'reference'):
        p, rot = make_tier(name).tip_pose(geometry, [0.2, 0, 0, 0, 0])
        np.testing.assert_allclose(p, [0, 0, 0.2], atol=1e-14)
        np.testing.assert_allclose(rot, np.eye(3), atol=1e-14)


def test_sign_conventions(geometry):
    # u_x > 0 turns the tangent towards -y; u_y > 0 towards +x (model.md section 2).
    tier = make_tier('exact_3d')
    _, rot = tier.tip_pose(geometry, [0.2, 5.0, 0, 0, 0])
    assert rot[1, 2] < 0 and abs(rot[0, 2]) < 1e-15
    _, rot = tier.tip_pose(geometry, [0.2, 0, 5.0, 0, 0])
    assert rot[0, 2] > 0 and abs(rot[1, 2]) < 1e-15


def test_planar_tier_is_exact_for_planar_configurations(geometry, rng):
    planar = make_tier('planar')
    for x in random_configurations(geometry, rng, 30, planar=True):
        p, rot = planar.tip_pose(geometry, x)
        pr, rr = REFERENCE.tip_pose(geometry, x)
        dp, da = _pose_error(p, rot, pr, rr)
        assert dp <= 1e-9 * x[0] and da <= 1e-9


def test_constant_curvature_arc_closed_form(geometry):
    kappa, length = 20.0, 0.3
    p, rot = make_tier('planar').tip_pose(geometry, [length, 0, kappa, 0, 0])
    expected = [(1 - np.cos(kappa * length)) / kappa, 0, np.sin(kappa * length) / kappa]
    np.testing.assert_allclose(p, expected, atol=1e-13)
    np.testing.assert_allclose(log_so3(rot), [0, kappa * length - 2 * np.pi, 0], atol=1e-12)


def test_magnus_converges_at_fourth_order(geometry, rng):
    for x in random_configurations(geometry, rng, 5):
        pr, _ = REFERENCE.tip_pose(geometry, x)
        errors = [np.linalg.norm(shape.tip_pose_3d(x, steps)[0] - pr) for steps in (16, 32)]
        assert 10 < errors[0] / max(errors[1], 1e-16) < 22  # 2^4 = 16


def test_default_3d_tier_accuracy(geometry, rng):
    tier = make_tier('exact_3d')
    for x in random_configurations(geometry, rng, 20):
        dp, da = _pose_error(*tier.tip_pose(geometry, x), *REFERENCE.tip_pose(geometry, x))
        assert dp < 1e-6 * x[0] and da < 1e-6


@pytest.mark.parametrize('magnitude', [0.0, 1e-300, 1e-12, 1e-8])
def test_continuous_through_straight(geometry, magnitude):
    direction = np.array([0.0, 0.6, -0.8, 0.3, 0.1])
    x = np.array([0.25, 0, 0, 0, 0]) + magnitude * direction
    for name in ('first_order', 'planar', 'exact_3d', 'disk_chain'):
        tier = make_tier(name)
        p, rot = tier.tip_pose(geometry, x)
        q = tier.rack_lengths(geometry, x)
        jac = tier.tip_jacobian(geometry, x)
        p0, r0 = tier.tip_pose(geometry, [0.25, 0, 0, 0, 0])
        for arr in (p, rot, q, jac):
            assert np.all(np.isfinite(arr))
        # No jump: the change is bounded by a multiple of the perturbation.
        assert np.linalg.norm(p - p0) <= 1.0 * magnitude + 1e-16
        assert rotation_angle_between(rot, r0) <= 1.0 * magnitude + 1e-15
        j0 = tier.tip_jacobian(geometry, [0.25, 0, 0, 0, 0])
        assert np.max(np.abs(jac - j0)) <= 1e3 * magnitude + 1e-6 * (name == 'disk_chain')


def _fd_jacobian(pose, x, step=1e-7):
    cols = []
    for e in np.eye(5) * step:
        pp, rp = pose(x + e)
        pm, rm = pose(x - e)
        cols.append(np.concatenate([(pp - pm) / (2 * step), log_so3(rp @ rm.T) / (2 * step)]))
    return np.array(cols).T


@pytest.mark.parametrize('name', ['first_order', 'planar', 'exact_3d'])
def test_analytic_tip_jacobians_match_finite_differences(geometry, rng, name):
    tier = make_tier(name)
    for x in random_configurations(geometry, rng, 10, bend=0.9):
        analytic = tier.tip_jacobian(geometry, x)
        # Compare with differences of the same discretised model, at high resolution for 3D.
        if name == 'exact_3d':
            numeric = _fd_jacobian(lambda y: shape.tip_pose_3d(y, 400), x)
            analytic = shape.tip_jacobian_3d(x, steps=400)
        else:
            numeric = _fd_jacobian(lambda y, t=tier: t.tip_pose(geometry, y), x)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize('name', ['planar', 'exact_3d', 'disk_chain', 'reference'])
def test_backbone_samples(geometry, rng, name):
    tier = make_tier(name)
    for x in random_configurations(geometry, rng, 5, planar=name == 'planar'):
        s = np.linspace(0, x[0], 7)
        positions, frames = tier.backbone(geometry, x, s)
        assert positions.shape == (7, 3) and frames.shape == (7, 3, 3)
        np.testing.assert_allclose(positions[0], 0, atol=1e-15)
        np.testing.assert_allclose(frames[0], np.eye(3), atol=1e-15)
        p, rot = tier.tip_pose(geometry, x)
        np.testing.assert_allclose(positions[-1], p, atol=1e-9)
        np.testing.assert_allclose(frames[-1], rot, atol=1e-8)
        for frame in frames:
            np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-9)
        # Consecutive samples are no further apart than the arc length between them.
        gaps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        assert np.all(gaps <= np.diff(s) * (1 + 1e-9))


def test_backbone_refuses_samples_outside_the_arm(geometry):
    tier = make_tier('exact_3d')
    for s in ([-0.01], [0.3], [[0.1]], [float('nan')]):
        with pytest.raises(KinematicsError, match=r'in \[0, L\]'):
            tier.backbone(geometry, [0.2, 0, 0, 0, 0], s)


def test_disk_chain_converges_to_the_continuum_at_second_order(geometry, rng):
    from dsbeam_control.kinematics import ArmGeometry
    from dsbeam_control.kinematics.disk_chain import rack_lengths_disk_chain, tip_pose_disk_chain
    from dsbeam_control.kinematics.racks import rack_lengths_adaptive
    x = random_configurations(geometry, rng, 1, bend=0.6)[0]
    errors = []
    for pitch in (0.01, 0.005, 0.0025):
        g = ArmGeometry.load(disk_pitch=pitch)
        q_err = np.max(np.abs(rack_lengths_disk_chain(g, x) - rack_lengths_adaptive(g, x)))
        p_err = np.linalg.norm(tip_pose_disk_chain(g, x)[0] - REFERENCE.tip_pose(g, x)[0])
        errors.append((q_err, p_err))
    for coarse, fine in zip(errors[:-1], errors[1:], strict=True):
        assert 3.0 < coarse[0] / fine[0] < 5.0
        assert 2.0 < coarse[1] / fine[1] < 6.0


@pytest.mark.parametrize('steps', [1, 8, 16, 17, 48])   # the float path (<= 16) and numpy's
def test_batched_3d_tip_matches_one_by_one(geometry, rng, steps):
    xs = random_configurations(geometry, rng, 20)
    positions, rotations = shape.tip_pose_3d(xs, steps)
    for x, p, r in zip(xs, positions, rotations, strict=True):
        q, s = shape.tip_pose_3d(x, steps)
        np.testing.assert_allclose(p, q, atol=1e-14)
        np.testing.assert_allclose(r, s, atol=1e-13)


@pytest.mark.parametrize('name', ['first_order', 'planar', 'exact_3d', 'disk_chain'])
def test_tip_poses_is_tip_pose_for_a_batch(geometry, rng, name):
    # Planar and 3D configurations, the straight arm included (the 3D tier's batch takes the
    # planar closed form for the planar ones, as its tip_pose does).
    tier = make_tier(name)
    xs = np.concatenate([random_configurations(geometry, rng, 6),
                         random_configurations(geometry, rng, 6, planar=True),
                         [[0.2, 0.0, 0.0, 0.0, 0.0]]])
    positions, rotations = tier.tip_poses(geometry, xs)
    assert positions.shape == (13, 3) and rotations.shape == (13, 3, 3)
    for x, p, r in zip(xs, positions, rotations, strict=True):
        q, s = tier.tip_pose(geometry, x)
        np.testing.assert_allclose(p, q, atol=1e-13)
        np.testing.assert_allclose(r, s, atol=1e-13)


def test_tip_poses_refuses_a_bad_batch_and_names_the_configuration(geometry):
    tier = make_tier('exact_3d')
    with pytest.raises(KinematicsError, match=r'shape \(N, 5\), got \(5,\)'):
        tier.tip_poses(geometry, [0.2, 0, 0, 0, 0])
    with pytest.raises(KinematicsError, match='configuration 1 of 2 is invalid: exposed length'):
        tier.tip_poses(geometry, [[0.2, 0, 0, 0, 0], [9.0, 0, 0, 0, 0]])
    with pytest.raises(KinematicsError, match='configuration 0 of 1 is invalid: non-finite'):
        tier.tip_poses(geometry, [[0.2, float('nan'), 0, 0, 0]])
