"""Rotation helpers against scipy's Rotation, through 0 and near pi."""

import numpy as np
from dsbeam_control.kinematics import so3
from scipy.spatial.transform import Rotation


def test_exp_log_quaternion_against_scipy(rng):
    vectors = np.concatenate([rng.normal(size=(200, 3)) * rng.uniform(0, 3, (200, 1)),
                              [[0, 0, 0], [1e-300, 0, 0], [1e-9, -2e-9, 0], [0, 0, np.pi - 1e-9],
                               [1e-5, 2e-5, 0]]])
    for v in vectors:
        expected = Rotation.from_rotvec(v).as_matrix()
        np.testing.assert_allclose(so3.exp_so3(v), expected, atol=1e-14)
        np.testing.assert_allclose(so3.exp_so3_single(*v), expected, atol=1e-14)
        np.testing.assert_allclose(so3.exp_so3(so3.log_so3(expected)), expected, atol=1e-9)
        q = so3.quaternion_from_matrix(expected)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), expected, atol=1e-12)
    np.testing.assert_allclose(so3.exp_so3(vectors), [Rotation.from_rotvec(v).as_matrix()
                                                      for v in vectors], atol=1e-14)


def test_left_jacobian_matches_finite_differences(rng):
    for v in np.concatenate([rng.normal(size=(20, 3)), [[1e-6, 0, 0], [0, 0, 0]]]):
        jac = so3.left_jacobian_single(*v)
        np.testing.assert_allclose(jac, so3.left_jacobian_so3(v), atol=1e-14)
        base = so3.exp_so3(v)
        for i in range(3):
            dv = np.zeros(3)
            dv[i] = 1e-7
            # Spatial change: exp(v + dv) exp(v)^T = exp([J_l dv]x) to first order.
            delta = so3.log_so3(so3.exp_so3(v + dv) @ base.T) / 1e-7
            np.testing.assert_allclose(delta, jac[:, i], atol=1e-6)
