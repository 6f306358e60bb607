"""Shapes with an arbitrary curvature profile u(s), sampled at Gauss-Legendre nodes.

The linear family u = a + b s is what held racks produce without loads; loads, contacts and
the paper's Fourier deformations give other profiles. These functions take u at the nodes
``s_k = L t_k`` of :func:`gauss_legendre` and return exact rack lengths and the tip pose.
"""

import numpy as np

from .racks import gauss_legendre
from .so3 import exp_so3
from .validation import KinematicsError, finite_array


def nodes_for(length, nodes):
    """Arc lengths s_k = L t_k [m] and quadrature weights L w_k for ``nodes`` nodes on [0, L]."""
    t, w = gauss_legendre(nodes)
    return length * t, length * w


def rack_lengths_of_profile(geometry, length, u_nodes):
    """Exact rack lengths for a curvature profile given at the Gauss-Legendre nodes.

    Parameters
    ----------
    geometry : ArmGeometry
    length : float
        Exposed length L [m].
    u_nodes : array_like, shape (n, 2)
        u(s_k) at s_k = L t_k, body frame [1/m].

    Returns
    -------
    ndarray, shape (6,) [m]

    Raises
    ------
    KinematicsError
        If a rack folds (w <= 0 at a node).
    """
    u = finite_array('curvature samples', u_nodes, (-1, 2))
    s, wl = nodes_for(length, len(u))
    d = (geometry.rack_offsets_at_guide(length)[None]
         + geometry.rack_slopes()[None] * s[:, None, None])
    w = 1 + u[:, None, 0] * d[..., 1] - u[:, None, 1] * d[..., 0]           # (n, 6)
    if np.any(w <= 0):
        raise KinematicsError('a rack folds: w = 1 + u x d reaches %.3g' % w.min())
    e2 = np.sum(geometry.rack_slopes() ** 2, axis=1)
    return wl @ np.sqrt(w * w + e2)


def tip_pose_of_profile(length, u_of_s, steps=400):
    """Tip pose for any curvature profile ``u_of_s(s) -> (..., 2)`` by midpoint Lie steps.

    Second order in the step; for tests and references, not for the control loop.
    """
    if steps < 1:
        raise KinematicsError('steps must be >= 1, got %r' % steps)
    h = length / steps
    mids = (np.arange(steps) + 0.5) * h
    u = np.asarray(u_of_s(mids), dtype=float)
    incr = exp_so3(np.concatenate([u * h, np.zeros((steps, 1))], axis=1))
    rot = np.eye(3)
    pos = np.zeros(3)
    for k in range(steps):
        half = exp_so3(np.array([*(u[k] * h / 2), 0.0]))
        pos = pos + rot @ (half @ np.array([0.0, 0.0, h]))
        rot = rot @ incr[k]
    return pos, rot
