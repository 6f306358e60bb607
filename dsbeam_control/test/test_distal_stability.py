"""Distal stability of the model: length-preserving deformations keep the tip angle and line.

As in the paper's Section III: the curvature of the planar arm is a Fourier series; deformations
in the null space of the two length constraints (int kappa ds, int s kappa ds) keep the parallel
rack lengths exactly and the convergent ones to first order. Along them the tip angle stays
fixed exactly and the tip stays on the mean-angle line, drifting only at large deformation.
"""

import numpy as np
from dsbeam_control.kinematics.racks import profile_nodes, rack_lengths_of_profile

LENGTH = 0.3
NODES = 96


def _basis(s, length=LENGTH, terms=3):
    cols = []
    for n in range(1, terms + 1):
        cols += [np.cos(n * np.pi * s / length), np.sin(n * np.pi * s / length)]
    return np.stack(cols, axis=-1)


def _basis_integral(s, length=LENGTH, terms=3):
    """Antiderivative from 0 of each basis function (for theta = int kappa)."""
    cols = []
    for n in range(1, terms + 1):
        k = n * np.pi / length
        cols += [np.sin(k * s) / k, (1 - np.cos(k * s)) / k]
    return np.stack(cols, axis=-1)


def _null_deformation():
    s, w = profile_nodes(LENGTH, NODES)
    constraints = np.stack([w @ _basis(s), w @ (s[:, None] * _basis(s))])   # (2, 6)
    _, _, vt = np.linalg.svd(constraints)
    return vt[-1]


def _state(coeffs):
    """Racks, tip angle and tip position (y, z) of the planar arm with kappa = basis @ coeffs."""
    s, w = profile_nodes(LENGTH, NODES)
    kappa = _basis(s) @ coeffs
    # Planar bending in the y-z plane towards +y: u_x = -kappa.
    u = np.stack([-kappa, np.zeros_like(kappa)], axis=1)
    theta_tip = float(_basis_integral(LENGTH) @ coeffs)
    theta = _basis_integral(s) @ coeffs
    return (u, theta_tip, np.array([w @ np.sin(theta), w @ np.cos(theta)]))


def test_length_preserving_deformation_keeps_tip_angle_and_line(geometry):
    base = np.array([1.0, 0.5, 0.3, -0.4, 0.2, 0.1])
    # Scale the base profile to a tip angle of 0.52 rad, as in the paper's Table I.
    theta0 = float(_basis_integral(LENGTH) @ base)
    base *= 0.52 / theta0
    direction = _null_deformation()
    u0, tip0, pos0 = _state(base)
    q0 = rack_lengths_of_profile(geometry, LENGTH, u0)
    ratio0 = pos0[0] / pos0[1]
    drifts = []
    for alpha in (1.0, 2.0, 4.0):
        u, tip, pos = _state(base + alpha * direction)
        q = rack_lengths_of_profile(geometry, LENGTH, u)
        # Invariant 1: the parallel racks fix the tip angle exactly.
        np.testing.assert_allclose(q[:3], q0[:3], atol=1e-12)
        assert abs(tip - tip0) < 1e-12
        # Invariant 2 holds to first order: convergent racks change by O(|du|^2) only.
        # Second-order term of sqrt(w^2 + |d'|^2): about |d'|^2 (rho du)^2 / 2 per metre.
        du = np.max(np.abs(u - u0))
        slope_sq = np.sum(geometry.convergent_slopes[0] ** 2)
        bound = slope_sq * (geometry.rack_circumradius * du) ** 2 * LENGTH
        assert np.max(np.abs(q[3:] - q0[3:])) < bound
        # The tip stays near the line through the base of direction y/z = tan(mean angle).
        drifts.append(abs(pos[0] / pos[1] - ratio0))
    assert drifts[0] < drifts[1] < drifts[2]
    # Table I: y/x moves only slightly (0.053 -> 0.056) under a large deformation; here the
    # curvature changes by up to 5 1/m (65 % of its peak) and y/z moves by less than 1e-3.
    assert drifts[-1] < 1e-3
